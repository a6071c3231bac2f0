"""Every exception the project raises on purpose, in one hierarchy.

``UserError`` and its subclasses are what a user can cause and mend (a config, a command line, a file, a set whose
observer cannot be designed): the ``rtp`` command prints one line and exits with status 2. ``LaunchError``: a run
could not start or one of its processes failed (status 1). ``WireError``: bytes that are not a valid message (a
decoder counts it and goes on). This module imports nothing of the project, so every layer (the emulators too)
may import it.
"""

from __future__ import annotations


class RtpError(Exception):
    """Base of the project's exceptions."""


class UserError(RtpError):
    """An error the user can mend; ``str(err)`` is one line that names the file, key or value at fault."""


def _one_line(text: str) -> str:
    """The text with control characters escaped, so that a message stays on one line."""
    return text if text.isprintable() else text.encode("unicode_escape").decode("ascii")


class ConfigError(UserError, ValueError):
    """A configuration problem: ``str(err)`` is ``file: key: what is wrong (allowed: ...)``."""

    def __init__(self, file: object, key: str, message: str) -> None:
        self.file = _one_line(str(file))
        self.key = _one_line(key)
        self.message = _one_line(message)
        super().__init__(f"{self.file}: {self.key}: {self.message}" if self.key else f"{self.file}: {self.message}")


class DesignError(UserError):
    """An observer cannot be designed for the config: ``condition`` names what failed (a rank condition, the LMI
    of Eq. 3-23, a common Lyapunov matrix); ``max_beta`` is the largest feasible beta when it is known."""

    def __init__(self, condition: str, message: str, max_beta: float | None = None) -> None:
        self.condition = condition
        self.max_beta = max_beta
        super().__init__(message)


class PolytopeInfeasibleError(DesignError):
    """No common Lyapunov matrix over a velocity box; ``bound`` names the interval(s) whose shrinking restores
    feasibility (or beta / decay_rate when even the box centre is infeasible)."""

    def __init__(self, bound: str, message: str) -> None:
        self.bound = bound
        super().__init__("common Lyapunov matrix", message)


class EstimatorUnavailableError(UserError):
    """The estimator named in the config cannot be built for this set (the message says why)."""


class FrameSourceError(UserError):
    """A frame source cannot be opened or read (the message names its URL)."""


class RecordingError(UserError):
    """A file that is not a recording made by rtp, or one that cannot be read at all (the message names it)."""


class LabError(UserError):
    """The emulated lab cannot play the config: a robot cannot follow its motion or reach its layout (the
    message names the config keys that shape it)."""


class LaunchError(RtpError, RuntimeError):
    """A run could not start or a process failed; the message names the process."""


class WireError(RtpError, ValueError):
    """A byte string that is not a valid message."""
