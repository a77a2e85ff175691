#!/usr/bin/env bash
set -euo pipefail
export LC_ALL=C # the name checks below are ASCII ranges, whatever the user's locale

usage() {
    cat <<'EOF'
A test certificate authority, a certificate per role and per robot, and a zenoh configuration
for each, for skillspring on several hosts behind one zenoh router with mutual TLS and access
control.

  deploy/secure/make-certs.sh OUT_DIR ROUTER_ENDPOINT [PREFIX] [--robots ID,ID,...]
  deploy/secure/make-certs.sh add-robot DIR ID
  deploy/secure/make-certs.sh /etc/skillspring tls/10.0.0.1:7447 --robots arm1,arm2
  deploy/secure/make-certs.sh add-robot /etc/skillspring arm3

The first form makes a new site in OUT_DIR (refused if OUT_DIR already holds one). It writes,
with absolute paths inside the configs:
  OUT_DIR/ca.pem, OUT_DIR/ca.key        the CA (keep ca.key off the hosts: it signs certificates)
  OUT_DIR/<cn>.pem, OUT_DIR/<cn>.key    a certificate (common name <cn>) and its key
  OUT_DIR/<cn>.json5                    the zenoh configuration of that certificate
  OUT_DIR/router.json5                  the router's configuration and access control
  OUT_DIR/site.conf                     the endpoint, the prefix and the robots issued so far
Common names: router, trainer, operator (people and their scripts), mocap (frame sources),
guest (valid, with no rights but reading telemetry), and robot-<ID> for each robot ID (the
reproducer and joint-sim of `--robot ID`). --robots issues those robots at once.

`add-robot DIR ID` issues robot ID of the site in DIR (signed by DIR/ca.key): it writes
DIR/robot-<ID>.pem, .key and .json5, adds ID to DIR/site.conf and rewrites DIR/router.json5
with the rules of every robot issued so far (restart the router to apply them). A robot that
already has a certificate is refused. A robot ID follows the services' name rule (A-Z a-z
0-9 - _ ., not `.` or `..`) and has 1-58 characters (its common name, at most 64).

