"""zenoh key expressions, ``rtp/<process>/<stream>``: every key of the bus (docs/WIRE.md). Pure."""

from __future__ import annotations

PREFIX = "rtp"
DEVICES = ("puma", "two_link", "camera", "workstation", "observer", "launcher")


def key(device: str, stream: str) -> str:
    """``rtp/<device>/<stream>``; both parts must be plain identifiers (no wildcards or slashes)."""
    for part, name in ((device, "device"), (stream, "stream")):
        if not part or not all(c.isalnum() or c == "_" for c in part):
            raise ValueError(f"{name} must be a non-empty identifier of letters, digits and _, got {part!r}")
    return f"{PREFIX}/{device}/{stream}"


PUMA_STATE = key("puma", "state")
PUMA_TRUTH = key("puma", "truth")
PUMA_VELOCITY = key("puma", "velocity")
PUMA_TRUE_VELOCITY = key("puma", "true_velocity")
TWO_LINK_STATE = key("two_link", "state")
TWO_LINK_TRUTH = key("two_link", "truth")
CAMERA_FRAME = key("camera", "frame")
ESTIMATE = key("observer", "estimate")
WORKSTATION_VELOCITY = key("workstation", "velocity")
WORKSTATION_STATUS = key("workstation", "status")
LAUNCHER_CONTROL = key("launcher", "control")
#: the run's resolved config and seed, JSON, put by the launcher while it waits for its processes (``rtp node``)
LAUNCHER_CONFIG = key("launcher", "config")
#: clock pings of a device on another host (``rtp/<device>/clock_ping``), the launcher's echoes with its own clock
#: (``rtp/launcher/clock``), and each device's estimate of the offset (``rtp/<device>/clock``)
ALL_CLOCK_PINGS = f"{PREFIX}/*/clock_ping"
LAUNCHER_CLOCK = key("launcher", "clock")
ALL_CLOCKS = f"{PREFIX}/*/clock"


def health(device: str) -> str:
    return key(device, "health")


ALL_HEALTH = f"{PREFIX}/*/health"
ALL = f"{PREFIX}/**"
