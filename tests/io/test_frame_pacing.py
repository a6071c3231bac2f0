"""The pacing rule of footage (``FramePacing``): where frame k falls on a run's clock by rate or by its own time
stamps, out-of-order frames dropped and counted, late frames judged; and ``FolderWriter``, whose folders
``folder:DIR`` reads back exactly."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from rt_pipeline.errors import FrameSourceError
from rt_pipeline.io.frames import MAX_LATE_PERIODS, FolderWriter, FramePacing, open_frame_source

PERIOD_NS = round(1e9 / 30.0)  # 33_333_333: the emulated camera's frame period at 30 Hz


def test_rate_pacing_places_frame_k_at_k_periods_like_the_emulated_camera() -> None:
    pacing = FramePacing("rate", 30.0)
    assert pacing.period_ns == PERIOD_NS == 33_333_333
    # the emulated camera stamps frame k with t0 + k * round(1e9 / rate): the same offsets, whatever the source's
    # own time stamps say
    assert [pacing.offset_ns(k, t) for k, t in ((0, None), (1, 999), (2, 5), (90, None))] == [
        0, PERIOD_NS, 2 * PERIOD_NS, 90 * PERIOD_NS]
    assert FramePacing("rate", 25.0).offset_ns(3, None) == 3 * 40_000_000


def test_rate_pacing_keeps_the_place_of_a_frame_that_is_missing() -> None:
    pacing = FramePacing("rate", 30.0)
    assert pacing.offset_ns(0, None) == 0
    assert pacing.offset_ns(2, None) == 2 * PERIOD_NS  # position 1 unreadable: frame 2 keeps its slot


def test_timestamps_pacing_takes_the_stamps_as_time_since_the_footages_start() -> None:
    pacing = FramePacing("timestamps", 30.0)
    stamps = [0, 40_000_000, 50_000_000, 200_000_000]  # uneven spacing: kept as it is
    assert [pacing.offset_ns(k, t) for k, t in enumerate(stamps)] == stamps
    late_start = FramePacing("timestamps", 30.0)
    assert late_start.offset_ns(0, 500_000_000) == 500_000_000  # origin 0 of the stamps, not the first frame


def test_a_frame_not_after_the_previous_one_is_dropped_and_counted() -> None:
    pacing = FramePacing("timestamps", 30.0)
    got = [pacing.offset_ns(k, t) for k, t in enumerate([0, 100, 100, 50, 200])]
    assert got == [0, 100, None, None, 200]
    assert pacing.out_of_order == 2


def test_time_ns_is_the_offset_without_bookkeeping() -> None:
    pacing = FramePacing("timestamps", 30.0)
    assert pacing.offset_ns(0, 100) == 100
    assert pacing.time_ns(1, 50) == 50 and pacing.out_of_order == 0  # a look: nothing counted
    assert pacing.offset_ns(1, 50) is None and pacing.out_of_order == 1
    assert FramePacing("rate", 30.0).time_ns(4, None) == 4 * PERIOD_NS


def test_what_a_mode_needs_and_what_is_refused() -> None:
    with pytest.raises(ValueError, match="time stamp"):
        FramePacing("timestamps", 30.0).offset_ns(0, None)
    with pytest.raises(ValueError, match="position"):
        FramePacing("rate", 30.0).offset_ns(None, 0)
    with pytest.raises(ValueError, match="rate, timestamps"):
        FramePacing("as-fast-as-possible", 30.0)
    with pytest.raises(ValueError, match="frame rate"):
        FramePacing("rate", 0.0)


def test_late_means_more_than_three_frame_periods_after_release() -> None:
    pacing = FramePacing("rate", 30.0)
    limit = MAX_LATE_PERIODS * PERIOD_NS
    assert MAX_LATE_PERIODS == 3
    assert not pacing.late(PERIOD_NS, PERIOD_NS)  # on time
    assert not pacing.late(PERIOD_NS, 0)  # early (it will be waited for)
    assert not pacing.late(PERIOD_NS, PERIOD_NS + limit)
    assert pacing.late(PERIOD_NS, PERIOD_NS + limit + 1)


def test_folder_writer_round_trip_is_lossless_with_its_stamps(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    images = [rng.integers(0, 256, (48, 64), dtype=np.uint8) for _ in range(4)]
    stamps, seqs = [0, 33_333_333, 100_000_000, 133_333_332], [0, 1, 3, 4]
    with FolderWriter(tmp_path / "out") as writer:
        for image, t, seq in zip(images, stamps, seqs, strict=True):
            writer.add(image, t, seq)
    assert writer.count == 4
    lines = (tmp_path / "out" / "timestamps.csv").read_text().splitlines()
    assert lines[0] == "file,t_ns,seq" and lines[3] == "frame_000002.png,100000000,3"
    src = open_frame_source(f"folder:{tmp_path / 'out'}")
    assert src.stamped and not src.live and src.size == (64, 48)
    got = [src.read() for _ in range(4)]
    assert [r.seq for r in got] == seqs and [r.t_exposure_ns for r in got] == stamps
    assert [r.index for r in got] == seqs  # numbered by its seq: the missing frame 2 keeps its slot
    assert all(np.array_equal(r.image, image) for r, image in zip(got, images, strict=True))
    src.close()


def test_folder_writer_refuses_a_folder_that_holds_images(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "old.png"), np.zeros((4, 4), np.uint8))
    with pytest.raises(FrameSourceError, match=r"old\.png.*empty folder"):
        FolderWriter(tmp_path)
    (tmp_path / "old.png").unlink()
    (tmp_path / "notes.txt").write_text("kept")  # other files do not matter
    with FolderWriter(tmp_path) as writer:
        writer.add(np.zeros((4, 4), np.uint8), 0, 0)
    assert (tmp_path / "notes.txt").read_text() == "kept"


def test_a_frame_missing_from_exported_footage_keeps_its_slot_at_rate_pacing(tmp_path: Path) -> None:
    """A real-time recording may lack a frame (the camera fell behind): its footage, numbered by seq, places
    every later frame where it was exposed, not one period early."""
    pacing = FramePacing("rate", 30.0)
    seqs = [0, 1, 2, 4, 5]
    with FolderWriter(tmp_path / "gap") as writer:
        for seq in seqs:
            writer.add(np.full((48, 64), seq, np.uint8), seq * pacing.period_ns, seq)
    source = open_frame_source(f"folder:{tmp_path / 'gap'}")
    records = [source.read() for _ in seqs]
    source.close()
    assert [r.index for r in records] == seqs
    assert [pacing.offset_ns(r.index, r.t_exposure_ns) for r in records] == [s * pacing.period_ns for s in seqs]


def test_a_folder_without_numbers_is_paced_by_position(tmp_path: Path) -> None:
    folder = tmp_path / "plain"
    folder.mkdir()
    for name in ("b.png", "a.png", "c.png"):
        cv2.imwrite(str(folder / name), np.zeros((48, 64), np.uint8))
    source = open_frame_source(f"folder:{folder}")
    assert [source.read().index for _ in range(3)] == [0, 1, 2]
    source.close()
