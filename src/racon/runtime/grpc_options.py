"""gRPC channel and server options shared by every racon service and client (one place).

Message sizes: a RetrieveBatch of 4,096 queries is about 0.4 MB and a clip's frames 4 KB,
so 64 MiB leaves room for large batches without letting one call exhaust memory.
Keepalive: clients ping an idle connection every 30 s (servers allow pings every 10 s) so
dead peers behind NAT or a load balancer are noticed; calls still carry their own deadlines.
"""

from __future__ import annotations

import ipaddress
import json

MAX_MESSAGE_BYTES = 64 * 1024 * 1024
KEEPALIVE_TIME_MS = 30_000
KEEPALIVE_TIMEOUT_MS = 10_000
MIN_PING_INTERVAL_MS = 10_000

# Deadlines, seconds: every client call passes one explicitly.
DEFAULT_DEADLINE_S = 5.0  # queries and lookups
WATCH_DEADLINE_S = 24 * 3600.0  # a change stream is long-lived, not endless
GRACE_S = 2.0  # time given to calls in flight when a server stops


def _common() -> list[tuple[str, int]]:
    return [
        ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
        ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
        ("grpc.keepalive_time_ms", KEEPALIVE_TIME_MS),
        ("grpc.keepalive_timeout_ms", KEEPALIVE_TIMEOUT_MS),
        ("grpc.keepalive_permit_without_calls", 1),
        ("grpc.http2.max_pings_without_data", 0),
    ]


def server_options() -> list[tuple[str, int]]:
    return [
        *_common(),
        ("grpc.http2.min_recv_ping_interval_without_data_ms", MIN_PING_INTERVAL_MS),
        ("grpc.http2.min_ping_interval_without_data_ms", MIN_PING_INTERVAL_MS),
        ("grpc.so_reuseport", 0),  # a second server on a taken port must fail, not share it
    ]


def channel_options() -> list[tuple[str, int]]:
    return [*_common(), ("grpc.enable_retries", 1)]


# --- several replicas behind one target -------------------------------------------------------


def balanced_target(target: str) -> str:
    """A gRPC target for one or several replicas.

    ``"10.0.0.5:50051,10.0.0.6:50051"`` (IP literals, ``localhost`` allowed) becomes the
    static list ``ipv4:...`` (or ``ipv6:...``); any other target (``host:port``,
    ``dns:///name:port`` for a name with several addresses, such as a Kubernetes headless
    Service) is returned as it is and resolved by gRPC.
    """
    parts = [p.strip() for p in target.split(",") if p.strip()]
    if len(parts) <= 1:
        return parts[0] if parts else target
    family, out = None, []
    for part in parts:
        host, sep, port = part.rpartition(":")
        host = host.strip("[]")
        if not sep or not port.isdigit():
            raise ValueError(f"'{part}' in '{target}' is not HOST:PORT")
        if host == "localhost":
            host = "127.0.0.1"
        try:
            ip = ipaddress.ip_address(host)
        except ValueError:
            raise ValueError(
                f"'{part}' in '{target}': a list of replicas takes IP addresses; for a name "
                "with several addresses use dns:///NAME:PORT"
            ) from None
        this = f"ipv{ip.version}"
        if family not in (None, this):
            raise ValueError(f"'{target}' mixes IPv4 and IPv6 addresses")
        family = this
        out.append(f"[{ip}]:{port}" if ip.version == 6 else f"{ip}:{port}")
    return f"{family}:{','.join(out)}"


def balanced_channel_options(health_service: str, retry_service: str | None = None):
    """Channel options that spread calls over every address of the target.

    ``round_robin`` picks a replica per call; client-side health checking (``grpc.health.v1``
    Watch on ``health_service``) leaves out replicas that are NOT_SERVING (starting,
    draining) or gone; calls of ``retry_service`` that fail with UNAVAILABLE before any
    answer (a replica killed under them) are retried on another replica, within their
    deadline. Only idempotent services should be named for retries.
    """
    config: dict = {
        "loadBalancingConfig": [{"round_robin": {}}],
        "healthCheckConfig": {"serviceName": health_service},
    }
    if retry_service:
        config["methodConfig"] = [
            {
                "name": [{"service": retry_service}],
                "retryPolicy": {
                    "maxAttempts": 3,
                    "initialBackoff": "0.01s",
                    "maxBackoff": "0.1s",
                    "backoffMultiplier": 2,
                    "retryableStatusCodes": ["UNAVAILABLE"],
                },
            }
        ]
    return [*channel_options(), ("grpc.service_config", json.dumps(config))]
