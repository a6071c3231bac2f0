"""The emulated devices' zenoh session: the lab PCs' side of the network (docs/WIRE.md).

Built from the same shared settings as the workstation's bus (``rt_pipeline.wire.qos``): peer mode, loopback
endpoints, multicast scouting off, each stream with its own priority and congestion control. In a secured run
the device joins with its role's zenoh file (``zenoh_config_file``: a client of the run's router, with the
role's user name and password), whose settings win over these (``rt_pipeline.rt.zenoh_config``).
"""

from __future__ import annotations

import zenoh

from rt_pipeline.rt.zenoh_config import session_config
from rt_pipeline.wire.qos import session_settings, stream_qos


class DeviceSession:
    """One zenoh session for a device process; ``publisher(key)`` with the stream's QoS."""

    def __init__(self, connect: tuple[str, ...], listen: tuple[str, ...] = ("tcp/127.0.0.1:0",),
                 mode: str = "peer", zenoh_config_file: str | None = None) -> None:
        self.session = zenoh.open(session_config(session_settings(mode, listen, connect), zenoh_config_file))

    def publisher(self, key_expr: str) -> zenoh.Publisher:
        qos = stream_qos(key_expr)
        return self.session.declare_publisher(
            key_expr, congestion_control=getattr(zenoh.CongestionControl, qos.congestion_control),
            priority=getattr(zenoh.Priority, qos.priority), express=qos.express)

    def subscribe_latest(self, key_expr: str, capacity: int = 1) -> zenoh.Subscriber:
        return self.session.declare_subscriber(key_expr, zenoh.handlers.RingChannel(capacity))

    def subscribe_fifo(self, key_expr: str, capacity: int = 4096) -> zenoh.Subscriber:
        return self.session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(capacity))

    def close(self) -> None:
        self.session.close()
