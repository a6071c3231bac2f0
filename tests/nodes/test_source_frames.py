"""The workstation's input from a frame source by URL (``SourceFrames``, ``frame_input``): nothing is read before
the run starts; footage is paced (by rate or by its own time stamps) and stamped on the run's clock as the
emulated camera stamps its frames; a live source is stamped when read; every frame not handed over is counted
(late, overflow, out of order); the end of footage is reported; a source of another size than the config's is
refused with one line, or resized with a warning once.

Most tests run the reader thread on a simulated clock (``SimClock``: its sleeps jump), so they are exact and take
no wall time; the ones marked realtime measure pacing on the real clock."""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from rt_pipeline.errors import FrameSourceError, UserError
from rt_pipeline.experiment.config import load_config
from rt_pipeline.io.frames import FramePacing, FrameRecord, FrameSource
from rt_pipeline.nodes.inputs import FrameFit, SourceFrames, frame_input, open_camera_source
from rt_pipeline.rt.clock import RealClock, SimClock

PERIOD_NS = 33_333_333  # round(1e9 / 30): the emulated camera's frame period
T0 = 5_000_000_000_000  # the run's t = 0 on the (simulated) monotonic clock
W, H = 64, 48


class Footage(FrameSource):
    """``n`` frames of footage (frame k: all pixels k), optionally with time stamps, each read taking
    ``read_ns`` of the simulated clock (a look ahead or a skip takes none); counts every read."""

    live = False

    def __init__(self, n: int, clock: SimClock, stamps: list[int] | None = None, read_ns: int = 0,
                 size: tuple[int, int] = (W, H)) -> None:
        super().__init__("test:footage", clock_ns=clock.now_ns)
        self.n, self.clock, self.stamps, self.read_ns, self.frame_size = n, clock, stamps, read_ns, size
        self.reads = 0

    def _open(self) -> None:
        self.k = 0
        self.size = self.frame_size

    @property
    def stamped(self) -> bool:
        return self.stamps is not None

    def _peek(self) -> tuple[int | None, int | None] | None:
        return None if self.k >= self.n else (self.k, None if self.stamps is None else self.stamps[self.k])

    def _skip(self) -> int | None:
        self.k += 1
        return self.k - 1

    def _read(self, timeout_s: float | None) -> FrameRecord | None:
        self.reads += 1
        if self.k >= self.n:
            self.exhausted = True
            return None
        self.clock.advance(self.read_ns)
        k, self.k = self.k, self.k + 1
        image = np.full(self.frame_size[::-1], k % 256, np.uint8)
        return FrameRecord(image, self._clock_ns(), k, None if self.stamps is None else self.stamps[k], k)

    def _close(self) -> None:
        pass


class Camera(FrameSource):
    """A live source (no size before its first frame) of ``n`` frames of ``size``, read at its clock's time."""

    def __init__(self, n: int, clock: SimClock, size: tuple[int, int] = (W, H)) -> None:
        super().__init__("test:camera", clock_ns=clock.now_ns)
        self.n, self.clock, self.frame_size = n, clock, size

    def _open(self) -> None:
        self.k = 0

    def _read(self, timeout_s: float | None) -> FrameRecord | None:
        if self.k >= self.n:
            time.sleep(0.001)
            return None
        self.clock.advance(PERIOD_NS + 1_000)  # its own rate, a little slower than 30 Hz
        self.k += 1
        return FrameRecord(np.zeros(self.frame_size[::-1], np.uint8), self._clock_ns(), self.k - 1)

    def _close(self) -> None:
        pass


def run_to_end(frames: SourceFrames, timeout_s: float = 10.0, keep_up: bool = True) -> list:
    """Everything the input hands over until its footage has ended (its reader thread is done), polled as it
    comes (``keep_up``) or only at the end."""
    got, deadline = [], time.monotonic() + timeout_s
    while not (frames.exhausted and frames._thread is not None and not frames._thread.is_alive()):
        assert time.monotonic() < deadline, "the reader did not reach the end of the footage"
        frames.wait(0.05)
        if keep_up:
            got += frames.poll()
    got += frames.poll()
    return got


def footage_input(n: int, mode: str = "rate", stamps: list[int] | None = None, read_ns: int = 0,
                  capacity: int = 8, start_ns: int = T0) -> tuple[SourceFrames, Footage, list[str]]:
    clock = SimClock(start_ns)
    source = Footage(n, clock, stamps, read_ns).open()
    notes: list[str] = []
    frames = SourceFrames(source, FrameFit(source.url, W, H), FramePacing(mode, 30.0), capacity=capacity,
                          clock=clock, warn=notes.append)
    return frames, source, notes


