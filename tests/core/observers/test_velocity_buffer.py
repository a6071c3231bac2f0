"""The camera-velocity buffer: linear interpolation between samples, held at the ends, a time-ordered stream,
and the age of the sample before a time (staleness inside a gap)."""

from __future__ import annotations

import pytest

from rt_pipeline.core.observers.velocity_buffer import ZERO, VelocityBuffer

MS = 1_000_000


def twist(v: float) -> tuple[float, ...]:
    return (v, -v, 0.5 * v, 0.0, 0.0, -0.1 * v)


def test_interpolates_between_samples_and_holds_at_the_ends() -> None:
    buf = VelocityBuffer()
    assert buf.at(0) == ZERO and buf.age_ns(0) is None
    for k in range(4):
        assert buf.add(k * 33 * MS, twist(0.01 * k))
    assert buf.at(int(16.5 * MS)) == pytest.approx(twist(0.005))
    assert buf.at(33 * MS) == pytest.approx(twist(0.01))
    assert buf.at(-5 * MS) == twist(0.0) and buf.at(500 * MS) == twist(0.03)  # held, not extrapolated
    assert buf.callable_s(33 * MS)(0.0165) == pytest.approx(twist(0.015))  # seconds since t0


def test_an_older_sample_is_refused_and_counted() -> None:
    buf = VelocityBuffer()
    assert buf.add(10 * MS, twist(1.0)) and not buf.add(10 * MS, twist(2.0)) and not buf.add(5 * MS, twist(3.0))
    assert buf.out_of_order == 2 and buf.added == 1 and len(buf) == 1


def test_age_is_that_of_the_last_sample_at_or_before_the_time() -> None:
    buf = VelocityBuffer()
    for t_ms in (0, 33, 66, 666, 700):  # a 600 ms gap after 66 ms
        buf.add(t_ms * MS, twist(0.01))
    assert buf.age_ns(-1) is None  # before the first sample
    assert buf.age_ns(50 * MS) == 17 * MS
    assert buf.age_ns(600 * MS) == 534 * MS  # inside the gap: stale, although samples after it are in
    assert buf.age_ns(666 * MS) == 0 and buf.age_ns(710 * MS) == 10 * MS


def test_capacity_bounds_the_history() -> None:
    buf = VelocityBuffer(capacity=8)
    for k in range(100):
        buf.add(k * MS, twist(float(k)))
    assert len(buf) == 8 and buf.newest_ns == 99 * MS and buf.at(0) == twist(92.0)