router.json5 listens on ROUTER_ENDPOINT only (a tls/ endpoint; TLS only, a client certificate
of this CA required) and holds the access control, which the router enforces by the
certificate's common name, denying whatever is not allowed (see proto/WIRE.md, "Access
control"). Each robot's rules are its own: robot-<ID> answers only reproducer/<ID>/control and
joint/<ID>/push, publishes only reproducer/<ID>/telemetry, reproducer/<ID>/stats and
joint/<ID>/effector/*, and declares only the tokens alive/reproducer/<ID>[/*] and
alive/joint-sim/<ID>[/*]; it reads models, frames, pose streams and every robot's effector
poses. The others are zenoh clients of the router: pass `--zenoh-config OUT_DIR/<cn>.json5` to
a service or to `skill`, or `zenoh_config=` to the Python client.
PREFIX (default skill) is the services' --prefix, which the rules are written for.
These are test certificates (a CA of your own, 825 days): a site with a PKI issues its own
with the same common names and the same extensions (see the openssl lines in this script).
EOF
}

fail() { # EXIT_CODE MESSAGE
    echo "make-certs.sh: $2" >&2
    exit "$1"
}

# A robot id is one chunk of a key and part of a file name: proto/src/keys.rs `check_name`.
# Its certificate's common name, robot-<id>, may have 64 characters at most (X.509).
check_robot() { # ID
    local id=$1
    if [[ ! $id =~ ^[A-Za-z0-9_.-]{1,64}$ || $id == . || $id == .. ]]; then
        fail 2 "\`$id\` is not a valid robot name: use 1-64 characters from A-Z a-z 0-9 - _ ."
    fi
    if [ ${#id} -gt 58 ]; then
        fail 2 "robot \`$id\` has ${#id} characters: a certificate's common name (robot-<id>) has at most 64, so a robot id at most 58"
    fi
}
check_endpoint() { # ENDPOINT: tls/HOST:PORT, HOST a name, an IPv4 address or [an IPv6 address]
    if [[ ! $1 =~ ^tls/(\[([0-9A-Fa-f:.]+)\]|([^]:/[]+)):([0-9]+)$ ]]; then
        fail 2 "ROUTER_ENDPOINT must be tls/HOST:PORT (e.g. tls/10.0.0.1:7447), got \`$1\`"
    fi
    host=${BASH_REMATCH[2]:-${BASH_REMATCH[3]}}
}
check_prefix() { # PREFIX
    if [[ ! $1 =~ ^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*$ ]]; then
        fail 2 "PREFIX must be key chunks of letters, digits, _ . - joined by /, got \`$1\`"
    fi
}

case "${1:-}" in
    -h | --help)
        usage
        exit 0
        ;;
    add-robot)
        mode=add-robot
        [ $# -eq 3 ] || { usage >&2; exit 2; }
        out=$2
        new_robots=("$3")
        ;;
    *)
        mode=site
        positional=()
        robots_arg=""
        while [ $# -gt 0 ]; do
            case "$1" in
                --robots)
                    [ $# -ge 2 ] || fail 2 "--robots needs a list of robot ids (arm1,arm2)"
                    robots_arg=$2
                    shift 2
                    ;;
                --robots=*)
                    robots_arg=${1#--robots=}
                    shift
                    ;;
                -*) fail 2 "unknown option \`$1\` (see --help)" ;;
                *)
                    positional+=("$1")
                    shift
                    ;;
            esac
        done
        if [ ${#positional[@]} -lt 2 ] || [ ${#positional[@]} -gt 3 ]; then
            usage >&2
            exit 2
        fi
        out=${positional[0]}
        endpoint=${positional[1]}
        prefix=${positional[2]:-skill}
        new_robots=()
        if [ -n "$robots_arg" ]; then
            IFS=, read -r -a new_robots <<<"$robots_arg"
        fi
        ;;
esac
for id in "${new_robots[@]}"; do
    check_robot "$id"
done
command -v openssl >/dev/null || fail 1 "openssl not found"

robots=() # every robot of the site, in the order issued
if [ "$mode" = site ]; then
    check_endpoint "$endpoint"
    check_prefix "$prefix"
    [ ! -e "$out/site.conf" ] && [ ! -e "$out/ca.key" ] \
        || fail 2 "$out already holds a site (its CA would be replaced): use \`add-robot $out ID\`, or another directory"
    mkdir -p "$out"
else
    [ -r "$out/site.conf" ] && [ -r "$out/ca.key" ] \
        || fail 2 "$out holds no site of make-certs.sh (site.conf and ca.key): make one with \`make-certs.sh $out ROUTER_ENDPOINT\`"
    # The state is read as data, never sourced, and checked again: a hand-edited file is caught.
    endpoint="" prefix=""
    while IFS='=' read -r name value; do
        case "$name" in
            endpoint) endpoint=$value ;;
            prefix) prefix=$value ;;
            robots) read -r -a robots <<<"$value" ;;
            '' | '#'*) ;;
            *) fail 2 "$out/site.conf: unknown setting \`$name\`" ;;
        esac
    done <"$out/site.conf"
    check_endpoint "$endpoint"
    check_prefix "$prefix"
    for id in "${robots[@]}"; do
        check_robot "$id"
    done
fi
out=$(cd "$out" && pwd)
for id in "${new_robots[@]}"; do
    for known in "${robots[@]}"; do
        [ "$id" != "$known" ] || fail 2 "robot \`$id\` already has a certificate in $out (robot-$id.pem); remove it from site.conf and its files to issue a new one"
    done
    [ ! -e "$out/robot-$id.pem" ] || fail 2 "$out/robot-$id.pem exists but site.conf does not list \`$id\`: remove the file, or add the id to site.conf"
    robots+=("$id")
done
umask 077 # keys readable by their owner only
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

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
    chmod 644 "$out/$cn.pem"
}
client_ext="basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature
extendedKeyUsage=clientAuth"

roles=(trainer operator mocap guest)
if [ "$mode" = site ]; then
    openssl req -x509 -new -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
        -keyout "$out/ca.key" -out "$out/ca.pem" -days 825 -subj "/CN=skillspring test CA" \
        -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
        2>"$tmp/log" || { cat "$tmp/log" >&2; exit 1; }
    chmod 644 "$out/ca.pem"
    # The router's certificate names the host clients connect to (verified on connect).
    if [[ $host =~ ^[0-9.]+$ || $host == *:* ]]; then
        router_san="IP:$host"
    else
        router_san="DNS:$host"
    fi
    sign router "basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature
extendedKeyUsage=serverAuth,clientAuth
subjectAltName=$router_san"
    for cn in "${roles[@]}"; do
        sign "$cn" "$client_ext"
    done
fi
for id in "${new_robots[@]}"; do
    sign "robot-$id" "$client_ext"
done

# The access control rules. ingress is what a subject sends to the router, egress what the
# router passes on to it; a rule names the key expressions it covers under PREFIX. A subject
# that asks must also see the queryables it asks (egress declare_queryable), and one that
# publishes the subscribers it publishes to (egress declare_subscriber): zenoh clients route by
# the declarations they are shown, and `skill` waits for its answerer's. zenoh's rules cannot
# say "the robot's own id", so each robot gets its own rules for what it writes; what it reads
# is one set of rules for all.
p=$prefix
trainer_keys="\"$p/demos/**\", \"$p/train/**\", \"$p/model/*\", \"$p/reproduce/*\""
operator_asks="$trainer_keys, \"$p/reproducer/*/control\", \"$p/joint/*/push\""
# Pose streams: a skill's frames and the named streams (mocap); a robot's effectors (robot:).
frames="\"$p/frames/*/*\", \"$p/poses/*\""
effectors="\"$p/joint/*/effector/*\""
operator_reads="\"$p/progress/*\", \"$p/model/*\", \"$p/reproducer/*/telemetry\", \"$p/reproducer/*/stats\", $frames, $effectors"
robots_publish="\"$p/reproducer/*/telemetry\", \"$p/reproducer/*/stats\", $effectors"
robot_reads="\"$p/model/*\", $frames, $effectors"
rule() { # ID FLOW MESSAGES KEYS
    printf '      { id: "%s", permission: "allow", flows: ["%s"], messages: [%s], key_exprs: [%s] },\n' "$1" "$2" "$3" "$4"
}
robot_rules() { # ID: what robot ID alone may write, and the queries it alone is asked
    local id=$1 r="robot-$1"
    local answers="\"$p/reproducer/$id/control\", \"$p/joint/$id/push\""
    rule "$r-serves" ingress '"declare_queryable", "reply"' "$answers"
    rule "$r-is-asked" egress '"query"' "$answers"
    rule "$r-publishes" ingress '"put"' \
        "\"$p/reproducer/$id/telemetry\", \"$p/reproducer/$id/stats\", \"$p/joint/$id/effector/*\""
    # A reproducer's token: alive/reproducer/<robot> or alive/reproducer/<robot>/<effector>.
    rule "$r-alive" ingress '"liveliness_token"' \
        "\"$p/alive/reproducer/$id\", \"$p/alive/reproducer/$id/*\", \"$p/alive/joint-sim/$id\", \"$p/alive/joint-sim/$id/*\""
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
    # Which services are up (a robot's reproducers, each its own token): read-only.
    rule operator-watches ingress '"declare_liveliness_subscriber", "liveliness_query"' "\"$p/alive/**\""
    rule operator-sees-alive egress '"liveliness_token"' "\"$p/alive/**\""
    rule mocap-publishes ingress '"put"' "$frames"
    rule mocap-sees-readers egress '"declare_subscriber"' "$frames"
    # Seeing who reads any robot's keys writes nothing (the put is checked on ingress), and a
    # subscriber declared with a wildcard (reproducer/*/telemetry) must reach every publisher.
    rule robots-see-readers egress '"declare_subscriber"' "$robots_publish"
    rule robots-subscribe ingress '"declare_subscriber"' "$robot_reads"
    rule robots-read egress '"put"' "$robot_reads"
    rule robots-ask-models ingress '"query"' "\"$p/model/*\""
    rule robots-get-models egress '"reply", "declare_queryable"' "\"$p/model/*\""
    rule robots-watch-trainer ingress '"declare_liveliness_subscriber", "liveliness_query"' "\"$p/alive/trainer/*\""
    rule robots-see-trainer egress '"liveliness_token"' "\"$p/alive/trainer/*\""
    for id in "${robots[@]}"; do
        robot_rules "$id"
    done
    rule guest-subscribes ingress '"declare_subscriber"' "\"$p/reproducer/*/telemetry\""
    rule guest-reads egress '"put"' "\"$p/reproducer/*/telemetry\""
} >"$tmp/rules"