def test_nothing_is_read_before_start() -> None:
    frames, source, _ = footage_input(5)
    time.sleep(0.1)
    assert frames.poll() == [] and source.reads == 0 and source.frames == 0
    assert not frames.wait(0.01)
    frames.start(T0)
    assert len(run_to_end(frames)) == 5
    frames.start(T0 + 10**9)  # a second start is ignored
    assert frames.t0_ns == T0
    frames.close()
    with pytest.raises(ValueError, match="footage needs a FramePacing"):
        SourceFrames(source)


def test_rate_pacing_stamps_frame_k_as_the_emulated_camera_does() -> None:
    frames, _, notes = footage_input(6, capacity=16, start_ns=T0 - 2_000_000_000)  # started 2 s ahead of t = 0
    frames.start(T0)
    got = run_to_end(frames)
    # the emulated camera: frame k's exposure mid-time is t0 + k * frame period (hw_emulators.devices.camera)
    assert [r.header.sample_time_ns for r in got] == [T0 + k * PERIOD_NS for k in range(6)]
    assert [r.receive_ns for r in got] == [T0 + k * PERIOD_NS for k in range(6)]  # handed over at its release
    assert [r.header.seq for r in got] == list(range(6)) and [int(r.image[0, 0]) for r in got] == list(range(6))
    assert (got[0].header.width, got[0].header.height) == (W, H)
    assert frames.exhausted and frames.dropped == 0
    assert notes == ["test:footage: end of footage after 6 frames (0 dropped)"]
    assert frames.counters["exhausted"] is True and frames.counters["frames"] == 6
    frames.close()


def test_timestamps_pacing_follows_the_footages_own_spacing() -> None:
    stamps = [0, 40_000_000, 50_000_000, 50_000_000, 45_000_000, 200_000_000]  # two out of order
    frames, _, _ = footage_input(6, "timestamps", stamps)
    frames.start(T0)
    got = run_to_end(frames)
    assert [r.header.sample_time_ns - T0 for r in got] == [0, 40_000_000, 50_000_000, 200_000_000]
    assert [r.receive_ns for r in got] == [r.header.sample_time_ns for r in got]
    assert frames.out_of_order == 2 and frames.dropped == 2 and frames.counters["out_of_order"] == 2
    frames.close()


def test_a_consumer_that_does_not_keep_up_loses_the_oldest_counted() -> None:
    frames, _, _ = footage_input(20, capacity=8)
    frames.start(T0)
    got = run_to_end(frames, keep_up=False)  # polled only at the end: twelve frames found the queue full
    assert [r.header.seq for r in got] == list(range(12, 20))
    assert frames.overflow == 12 and frames.dropped == 12 and frames.counters["frames"] == 8
    frames.close()


def test_a_source_that_falls_behind_skips_its_late_frames_counted() -> None:
    # each decode takes two frame periods, twice the footage's pace: the reader falls behind, and a frame whose
    # release time is more than three periods (MAX_LATE_PERIODS) past when the reader comes to it is skipped
    # undecoded; each frame it decodes goes out, so what goes out stays fresh and keeps coming
    frames, source, notes = footage_input(10, read_ns=2 * PERIOD_NS, capacity=16)
    frames.start(T0)
    got = run_to_end(frames)
    assert [r.header.seq for r in got] == [0, 1, 2, 3, 5, 7, 9]
    assert frames.late == 3 and frames.dropped == 3 and source.skipped == 3
    assert len(got) + frames.dropped == 10 and source.gaps == 1  # the skipped ones are not gaps (1: the end)
    assert source.reads == 7 + 1  # the skipped frames were not decoded (and one read found the end)
    assert max(r.receive_ns - r.header.sample_time_ns for r in got) <= (3 + 2) * PERIOD_NS  # late + one decode
    assert [r.header.sample_time_ns for r in got] == [T0 + r.header.seq * PERIOD_NS for r in got]  # on the clock
    assert "(3 dropped)" in notes[-1]
    frames.close()


