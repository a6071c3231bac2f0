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


def placed_errors(clock: ArrivalClock, samples) -> list[int | None]:
    out = []
    for ts, a, t in samples:
        placed = clock.place(ts, a)
        out.append(None if placed is None else placed - t)
    return out


@pytest.mark.parametrize("jump_ns", [-5_000_000_000, 7_000_000_000])
def test_a_sender_restarted_on_another_clock_is_followed_after_a_second(jump_ns: int) -> None:
    rng = random.Random(3)
    clock = ArrivalClock(WIRE_NS)
    assert None not in placed_errors(clock, stream(0, 100, rng))
    after = placed_errors(clock, stream(jump_ns, 100, rng))
    assert after[:29] == [None] * 29 and clock.outliers == 29 and clock.resets == 1  # 1 s of samples not placed
    assert all(e is not None and abs(e) < 5_000_000 for e in after[30:])


def test_one_sample_stamped_an_hour_off_is_dropped_and_changes_nothing() -> None:
    rng = random.Random(4)
    clock = ArrivalClock(WIRE_NS)
    samples = list(stream(0, 200, rng))
    ts, a, t = samples[100]
    samples[100] = (ts + 3_600_000_000_000, a, t)  # a stray or forged frame
    errors = placed_errors(clock, samples)
    assert errors[100] is None and clock.outliers == 1 and clock.resets == 0
    assert all(e is not None and abs(e) < 5_000_000 for k, e in enumerate(errors) if k >= 30 and k != 100)


@pytest.mark.parametrize(("stall_s", "dropped"), [(0.8, (0, 0)), (1.5, (13, 18))])
def test_a_receiver_that_stalled_places_its_backlog_where_it_belongs(stall_s: float, dropped: tuple) -> None:
    """Nothing read for a while, then the backlog at once: its bounds are high only as long as the stall lasted.
    Under reset_ns every sample keeps its own time (none collapses onto another); beyond it the head of the
    backlog is counted as outliers, and the rest placed right."""
    rng = random.Random(5)
    clock = ArrivalClock(WIRE_NS)
    samples = list(stream(0, 200, rng))
    stall_from = samples[100][1]
    stall_to = stall_from + round(stall_s * 1e9)
    late = [(ts, stall_to if stall_from <= a < stall_to else a, t) for ts, a, t in samples]
    errors = placed_errors(clock, late)
    assert clock.resets == 0 and dropped[0] <= clock.outliers <= dropped[1]  # those over 1 s late: about 0.5 s
    assert all(abs(e) < 5_000_000 for k, e in enumerate(errors) if k >= 30 and e is not None)


def test_bad_window_is_refused() -> None:
    with pytest.raises(ValueError, match="window"):
        ArrivalClock(WIRE_NS, window=0)
    with pytest.raises(ValueError, match="reset_after"):
        ArrivalClock(WIRE_NS, reset_after=0)