policy() { # SUBJECT RULE...
    local subject=$1
    shift
    local ids
    ids=$(printf '"%s", ' "$@")
    printf '      { id: "%s", subjects: ["%s"], rules: [%s] },\n' "$subject" "$subject" "${ids%, }"
}

# Settings every certificate's config shares: TLS only, with a certificate; no multicast
# scouting; a link declared lost after 3 s of silence (a robot should know soon) and redialled
# every 0.25-1 s, so that a link that comes back carries data again within about a second.
common() { # CN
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
    echo "// common name (default deny), robots: ${robots[*]:-none yet}. Written by"
    echo "// deploy/secure/make-certs.sh (add-robot rewrites it); start it with"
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
    for cn in "${roles[@]}"; do
        printf '      { id: "%s", cert_common_names: ["%s"] },\n' "$cn" "$cn"
    done
    for id in "${robots[@]}"; do
        printf '      { id: "robot-%s", cert_common_names: ["robot-%s"] },\n' "$id" "$id"
    done
    echo "    ],"
    echo "    policies: ["
    policy trainer trainer-serves trainer-is-asked trainer-publishes trainer-sees-readers trainer-alive
    policy operator operator-asks operator-is-answered operator-subscribes operator-reads \
        operator-watches operator-sees-alive
    policy mocap mocap-publishes mocap-sees-readers
    for id in "${robots[@]}"; do
        r="robot-$id"
        policy "$r" "$r-serves" "$r-is-asked" "$r-publishes" "$r-alive" robots-see-readers \
            robots-subscribe robots-read robots-ask-models robots-get-models robots-watch-trainer \
            robots-see-trainer
    done
    policy guest guest-subscribes guest-reads
    echo "    ],"
    echo "  },"
    echo "}"
} >"$tmp/router.json5"

