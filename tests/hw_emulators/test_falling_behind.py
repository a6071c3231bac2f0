"""A device that falls behind drops what it missed and counts it: the camera renders the newest frame that is
ready and drops the older ones, the PUMA's 30 Hz velocity samples go on from the next one due; a robot that
missed a few control periods runs them late (``realtime.late_ticks``). No wall clock:
the components are stepped at chosen experiment times on the in-memory bus."""

from __future__ import annotations

import itertools

import pytest

from hw_emulators.devices.camera import MAX_BACKLOG_FRAMES, CameraDevice
from hw_emulators.devices.common import LateTicks, device_stats_line, missed_count
from hw_emulators.devices.puma import PumaDevice
from hw_emulators.devices.two_link import TwoLinkDevice
from rt_pipeline.experiment.config import load_config
from rt_pipeline.rt.lockstep import MemoryBus
from rt_pipeline.rt.stats import LoopStats
from rt_pipeline.wire import keys
from rt_pipeline.wire.messages import decode, decode_frame, encode_robot_state, split_robot_states

MS = 1_000_000


class _Poses:
    """The PUMA's truth stream at 1 kHz on the in-memory bus, published up to a chosen time."""

    def __init__(self, bus: MemoryBus) -> None:
        self.pub = bus.publisher(keys.PUMA_TRUTH)
        self.next_ns = 0
        self.seq = 0

    def until(self, t_ns: int) -> None:
        while self.next_ns <= t_ns:
            self.pub.put(encode_robot_state(self.seq, self.next_ns, (0.0,) * 6, (0.0,) * 6, (0.0, 0.0, 1.0),
                                            (1.0, 0.0, 0.0, 0.0)))
            self.seq += 1
            self.next_ns += MS


@pytest.fixture
def camera():
    bus = MemoryBus()
    cam = CameraDevice(load_config("exp1_set1").to_dict(), bus)  # a static target: only the camera's poses
    frames = bus.subscribe_fifo(keys.CAMERA_FRAME, 4096)
    return cam, _Poses(bus), frames


def _seqs(frames) -> list[int]:
    out = []
    while (sample := frames.try_recv()) is not None:
        out.append(decode_frame(sample.payload.to_bytes()).seq)
    return out


