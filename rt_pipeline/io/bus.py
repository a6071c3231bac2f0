"""The zenoh bus: sessions on explicit loopback endpoints, per-stream QoS, subscribers that never block zenoh.

Sessions are built from a ``BusConfig``: peer mode, listeners and connections on explicit tcp/127.0.0.1
endpoints, multicast scouting off. zenoh's own default multicasts scouting packets to 224.0.0.224 on the
machine's external interface and listens on every interface; this project never uses it. A process listens on
an ephemeral loopback port and connects to one hub endpoint; gossip then meshes the peers directly. For runs
across machines, give ``listen``/``connect`` endpoints on the machines' addresses or a router (``mode`` "client").

``BusConfig(zenoh_config_file=...)`` loads a zenoh JSON5 config file (user/password authentication and access
control, ``rt_pipeline.io.security``, docs/SECURITY.md) and fills in our loopback settings for every key the
file leaves unset. ``BusConfig.warnings()`` checks the effective config (listening on all interfaces, multicast
scouting on) and ``Bus`` prints those warnings on stderr when it joins the bus, so every ``rtp`` process says so.

Quality of service per stream comes from ``rt_pipeline.wire.qos`` (shared with the emulators). Subscribers
are handlers only: a latest-value ring channel for state and frames, a FIFO for events; nothing runs inside
zenoh's threads.
"""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import json
import re
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from rt_pipeline.errors import ConfigError
from rt_pipeline.rt.clock import RealClock
from rt_pipeline.rt.zenoh_config import session_config
from rt_pipeline.wire.messages import RobotState
from rt_pipeline.wire.qos import session_settings, stream_qos


@dataclass(frozen=True)
class BusConfig:
    """How a process joins the bus. Defaults keep every packet on 127.0.0.1.

    ``zenoh_config_file``: a zenoh JSON5 (or JSON/YAML) config file. Its settings come first; each of ours
    (mode, listen and connect endpoints, multicast scouting, shared memory) is applied unless the file sets that
    key, and ``extra`` is applied last. A relative ``transport/auth/usrpwd/dictionary_file`` in it is taken
    relative to the file's folder.
    """

    mode: str = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    shared_memory: bool = True
    extra: tuple[tuple[str, str], ...] = field(default=())  # (key, json5 value) pairs, e.g. access control
    zenoh_config_file: str | None = None

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"bus mode must be peer, client or router, got {self.mode!r}")
        for endpoint in (*self.listen, *self.connect):
            if not isinstance(endpoint, str) or "/" not in endpoint:
                raise ValueError(f"a zenoh endpoint looks like tcp/127.0.0.1:7447, got {endpoint!r}")
        if self.zenoh_config_file is not None:
            object.__setattr__(self, "zenoh_config_file", str(self.zenoh_config_file))
            if not Path(self.zenoh_config_file).is_file():
                raise ConfigError(self.zenoh_config_file, "", "zenoh config file not found")

    def zenoh_config(self) -> zenoh.Config:
        settings = session_settings(self.mode, self.listen, self.connect, self.multicast_scouting, self.shared_memory)
        return session_config(settings, self.zenoh_config_file, self.extra)

    def warnings(self) -> list[str]:
        """Config checks a user should hear about (listening on all interfaces, multicast scouting)."""
        return zenoh_config_warnings(self.zenoh_config())


# zenoh's own defaults where a config leaves a key unset (DEFAULT_CONFIG.json5 of zenoh 1.x)
_ZENOH_DEFAULT_LISTEN = {"router": ["tcp/[::]:7447"], "peer": ["tcp/[::]:0"], "client": []}
_NETWORK_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")


def listens_on_all_interfaces(endpoint: str) -> bool:
    """``tcp/0.0.0.0:7447``, ``tcp/[::]:7447``, ``tcp/:7447`` (also udp, tls, quic, ws; ``#``/``?`` metadata
    ignored): a listener every machine on the network can reach."""
    protocol, _, address = endpoint.partition("/")
    if protocol not in _NETWORK_PROTOCOLS:
        return False
    address = re.split(r"[?#]", address, maxsplit=1)[0]
    host = address.rsplit(":", 1)[0] if ":" in address else address
    host = host.strip("[]")
    if not host:
        return True
    try:
        return ipaddress.ip_address(host).is_unspecified
    except ValueError:  # a host name
        return False


