"""How the client's zenoh session is configured: from a file as it is, or, without one, with
multicast scouting off, listening nowhere by default, and the services' retry of endpoints
that are not up yet."""

from __future__ import annotations

import json
from typing import Sequence

import zenoh

from .errors import InvalidInput

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def session_config(connect: str | Sequence[str] | None, zenoh_config: str | None, mode: str,
                   listen: Sequence[str] | None) -> tuple[zenoh.Config, list[str]]:  # fmt: skip
    """The session's configuration and the endpoints it connects to (InvalidInput for a file
    zenoh refuses or a bad endpoint)."""
    if zenoh_config is not None:
        try:
            config = zenoh.Config.from_file(str(zenoh_config))
        except Exception as e:  # zenoh raises its own ZError
            raise InvalidInput(f"{zenoh_config}: {e}") from None
        endpoints = [] if connect in (None, DEFAULT_ENDPOINT) else _list(connect)
    else:
        config = zenoh.Config()
        config.insert_json5("scouting/multicast/enabled", "false")
        # An endpoint not up yet (a trainer starting) is tried again within 250 ms, then
        # every second at most, as the services do (proto/src/link.rs: RETRY).
        config.insert_json5("connect/retry", "{ period_init_ms: 250, period_max_ms: 1000, period_increase_factor: 2 }")
        config.insert_json5("mode", json.dumps(mode))
        endpoints = _list(connect)
        listen = list(listen or []) if mode == "peer" else []
        _insert_endpoints(config, "listen/endpoints", listen)
    if endpoints:
        _insert_endpoints(config, "connect/endpoints", endpoints)
    return config, endpoints


def _insert_endpoints(config, key: str, endpoints: list[str]) -> None:
    try:
        config.insert_json5(key, json.dumps(endpoints))
    except Exception:  # zenoh's ZError carries its source location, not a user's message
        raise InvalidInput(
            f"bad zenoh endpoint in {endpoints}: use <protocol>/<address>, e.g. tcp/127.0.0.1:7447"
        ) from None


def _list(endpoints) -> list[str]:
    if endpoints is None:
        return []
    return [endpoints] if isinstance(endpoints, str) else list(endpoints)