def test_the_camera_drops_the_frames_it_fell_behind_on_and_counts_them(camera):
    cam, poses, frames = camera
    fp = cam.frame_period_ns
    half = round(cam.sensor.exposure_s * 1e9 / 2)

    def tick(k: int) -> None:  # the real-time loop's tick just after frame k's exposure ends
        cam.step(k * fp + half + MS // 3)

    for k in range(4):  # on time: every frame, in order
        poses.until(k * fp + half + MS)
        tick(k)
    assert _seqs(frames) == [0, 1, 2, 3] and cam.dropped == 0
    poses.until(10 * fp + half + MS)  # a stall: the next tick comes six frames late
    tick(10)
    assert _seqs(frames) == [8] and cam.dropped == 4  # 4..7 dropped; the newest MAX_BACKLOG_FRAMES are worked off
    tick(10)
    tick(10)
    assert _seqs(frames) == [9, 10] and cam.dropped == 4  # one frame a tick, nothing more lost
    tick(11)  # the poses stop coming: frame 11 waits for them, two frame periods at most
    tick(12)
    assert _seqs(frames) == [] and cam.late_poses == 0
    tick(13)
    assert _seqs(frames) == [11] and cam.late_poses == 1  # out with the poses there are
    poses.until(16 * fp + half + MS)  # the poses are back: 12 and 13 dropped, 14 first of the backlog
    tick(16)
    assert _seqs(frames) == [14] and cam.dropped == 6
    rendered = cam.rendered
    cam.finish()  # the loop ended early: the posed backlog (15, 16), then the run's last MAX_BACKLOG_FRAMES
    last = cam.last_frame
    assert _seqs(frames) == [15, 16, *range(last - MAX_BACKLOG_FRAMES + 1, last + 1)]
    assert cam.rendered + cam.dropped == last + 1  # every frame of the run rendered or counted
    rendered = cam.rendered
    cam.finish()
    assert cam.rendered == rendered  # nothing is left


def test_a_camera_stepped_every_millisecond_renders_every_frame(camera):
    """The lockstep runtime's way: poses in before each step, nothing dropped."""
    cam, poses, frames = camera
    for t in range(0, 8 * cam.frame_period_ns, MS):
        poses.until(t)
        cam.step(t)
    assert _seqs(frames) == list(range(8)) and cam.dropped == 0 and cam.late_poses == 0


def test_with_a_moving_target_a_frame_waits_for_the_marker_over_its_exposure_too():
    """The two-link arm's batch may come after the PUMA's: a frame rendered without it would draw the marker
    where it was at the batch before (and differ from run to run with the arrival order)."""
    bus = MemoryBus()
    cam = CameraDevice(load_config("exp2_set1").to_dict(), bus)
    frames = bus.subscribe_fifo(keys.CAMERA_FRAME, 4096)
    camera_poses, target = _Poses(bus), _Poses(bus)
    target.pub = bus.publisher(keys.TWO_LINK_TRUTH)
    fp, half = cam.frame_period_ns, round(cam.sensor.exposure_s * 1e9 / 2)
    end = 2 * fp + half
    camera_poses.until(end + MS)
    target.until(end - 3 * MS)  # frames 0 and 1 have their marker; frame 2's exposure has not all of it
    cam.step(end + MS // 3)
    assert _seqs(frames) == [0]  # one frame a tick: the backlog first
    cam.step(end + MS // 3)
    cam.step(end + MS // 3)
    assert _seqs(frames) == [1] and cam.late_poses == 0  # frame 2 waits
    target.until(end + MS)
    cam.step(end + 2 * MS)
    assert _seqs(frames) == [2] and cam.late_poses == 0


def test_the_camera_reports_its_dropped_frames_as_missed(camera):
    cam, _, _ = camera
    stats = LoopStats(ticks=100, missed=7)
    cam.dropped = 5
    assert missed_count(cam, stats)() == 5  # a period is a frame: the frames dropped are what it missed
    line = device_stats_line(cam, stats)
    assert '"missed": 5' in line and '"missed_periods": 7' in line and '"dropped": 5' in line


class _Serial:
    def __init__(self) -> None:
        self.samples = []

    def send(self, sample) -> None:
        self.samples.append(sample)


def test_after_missed_periods_the_puma_skips_the_velocity_samples_it_missed():
    serial = _Serial()
    puma = PumaDevice(load_config("exp1_set1").to_dict(), MemoryBus(), serial)
    assert missed_count(puma, LoopStats(missed=3))() == 3  # a robot reports its loop's skipped periods
    start = puma.start_time_ns
    gap = range(start + 300 * MS, start + 400 * MS)  # 100 ms without a tick (three 30 Hz samples due in it)
    for t in range(start, start + 700 * MS, MS):
        if t not in gap:
            puma.step(t)
    period = round(1e9 / 30)
    first_due = -(-start // period) * period
    slots = [(s.sample_time_ns - first_due) // period for s in serial.samples]  # the 30 Hz slot of each sample
    assert all(b > a for a, b in itertools.pairwise(slots))  # one sample per slot at most: no burst after the gap
    assert puma.velocity_skipped == 2  # the slots that passed in the gap (the one due last goes out at once)
    assert len(slots) + puma.velocity_skipped == slots[-1] + 1  # every slot sent or counted
    assert puma.stats()["velocity_skipped"] == 2


def _robot(kind: str, late_ticks: str):
    cfg = load_config("exp2_set1").to_dict()  # a moving target: both arms follow a trajectory
    cfg["realtime"]["late_ticks"] = late_ticks
    bus = MemoryBus()
    truth = bus.subscribe_fifo(keys.PUMA_TRUTH if kind == "puma" else keys.TWO_LINK_TRUTH, 1 << 16)
    device = PumaDevice(cfg, bus, _Serial()) if kind == "puma" else TwoLinkDevice(cfg, bus)
    return device, truth


def _run(device, skipped: set[int]) -> None:
    for k in range(600):
        if k not in skipped:
            device.step(device.start_time_ns + k * MS)
    device.flush()


def _truth_samples(truth) -> list[tuple]:
    out = []
    while (sample := truth.try_recv()) is not None:
        states = map(decode, split_robot_states(sample.payload.to_bytes()))
        out += [(s.seq, s.sample_time_ns, s.q, s.qd) for s in states]
    return out


MISSED = {100, 101, 102, 250, 400, *range(450, 470)}  # single late wake-ups and a 20 ms stall


@pytest.mark.parametrize("kind", ["puma", "two_link"])
def test_replayed_late_ticks_make_the_arm_a_function_of_time_alone(kind: str) -> None:
    """realtime.late_ticks = "replay": a loop that missed periods runs them at its next tick, so its streams and
    its plant are those of a loop that never missed one; "hold" keeps the torque and the arm goes elsewhere."""
    on_time, truth_on_time = _robot(kind, "replay")
    _run(on_time, set())
    late, truth_late = _robot(kind, "replay")
    _run(late, MISSED)
    assert late.late_ticks.replayed == len(MISSED) and late.stats()["replayed_ticks"] == len(MISSED)
    assert _truth_samples(truth_late) == _truth_samples(truth_on_time)  # every sample, bit for bit
    assert late.station.plant.q == on_time.station.plant.q
    if kind == "puma":
        assert [s.encode() for s in late.serial.samples] == [s.encode() for s in on_time.serial.samples]
    held, truth_held = _robot(kind, "hold")
    _run(held, MISSED)
    assert held.late_ticks.replayed == 0 and held.station.held_steps == len(MISSED)
    assert len(_truth_samples(truth_held)) == 600 - len(MISSED)
    assert held.station.plant.q != on_time.station.plant.q


def test_a_stall_of_fifty_periods_or_more_is_held_even_when_replaying() -> None:
    device, _ = _robot("puma", "replay")
    _run(device, set(range(200, 260)))  # 60 ms without a tick: a fault, not jitter
    assert device.late_ticks.replayed == 0 and device.station.held_steps == 49  # MAX_HELD_STEPS - 1, rest skipped


def test_late_ticks_refuses_an_unknown_mode() -> None:
    with pytest.raises(ValueError, match="late_ticks"):
        LateTicks("catch_up", MS)