def zenoh_config_warnings(config: zenoh.Config) -> list[str]:
    """Warnings about an effective zenoh config: listeners on all interfaces, multicast scouting on."""
    mode = json.loads(config.get_json("mode")) or "peer"
    listen = json.loads(config.get_json("listen/endpoints"))
    if isinstance(listen, dict):  # per-mode endpoints
        listen = listen.get(mode, _ZENOH_DEFAULT_LISTEN[mode])
    out = [f"zenoh listens on all interfaces ({endpoint}): anyone on the network can connect"
           for endpoint in listen if listens_on_all_interfaces(endpoint)]
    multicast = json.loads(config.get_json("scouting/multicast/enabled"))
    if isinstance(multicast, dict):  # per-mode value
        multicast = multicast.get(mode)
    if multicast is None or multicast:  # unset means zenoh's default: on
        out.append("zenoh multicast scouting is on: scouting packets go out on the external interface")
    return out


class Bus:
    """One zenoh session per process; publishers and subscribers with the QoS of their stream."""

    def __init__(self, config: BusConfig | None = None) -> None:
        self.config = config or BusConfig()
        zenoh_config = self.config.zenoh_config()
        for warning in zenoh_config_warnings(zenoh_config):
            print(f"warning: {warning}", file=sys.stderr, flush=True)
        self.session = zenoh.open(zenoh_config)
        self._declared: list = []

    def publisher(self, key_expr: str) -> zenoh.Publisher:
        qos = stream_qos(key_expr)
        pub = self.session.declare_publisher(
            key_expr, congestion_control=getattr(zenoh.CongestionControl, qos.congestion_control),
            priority=getattr(zenoh.Priority, qos.priority), express=qos.express)
        self._declared.append(pub)
        return pub

    def subscribe_latest(self, key_expr: str, capacity: int = 1) -> zenoh.Subscriber:
        """Keeps the newest ``capacity`` samples and never blocks zenoh (state, frames)."""
        sub = self.session.declare_subscriber(key_expr, zenoh.handlers.RingChannel(capacity))
        self._declared.append(sub)
        return sub

    def subscribe_fifo(self, key_expr: str, capacity: int = 4096) -> zenoh.Subscriber:
        """Every sample in order; when full, zenoh's receive thread waits (size it for the stream's rate)."""
        sub = self.session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(capacity))
        self._declared.append(sub)
        return sub

    def wait_matched(self, publisher: zenoh.Publisher, timeout_s: float = 5.0) -> bool:
        """Wait until some subscriber matches the publisher (so the first messages are not published to nobody)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if publisher.matching_status.matching:
                return True
            time.sleep(0.005)
        return False

    def close(self) -> None:
        for item in reversed(self._declared):
            with contextlib.suppress(Exception):  # already gone with the session is fine
                item.undeclare()
        self._declared.clear()
        self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A currently free TCP port on ``host`` (for a hub endpoint)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.bind((host.strip("[]"), 0))
        return s.getsockname()[1]


def resolve_hub(endpoint: str) -> str:
    """``tcp/HOST:PORT`` as given, or with a free port on HOST in place of port 0."""
    host, _, port = endpoint.removeprefix("tcp/").rpartition(":")
    return endpoint if int(port) != 0 else f"tcp/{host}:{free_tcp_port(host)}"


def _publish_pattern(hub: str, key_expr: str, rate_hz: float, count: int) -> int:
    """Publish ``count`` RobotState messages at ``rate_hz`` on absolute deadlines (tests and benchmarks)."""
    with Bus(BusConfig(connect=(hub,))) as bus:
        pub = bus.publisher(key_expr)
        if not bus.wait_matched(pub, 10.0):
            return 3
        clock = RealClock()
        period = int(1e9 / rate_hz)
        t0 = clock.now_ns() + period
        q = (0.1, -0.2, 0.3, 0.0, 0.5, -0.1)
        for seq in range(count):
            clock.sleep_until(t0 + seq * period)
            pub.put(RobotState(seq, clock.now_ns(), q, q, (0.0, 0.0, 0.8), (1.0, 0.0, 0.0, 0.0)).encode())
        time.sleep(0.5)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m rt_pipeline.io.bus publish HUB [--key K] [--rate HZ] [--count N]``"""
    parser = argparse.ArgumentParser(prog="python -m rt_pipeline.io.bus")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("publish", help="publish a test pattern of state messages")
    p.add_argument("hub", help="endpoint to connect to, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--key", default="rtp/test/state")
    p.add_argument("--rate", type=float, default=1000.0)
    p.add_argument("--count", type=int, default=10000)
    args = parser.parse_args(argv)
    return _publish_pattern(args.hub, args.key, args.rate, args.count)


if __name__ == "__main__":
    raise SystemExit(main())
