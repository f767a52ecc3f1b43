"""gRPC channel and server options shared by every racon service and client (one place).

Message sizes: a RetrieveBatch of 4,096 queries is about 0.4 MB and a clip's frames 4 KB,
so 64 MiB leaves room for large batches without letting one call exhaust memory.
Keepalive: clients ping an idle connection every 30 s (servers allow pings every 10 s) so
dead peers behind NAT or a load balancer are noticed; calls still carry their own deadlines.
"""

from __future__ import annotations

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
