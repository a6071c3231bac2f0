"""The arrival clock: a sender's stamps placed on the receiver's clock from arrival times alone."""

from __future__ import annotations

import random

import pytest

from rt_pipeline.rt.arrival_clock import ArrivalClock
from rt_pipeline.wire.velocity_frame import FRAME_SIZE, wire_time_ns

WIRE_NS = wire_time_ns(FRAME_SIZE, 115200)
PERIOD_NS = 33_333_333


def stream(offset_ns: int, n: int, rng: random.Random, drift_ppm: float = 0.0, min_delay_ns: int = 0):
    """(sender stamp, receiver arrival) of n samples at 30 Hz: wire time plus a random delay of at least
    min_delay_ns, the sender's clock offset_ns behind and drifting by drift_ppm."""
    for k in range(n):
        t_receiver = 5_000_000_000 + k * PERIOD_NS
        t_sender = t_receiver - offset_ns - round(t_receiver * drift_ppm * 1e-6)
        delay = min_delay_ns + int(rng.expovariate(1 / 400_000))  # scheduling: 0.4 ms mean, long tail
        yield t_sender, t_receiver + WIRE_NS + delay, t_receiver


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("offset_s", [-1000.0, 0.0, 1000.0, 3.7e5])
def test_the_offset_is_recovered_to_the_smallest_delay(seed: int, offset_s: float) -> None:
    rng = random.Random(seed)
    clock = ArrivalClock(WIRE_NS)
    errors = []
    for k, (t_sender, arrival, t_true) in enumerate(stream(round(offset_s * 1e9), 600, rng, min_delay_ns=50_000)):
        placed = clock.place(t_sender, arrival)
        assert placed <= arrival - WIRE_NS  # never after the frame could have left the sender
        if k >= 30:  # after one second
            errors.append(placed - t_true)
    assert min(errors) >= 50_000 and max(errors) < 200_000  # the smallest delay seen, not a typical one


def test_the_estimate_follows_a_drifting_sender_clock() -> None:
    rng = random.Random(7)
    clock = ArrivalClock(WIRE_NS)  # a 10 s window
    late = [clock.place(ts, a) - t for k, (ts, a, t) in enumerate(stream(0, 30 * 600, rng, drift_ppm=50.0))
            if k > 300]
    assert max(abs(e) for e in late) < 1_000_000  # 50 ppm over 10 min is 30 ms; the window keeps it under 1 ms


def test_a_sender_restarted_on_another_clock_is_followed() -> None:
    rng = random.Random(3)
    clock = ArrivalClock(WIRE_NS)
    for ts, a, _ in stream(0, 100, rng):
        clock.place(ts, a)
    ahead = [clock.place(ts, a) - t for ts, a, t in stream(-5_000_000_000, 100, rng)]  # now 5 s ahead: lower
    assert abs(clock.offset_ns + 5_000_000_000) < 5_000_000 and all(abs(e) < 5_000_000 for e in ahead)
    assert clock.resets == 0  # a lower bound is taken at once, no reset needed
    behind = [clock.place(ts, a) - t for ts, a, t in stream(7_000_000_000, 60, rng)]  # 7 s behind: higher
    assert clock.resets == 1  # after 30 bounds in a row above the estimate (1 s)
    assert all(abs(e) < 5_000_000 for e in behind[30:])


def test_a_receiver_that_stalled_places_its_backlog_where_it_belongs() -> None:
    """1.2 s without reading, then 36 samples at once: their bounds are high only as long as the stall lasted,
    so the estimate stays and every sample keeps its own time (none collapses onto another)."""
    rng = random.Random(5)
    clock = ArrivalClock(WIRE_NS)
    samples = list(stream(0, 200, rng))
    stall_from, stall_to = samples[100][1], samples[100][1] + 1_200_000_000
    placed = []
    for ts, a, t in samples:
        arrival = stall_to if stall_from <= a < stall_to else a
        placed.append(clock.place(ts, arrival) - t)
    assert clock.resets == 0 and all(abs(e) < 5_000_000 for e in placed[30:])


def test_bad_window_is_refused() -> None:
    with pytest.raises(ValueError, match="window"):
        ArrivalClock(WIRE_NS, window=0)
    with pytest.raises(ValueError, match="reset_after"):
        ArrivalClock(WIRE_NS, reset_after=0)
