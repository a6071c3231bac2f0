"""Lockstep runtime: fixed order, simulated time, in-memory routing of the same encoded messages."""

from __future__ import annotations

import random

import pytest

from rt_pipeline.rt.clock import SimClock
from rt_pipeline.rt.lockstep import LockstepRuntime, MemoryBus, MemorySerialLink, _matches
from rt_pipeline.wire.messages import CameraVelocity, RobotState, decode
from rt_pipeline.wire.velocity_frame import Decoder, encode


class Robot:
    """1 kHz: publishes its state with noise from a seeded RNG; every 33rd tick writes a velocity frame."""

    def __init__(self, bus: MemoryBus, link: MemorySerialLink, seed: int) -> None:
        self.name, self.period_ns = "robot", 1_000_000
        self.pub = bus.publisher("rtp/puma/state")
        self.link = link
        self.rng = random.Random(seed)
        self.seq = 0

    def step(self, t_ns: int) -> None:
        q = tuple(self.rng.gauss(0.0, 1.0) for _ in range(6))
        self.pub.put(RobotState(self.seq, t_ns, q, q, (0.0, 0.0, 0.8), (1.0, 0.0, 0.0, 0.0)).encode())
        if self.seq % 33 == 0:
            self.link.write(encode(CameraVelocity(self.seq // 33, t_ns, q[:3], q[3:])))
        self.seq += 1


class Workstation:
    """30 Hz-ish consumer: takes the latest state and every arrived velocity frame."""

    def __init__(self, bus: MemoryBus, link: MemorySerialLink) -> None:
        self.name, self.period_ns = "workstation", 1_000_000
        self.state = bus.subscribe_latest("rtp/*/state")
        self.link = link
        self.decoder = Decoder()
        self.velocities: list[tuple[int, int, int]] = []  # (seq, sample time, arrival)
        self.states_seen: list[int] = []

    def step(self, t_ns: int) -> None:
        sample = self.state.try_recv()
        if sample is not None:
            self.states_seen.append(decode(sample.payload.to_bytes()).seq)
        for arrival, chunk in self.link.read_arrived():
            assert arrival <= t_ns
            for v in self.decoder.feed(chunk):
                self.velocities.append((v.seq, v.sample_time_ns, arrival))


def build(seed: int):
    clock = SimClock()
    bus = MemoryBus()
    bus.log = []
    link = MemorySerialLink(clock, baudrate=115200)
    ws = Workstation(bus, link)
    robot = Robot(bus, link, seed)
    return LockstepRuntime([robot, ws], clock), bus, ws


def test_a_run_is_exactly_repeatable_for_a_seed() -> None:
    runs = []
    for _ in range(2):
        rt, bus, ws = build(seed=42)
        rt.run(2_000_000_000)
        runs.append((bus.log, ws.velocities, ws.states_seen))
    assert runs[0] == runs[1]
    rt, bus, _ = build(seed=43)
    rt.run(2_000_000_000)
    assert bus.log != runs[0][0]


def test_components_run_in_order_at_their_periods() -> None:
    rt, _, ws = build(seed=1)
    rt.run(1_000_000_000)
    assert rt.steps == {"robot": 1000, "workstation": 1000}
    assert rt.clock.now_ns() == 1_000_000_000
    assert ws.states_seen == list(range(1000))  # the robot runs first, so each tick's state is seen that tick


def test_serial_frames_arrive_after_their_wire_time() -> None:
    rt, _, ws = build(seed=1)
    rt.run(1_000_000_000)
    wire = 68 * 10 * 1_000_000_000 // 115200  # 5.9 ms for a 68-byte frame
    assert [v[0] for v in ws.velocities] == list(range(len(ws.velocities)))
    for _, sent, arrival in ws.velocities:
        assert arrival - sent == wire
    assert len(ws.velocities) == 31  # written at ticks 0, 33, ..., 990 ms; the last arrives at 995.8 ms
    assert ws.decoder.crc_errors == 0


def test_key_matching() -> None:
    assert _matches("rtp/*/state", "rtp/puma/state")
    assert not _matches("rtp/*/state", "rtp/puma/velocity")
    assert _matches("rtp/**", "rtp/a/b/c")
    assert not _matches("rtp/puma/state", "rtp/puma")


def test_bad_components_are_rejected() -> None:
    with pytest.raises(ValueError):
        LockstepRuntime([])
