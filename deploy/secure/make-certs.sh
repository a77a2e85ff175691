#!/usr/bin/env bash
# A test certificate authority, a certificate per role and a zenoh configuration per role, for
# skillspring on several hosts behind one zenoh router with mutual TLS and access control.
#
#   deploy/secure/make-certs.sh OUT_DIR ROUTER_ENDPOINT [PREFIX]
#   deploy/secure/make-certs.sh /etc/skillspring tls/10.0.0.1:7447
#
# Writes, with absolute paths inside the configs:
#   OUT_DIR/ca.pem, OUT_DIR/ca.key        the CA (keep ca.key off the hosts: it signs certificates)
#   OUT_DIR/<cn>.pem, OUT_DIR/<cn>.key    a certificate (common name <cn>) and its key, per role
#   OUT_DIR/<cn>.json5                    the zenoh configuration of that role
# Roles (common names): router, trainer, robot (a robot host's reproducer and joint-sim),
# operator (people and their scripts), mocap (frame sources), guest (valid, with no rights
# but reading telemetry).
#
# router.json5 listens on ROUTER_ENDPOINT only (a tls/ endpoint; TLS only, a client certificate
# of this CA required) and holds the access control, which the router enforces by the
# certificate's common name, denying whatever is not allowed (see proto/WIRE.md, "Access
# control"). The others are zenoh clients of the router: pass `--zenoh-config OUT_DIR/<cn>.json5`
# to a service or to `skill`, or `zenoh_config=` to the Python client.
# PREFIX (default skill) is the services' --prefix, which the rules are written for.
# These are test certificates (a CA of your own, 825 days): a site with a PKI issues its own
# with the same common names and the same extensions (see the openssl lines below).
set -euo pipefail

usage() {
    sed -n '2,23p' "$0" | sed 's/^# \{0,1\}//'
}
if [ "${1:-}" = "-h" ] || [ "${1:-}" = "--help" ]; then
    usage
    exit 0
