"""Quality of service per stream and the zenoh session settings every process uses (docs/WIRE.md).

Pure data, shared by the workstation's bus (``rt_pipeline.io.bus``) and the emulators' devices, so both sides
of a link agree without importing each other. Names are zenoh's enum member names.

Velocities and state go at real-time priorities with BLOCK congestion control (nothing dropped silently);
frames at DATA priority with DROP (a late frame is worth nothing); health and status in the background; clock
pings at INTERACTIVE_LOW with DROP. DROP
traffic does not share a priority with BLOCK traffic: in zenoh, BLOCK traffic at one priority can stall DROP
traffic at the same priority.
"""

from __future__ import annotations

import json
from dataclasses import dataclass


@dataclass(frozen=True)
class StreamQos:
    priority: str  # zenoh.Priority member name
    congestion_control: str  # zenoh.CongestionControl member name
    express: bool


STREAMS: dict[str, StreamQos] = {
    "velocity": StreamQos("REAL_TIME", "BLOCK", True),
    "true_velocity": StreamQos("INTERACTIVE_HIGH", "BLOCK", True),
    "state": StreamQos("INTERACTIVE_HIGH", "BLOCK", True),
    "truth": StreamQos("INTERACTIVE_HIGH", "BLOCK", True),
    "estimate": StreamQos("DATA_HIGH", "BLOCK", True),
    "frame": StreamQos("DATA", "DROP", False),
    "health": StreamQos("DATA_LOW", "DROP", False),
    "status": StreamQos("DATA_LOW", "DROP", False),
    "control": StreamQos("INTERACTIVE_HIGH", "BLOCK", True),
    # a host's clock pings and their echoes: a lost one is a lost sample, a wait would skew it (and would hold
    # zenoh's thread, where the launcher echoes)
    "clock_ping": StreamQos("INTERACTIVE_LOW", "DROP", False),
    "clock": StreamQos("INTERACTIVE_LOW", "DROP", False),
}


def stream_qos(key_expr: str) -> StreamQos:
    """QoS of ``rtp/<device>/<stream>`` by its stream name (control QoS for unknown streams)."""
    return STREAMS.get(key_expr.rsplit("/", 1)[-1], STREAMS["control"])


def session_settings(mode: str = "peer", listen: tuple[str, ...] = ("tcp/127.0.0.1:0",),
                     connect: tuple[str, ...] = (), multicast_scouting: bool = False,
                     shared_memory: bool = True) -> list[tuple[str, str]]:
    """(key, JSON5 value) pairs for ``zenoh.Config.insert_json5``: loopback and no multicast by default.

    zenoh's own default multicasts scouting packets to 224.0.0.224 on the external interface and listens on
    every interface; this project never uses it.
    """
    return [
        ("mode", json.dumps(mode)),
        ("scouting/multicast/enabled", json.dumps(multicast_scouting)),
        ("listen/endpoints", json.dumps(list(listen))),
        ("connect/endpoints", json.dumps(list(connect))),
        ("transport/shared_memory/enabled", json.dumps(shared_memory)),
    ]