def test_a_live_source_is_stamped_when_read() -> None:
    clock = SimClock(T0)
    source = Camera(4, clock).open()
    frames = SourceFrames(source, FrameFit(source.url, W, H), None, clock=clock)
    frames.start(T0)
    got, deadline = [], time.monotonic() + 5.0
    while len(got) < 4 and time.monotonic() < deadline:
        frames.wait(0.05)
        got += frames.poll()
    assert [r.header.sample_time_ns for r in got] == [T0 + (k + 1) * (PERIOD_NS + 1_000) for k in range(4)]
    assert all(r.receive_ns == r.header.sample_time_ns for r in got)  # its read time, at its own rate
    assert not frames.exhausted
    frames.close()


def test_a_live_source_of_another_size_is_refused_at_its_first_frame() -> None:
    clock = SimClock(T0)
    source = Camera(3, clock, size=(32, 24)).open()
    frames = SourceFrames(source, FrameFit(source.url, W, H), None, clock=clock)
    frames.start(T0)
    frames.wait(2.0)
    with pytest.raises(FrameSourceError, match=r"test:camera: its frames are 32x24 px but .* is 64x48"):
        frames.poll()
    frames.close()


# -- through the config: frame_input, open_camera_source --------------------------------------------------
def image_folder(folder: Path, n: int, size: tuple[int, int], stamps: bool = True) -> Path:
    folder.mkdir()
    for k in range(n):
        cv2.imwrite(str(folder / f"frame_{k:03d}.png"), np.full(size[::-1], 10 * k % 256, np.uint8))
    if stamps:
        (folder / "timestamps.csv").write_text(
            "file,t_ns\n" + "".join(f"frame_{k:03d}.png,{k * 50_000_000}\n" for k in range(n)))
    return folder


def camera_config(url: str, pacing: str = "rate", resize: bool = False):
    cfg = load_config("exp1_set1")
    return dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, source_url=url, source_pacing=pacing,
                                                               source_resize=resize))


def test_a_source_of_another_size_is_refused_at_open_in_one_line(tmp_path: Path) -> None:
    folder = image_folder(tmp_path / "small", 2, (320, 240))
    with pytest.raises(FrameSourceError) as err:
        frame_input(camera_config(f"folder:{folder}"), bus=None)
    text = str(err.value)
    assert isinstance(err.value, UserError) and "\n" not in text
    for part in (f"folder:{folder}", "320x240", "640x480", "camera.width_px", "camera.height_px",
                 "camera.source_resize"):
        assert part in text, part
    video = tmp_path / "small.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (320, 240), isColor=False)
    writer.write(np.zeros((240, 320), np.uint8))
    writer.release()
    with pytest.raises(FrameSourceError, match=r"opencv:.*small.avi: its frames are 320x240 px"):
        frame_input(camera_config(f"opencv:{video}"), bus=None)


def test_with_source_resize_frames_are_resized_and_warned_about_once(tmp_path: Path, capsys) -> None:
    folder = image_folder(tmp_path / "small", 3, (320, 240))
    frames = frame_input(camera_config(f"folder:{folder}", resize=True), bus=None)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "resized to camera.width_px x camera.height_px = 640x480" in err
    assert "320x240" in err and f"folder:{folder}" in err
    frames.start(time.monotonic_ns())
    got = run_to_end(frames)
    assert [r.image.shape for r in got] == [(480, 640)] * 3 and [int(r.image[5, 5]) for r in got] == [0, 10, 20]
    assert frames.counters["resized"] == 3
    assert "resized" not in capsys.readouterr().err  # once
    frames.close()


def test_timestamps_pacing_needs_a_stamp_on_every_frame(tmp_path: Path) -> None:
    folder = image_folder(tmp_path / "f", 2, (640, 480), stamps=False)
    with pytest.raises(FrameSourceError, match=r'camera.source_pacing = "timestamps" needs a time stamp .*no '
                                               r"timestamps CSV"):
        frame_input(camera_config(f"folder:{folder}", "timestamps"), bus=None)
    source, fit, pacing = open_camera_source(camera_config(f"folder:{folder}", "rate"))
    assert pacing is not None and pacing.mode == "rate" and fit.size == (640, 480)
    source.close()