client_config() { # CN WHAT
    local cn=$1
    {
        echo "// zenoh client of skillspring as $2 (certificate CN=$cn), connecting to the router"
        echo "// at $endpoint with mutual TLS. Written by deploy/secure/make-certs.sh."
        echo "{"
        echo '  mode: "client",'
        common "$cn"
        echo "}"
    } >"$out/$cn.json5"
    chmod 644 "$out/$cn.json5"
}
written=()
if [ "$mode" = site ]; then
    for cn in "${roles[@]}"; do
        client_config "$cn" "\`$cn\`"
    done
    written=(router "${roles[@]}")
fi
for id in "${new_robots[@]}"; do
    client_config "robot-$id" "robot \`$id\`'s reproducer and joint-sim"
    written+=("robot-$id")
done

# The state add-robot reads; written last, with the router's rules, so that a failed run
# leaves the previous pair.
{
    echo "# The site of deploy/secure/make-certs.sh in this directory, read by \`add-robot\`."
    echo "endpoint=$endpoint"
    echo "prefix=$prefix"
    echo "robots=${robots[*]}"
} >"$tmp/site.conf"
chmod 644 "$tmp/router.json5" "$tmp/site.conf"
mv "$tmp/router.json5" "$out/router.json5"
mv "$tmp/site.conf" "$out/site.conf"
if [ "$mode" = site ]; then
    echo "make-certs.sh: wrote the CA, the certificates, keys and zenoh configs of ${written[*]}, and site.conf, to $out"
else
    echo "make-certs.sh: wrote the certificate, key and zenoh config of ${written[*]} to $out, and router.json5 with the rules of robots ${robots[*]} (restart the router to apply them)"
fi
