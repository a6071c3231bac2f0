"""A sender's sample times placed on the receiver's clock, from arrival times alone (no clock sync).

A robot PC stamps each velocity sample with its own clock, t_k; the workstation reads the frame's last byte at
a_k on its own. With w the frame's wire time at the line's baud rate (the last byte cannot arrive earlier than
w after the first left) and d_k >= 0 the rest of the transport delay (the sender's and the receiver's
scheduling, buffers):

    a_k = t_k + theta + w + d_k        theta: the receiver's clock minus the sender's

so each sample bounds the offset from above, theta <= a_k - w - t_k, and the lowest bound over a window,

    theta_hat = min_{j in window} (a_j - w - t_j) = theta + min_j d_j ,

is off by the smallest transport delay seen, not by a typical one (the lowest-delay filter of NTP and of PTP
servos). A sample is placed at t_k + theta_hat. The window (``window`` samples, 10 s at 30 Hz by default) lets
the estimate follow the drift of two free-running crystals (tens of ppm: under 1 ms in 10 s).

A bound more than ``reset_ns`` away from the estimate, above or below, is an outlier: its sample is not
placed (``place`` returns None) and counted in ``outliers``. That is a stray or forged frame stamped far off (one
stamped an hour ahead would otherwise pull the estimate an hour down and make every later sample an hour
early), or the head of a backlog read after the receiver stalled for longer than ``reset_ns`` (a shorter stall
keeps the estimate, and its backlog is placed where it belongs). ``reset_after`` outliers in a row (1 s at
30 Hz) are a sender whose clock jumped (restarted on another clock, or stepped): the estimate starts again from
the newest, and ``resets`` counts it.

``wire_ns`` must be a time the line really takes (a UART at its baud rate, or an emulated line paced so); on a
line that delivers faster (a socket, USB CDC-ACM, an unpaced pseudo-terminal) pass 0, or samples are placed up
to ``wire_ns`` early.

``ArrivalClock`` is built once and ``place()``d per sample; it keeps a fixed-size deque and allocates nothing
else per sample.
"""

from __future__ import annotations

from collections import deque

#: samples whose bounds are kept: 10 s of a 30 Hz stream
DEFAULT_WINDOW = 300
#: a bound this far from the estimate is an outlier ...
DEFAULT_RESET_NS = 1_000_000_000
#: ... and this many in a row (1 s at 30 Hz) mean the sender's clock jumped: start again
DEFAULT_RESET_AFTER = 30


class ArrivalClock:
    """``place(sample_time_ns, arrival_ns) -> placed_ns`` on the receiver's clock (module docstring).

    ``wire_ns``: a frame's wire time (``velocity_frame.wire_time_ns(FRAME_SIZE, baudrate)``). ``offset_ns`` is
    the current estimate theta_hat (None before the first sample); ``outliers`` counts samples not placed,
    ``resets`` clock jumps.
    """

    def __init__(self, wire_ns: int, window: int = DEFAULT_WINDOW, reset_ns: int = DEFAULT_RESET_NS,
                 reset_after: int = DEFAULT_RESET_AFTER) -> None:
        if window < 1 or reset_after < 1:
            raise ValueError(f"window and reset_after must be at least 1 sample, got {window}, {reset_after}")
        self.wire_ns = int(wire_ns)
        self.window = int(window)
        self.reset_ns = int(reset_ns)
        self.reset_after = int(reset_after)
        self.resets = 0
        self.outliers = 0
        self._outlying = 0  # outliers in a row
        self._index = 0
        self._minima: deque[tuple[int, int]] = deque()  # (index, bound), bounds increasing: a monotonic queue

    @property
    def offset_ns(self) -> int | None:
        return self._minima[0][1] if self._minima else None

    def place(self, sample_time_ns: int, arrival_ns: int) -> int | None:
        bound = arrival_ns - self.wire_ns - sample_time_ns
        minima = self._minima
        if minima and abs(bound - minima[0][1]) > self.reset_ns:
            self._outlying += 1
            if self._outlying < self.reset_after:
                self.outliers += 1
                return None
            minima.clear()  # reset_after outliers in a row: the sender's clock jumped
            self.resets += 1
        self._outlying = 0
        while minima and minima[-1][1] >= bound:
            minima.pop()
        minima.append((self._index, bound))
        if minima[0][0] <= self._index - self.window:
            minima.popleft()
        self._index += 1
        return sample_time_ns + minima[0][1]