def test_frame_input_opens_footage_but_reads_nothing_before_start(tmp_path: Path) -> None:
    folder = image_folder(tmp_path / "f", 3, (640, 480))
    frames = frame_input(camera_config(f"folder:{folder}", "timestamps"), bus=None)
    assert isinstance(frames, SourceFrames) and frames.pacing.mode == "timestamps"
    time.sleep(0.1)
    assert frames.poll() == [] and frames.source.frames == 0
    t0 = time.monotonic_ns()
    frames.start(t0)
    got = run_to_end(frames)
    assert [r.header.sample_time_ns - t0 for r in got] == [0, 50_000_000, 100_000_000]  # on the run's clock
    assert all(r.receive_ns >= r.header.sample_time_ns for r in got)
    frames.close()


def test_close_does_not_wait_for_a_frame_due_far_ahead() -> None:
    frames, _, _ = footage_input(3, "timestamps", [0, 3_600_000_000_000, 3_600_100_000_000])
    frames.clock = RealClock()
    t0 = time.monotonic_ns()
    frames.start(t0)
    frames.wait(2.0)
    assert len(frames.poll()) == 1
    started = time.monotonic()
    frames.close()
    assert time.monotonic() - started < 0.5


# -- on the real clock -----------------------------------------------------------------------------------
@pytest.mark.realtime
def test_rate_pacing_on_the_real_clock(tmp_path: Path) -> None:
    """30 frames at 30 Hz over a one-second window: all of them, evenly spaced, each handed over on time (the
    goal: within 1 ms of its release time; the bounds are 10x that)."""
    folder = image_folder(tmp_path / "f", 30, (640, 480))
    frames = frame_input(camera_config(f"folder:{folder}", "rate"), bus=None)
    t0 = time.monotonic_ns() + 50_000_000
    frames.start(t0)
    got = run_to_end(frames)
    frames.close()
    assert len(got) == 30 and frames.dropped == 0
    sample = np.array([r.header.sample_time_ns for r in got])
    receive = np.array([r.receive_ns for r in got])
    assert np.array_equal(sample - t0, np.arange(30) * PERIOD_NS)
    lateness_ms = (receive - sample) / 1e6
    assert lateness_ms.min() >= 0.0  # never before its release
    assert np.median(lateness_ms) < 10.0, lateness_ms
    spacing_ms = np.diff(receive) / 1e6
    assert abs(spacing_ms.mean() - PERIOD_NS / 1e6) < 1.0, spacing_ms
    assert (receive[-1] - t0) / 1e9 == pytest.approx(29 / 30, abs=0.01)


@pytest.mark.realtime
def test_timestamps_pacing_on_the_real_clock(tmp_path: Path) -> None:
    """Frames released at the spacing of their own stamps (50 ms here), not at the config's frame rate."""
    folder = image_folder(tmp_path / "f", 12, (640, 480))
    frames = frame_input(camera_config(f"folder:{folder}", "timestamps"), bus=None)
    t0 = time.monotonic_ns() + 50_000_000
    frames.start(t0)
    got = run_to_end(frames)
    frames.close()
    assert len(got) == 12 and frames.dropped == 0
    receive_ms = (np.array([r.receive_ns for r in got]) - t0) / 1e6
    late_ms = receive_ms - np.arange(12) * 50.0
    assert late_ms.min() >= 0.0 and np.median(late_ms) < 10.0, late_ms


class StuckCamera(Camera):
    """A live source whose second read blocks in its driver for ``stuck_s``, and that records being closed."""

    def __init__(self, clock: SimClock, stuck_s: float) -> None:
        super().__init__(10, clock)
        self.stuck_s, self.in_read, self.closed_during_read, self.closed = stuck_s, threading.Event(), False, False

    def _read(self, timeout_s: float | None) -> FrameRecord | None:
        if self.k == 1:
            self.in_read.set()
            time.sleep(self.stuck_s)
            self.in_read.clear()
        return super()._read(timeout_s)

    def _close(self) -> None:
        self.closed_during_read = self.in_read.is_set()
        self.closed = True


def test_close_never_closes_the_source_under_a_read_in_progress() -> None:
    clock = SimClock(T0)
    source = StuckCamera(clock, stuck_s=1.6).open()
    frames = SourceFrames(source, FrameFit(source.url, W, H), None, clock=clock)
    frames.start(T0)
    assert source.in_read.wait(5.0)
    started = time.monotonic()
    frames.close()
    assert time.monotonic() - started < 1.5  # it does not wait for the driver
    assert not source.closed  # ... and leaves the source to the reader
    deadline = time.monotonic() + 5.0
    while not source.closed and time.monotonic() < deadline:
        time.sleep(0.01)
    assert source.closed and not source.closed_during_read