fi
if [ $# -lt 2 ] || [ $# -gt 3 ]; then
    usage >&2
    exit 2
fi
out=$1
endpoint=$2
prefix=${3:-skill}

# ROUTER_ENDPOINT is tls/HOST:PORT, HOST a name, an IPv4 address or [an IPv6 address].
if [[ ! $endpoint =~ ^tls/(\[([0-9A-Fa-f:.]+)\]|([^]:/[]+)):([0-9]+)$ ]]; then
    echo "make-certs.sh: ROUTER_ENDPOINT must be tls/HOST:PORT (e.g. tls/10.0.0.1:7447), got \`$endpoint\`" >&2
    exit 2
fi
host=${BASH_REMATCH[2]:-${BASH_REMATCH[3]}}
if [[ ! $prefix =~ ^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*$ ]]; then
    echo "make-certs.sh: PREFIX must be key chunks of letters, digits, _ . - joined by /, got \`$prefix\`" >&2
    exit 2
fi
command -v openssl >/dev/null || { echo "make-certs.sh: openssl not found" >&2; exit 1; }

mkdir -p "$out"
out=$(cd "$out" && pwd)
umask 077 # keys readable by their owner only
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

# The router's certificate names the host clients connect to (verified on connect).
if [[ $host =~ ^[0-9.]+$ || $host == *:* ]]; then
    router_san="IP:$host"
else
    router_san="DNS:$host"
fi

openssl req -x509 -new -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
    -keyout "$out/ca.key" -out "$out/ca.pem" -days 825 -subj "/CN=skillspring test CA" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    2>"$tmp/log" || { cat "$tmp/log" >&2; exit 1; }

# rustls (zenoh's TLS) wants X.509 v3 end-entity certificates with the purpose they serve.
sign() { # CN EXTENSIONS
    local cn=$1 ext=$2
    openssl req -new -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
        -keyout "$out/$cn.key" -out "$tmp/$cn.csr" -subj "/CN=$cn" 2>"$tmp/log" \
        || { cat "$tmp/log" >&2; exit 1; }
    printf '%s\n' "$ext" >"$tmp/$cn.ext"
    openssl x509 -req -in "$tmp/$cn.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" \
        -CAcreateserial -CAserial "$tmp/ca.srl" -days 825 -extfile "$tmp/$cn.ext" \
        -out "$out/$cn.pem" 2>"$tmp/log" || { cat "$tmp/log" >&2; exit 1; }
}
sign router "basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature
extendedKeyUsage=serverAuth,clientAuth
subjectAltName=$router_san"
clients=(trainer robot operator mocap guest)
for cn in "${clients[@]}"; do
    sign "$cn" "basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature
extendedKeyUsage=clientAuth"
done
chmod 644 "$out"/*.pem

# The access control rules, by role. ingress is what the role sends to the router, egress
# what the router passes on to it; a rule names the key expressions it covers under PREFIX.
# A role that asks must also see the queryables it asks (egress declare_queryable), and one
# that publishes the subscribers it publishes to (egress declare_subscriber): zenoh clients
# route by the declarations they are shown, and `skill` waits for its answerer's.
p=$prefix
trainer_keys="\"$p/demos/**\", \"$p/train/**\", \"$p/model/*\", \"$p/reproduce/*\""
operator_asks="$trainer_keys, \"$p/reproducer/*/control\", \"$p/joint/*/push\""
# Pose streams: a skill's frames and the named streams (mocap); a robot's effectors (robot:).
frames="\"$p/frames/*/*\", \"$p/poses/*\""
effectors="\"$p/joint/*/effector/*\""
operator_reads="\"$p/progress/*\", \"$p/model/*\", \"$p/reproducer/*/telemetry\", \"$p/reproducer/*/stats\", $frames, $effectors"
robot_answers="\"$p/reproducer/*/control\", \"$p/joint/*/push\""
robot_publishes="\"$p/reproducer/*/telemetry\", \"$p/reproducer/*/stats\", $effectors"
robot_reads="\"$p/model/*\", $frames, $effectors"
rule() { # ID FLOW MESSAGES KEYS
    printf '      { id: "%s", permission: "allow", flows: ["%s"], messages: [%s], key_exprs: [%s] },\n' "$1" "$2" "$3" "$4"
}
{
    rule trainer-serves ingress '"declare_queryable", "reply"' "$trainer_keys"
    rule trainer-is-asked egress '"query"' "$trainer_keys"
    rule trainer-publishes ingress '"put"' "\"$p/progress/*\", \"$p/model/*\""
    rule trainer-sees-readers egress '"declare_subscriber"' "\"$p/progress/*\", \"$p/model/*\""
    rule trainer-alive ingress '"liveliness_token"' "\"$p/alive/trainer/*\""
    rule operator-asks ingress '"query"' "$operator_asks"
    rule operator-is-answered egress '"reply", "declare_queryable"' "$operator_asks"
    rule operator-subscribes ingress '"declare_subscriber"' "$operator_reads"
    rule operator-reads egress '"put"' "$operator_reads"
    rule mocap-publishes ingress '"put"' "$frames"
    rule mocap-sees-readers egress '"declare_subscriber"' "$frames"
    rule robot-serves ingress '"declare_queryable", "reply"' "$robot_answers"
    rule robot-is-asked egress '"query"' "$robot_answers"
    rule robot-publishes ingress '"put"' "$robot_publishes"
    rule robot-sees-readers egress '"declare_subscriber"' "$robot_publishes"
    rule robot-subscribes ingress '"declare_subscriber"' "$robot_reads"
    rule robot-reads egress '"put"' "$robot_reads"
    rule robot-asks-models ingress '"query"' "\"$p/model/*\""
    rule robot-gets-models egress '"reply", "declare_queryable"' "\"$p/model/*\""
    rule robot-alive ingress '"liveliness_token"' "\"$p/alive/reproducer/*\", \"$p/alive/joint-sim/*\""
    rule robot-watches-trainer ingress '"declare_liveliness_subscriber", "liveliness_query"' "\"$p/alive/trainer/*\""
    rule robot-sees-trainer egress '"liveliness_token"' "\"$p/alive/trainer/*\""
    rule guest-subscribes ingress '"declare_subscriber"' "\"$p/reproducer/*/telemetry\""
    rule guest-reads egress '"put"' "\"$p/reproducer/*/telemetry\""
} >"$tmp/rules"

policy() { # ROLE RULE...
    local role=$1
    shift
    local ids
    ids=$(printf '"%s", ' "$@")
    printf '      { id: "%s", subjects: ["%s"], rules: [%s] },\n' "$role" "$role" "${ids%, }"
}

# Settings every role shares: TLS only, with a certificate; no multicast scouting; a link
# declared lost after 3 s of silence (a robot should know soon) and redialled every 0.25-1 s,
# so that a link that comes back carries data again within about a second.
common() { # ROLE
    local cn=$1
    cat <<JSON
  scouting: { multicast: { enabled: false } },
  connect: {
    endpoints: $([ "$cn" = router ] && echo '[]' || echo "[\"$endpoint\"]"),
    retry: { period_init_ms: 250, period_max_ms: 1000, period_increase_factor: 2 },
  },
  listen: { endpoints: $([ "$cn" = router ] && echo "[\"$endpoint\"]" || echo '[]') },
  transport: {
    link: {
      protocols: ["tls"],
      tx: { lease: 3000, keep_alive: 4 },
      tls: {
        root_ca_certificate: "$out/ca.pem",
        enable_mtls: true,
JSON
    if [ "$cn" = router ]; then
        printf '        listen_certificate: "%s",\n        listen_private_key: "%s",\n' "$out/$cn.pem" "$out/$cn.key"
    else
        printf '        connect_certificate: "%s",\n        connect_private_key: "%s",\n' "$out/$cn.pem" "$out/$cn.key"
        printf '        verify_name_on_connect: true,\n'
    fi
    printf '      },\n    },\n  },\n'
}

{
    echo "// zenoh router of skillspring: mutual TLS on $endpoint, access control by certificate"
    echo "// common name (default deny). Written by deploy/secure/make-certs.sh; start it with"
    echo "// deploy/router.sh $out/router.json5"
    echo "{"
    echo '  mode: "router",'
    common router
    echo "  access_control: {"
    echo "    enabled: true,"
    echo '    default_permission: "deny",'
    echo "    rules: ["
    cat "$tmp/rules"
    echo "    ],"
    echo "    subjects: ["
    for cn in "${clients[@]}"; do
        printf '      { id: "%s", cert_common_names: ["%s"] },\n' "$cn" "$cn"
    done
    echo "    ],"
    echo "    policies: ["
    policy trainer trainer-serves trainer-is-asked trainer-publishes trainer-sees-readers trainer-alive
    policy operator operator-asks operator-is-answered operator-subscribes operator-reads
    policy mocap mocap-publishes mocap-sees-readers
    policy robot robot-serves robot-is-asked robot-publishes robot-sees-readers robot-subscribes robot-reads \
        robot-asks-models robot-gets-models robot-alive robot-watches-trainer robot-sees-trainer
    policy guest guest-subscribes guest-reads
    echo "    ],"
    echo "  },"
    echo "}"
} >"$out/router.json5"

for cn in "${clients[@]}"; do
    {
        echo "// zenoh client of skillspring as \`$cn\` (certificate CN=$cn), connecting to the router"
        echo "// at $endpoint with mutual TLS. Written by deploy/secure/make-certs.sh."
        echo "{"
        echo '  mode: "client",'
        common "$cn"
        echo "}"
    } >"$out/$cn.json5"
done
chmod 644 "$out"/*.json5
echo "make-certs.sh: wrote the CA, the certificates and keys of router ${clients[*]}, and their zenoh configs to $out"
