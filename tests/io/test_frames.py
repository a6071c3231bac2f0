"""Frame sources by URL: rt_pipeline.io.frames (cv2.VideoCapture files, image folders, the zenoh placeholder)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from rt_pipeline.io.frames import (
    SCHEMES,
    FrameRecord,
    FrameSource,
    FrameSourceError,
    open_frame_source,
    register_scheme,
)

W, H = 160, 120


def test_frame(k: int) -> np.ndarray:
    img = np.full((H, W), 40 + 10 * k, np.uint8)
    cv2.circle(img, (30 + 8 * k, 60), 15, 230, -1)
    return img


test_frame.__test__ = False  # a helper, not a test


class Clock:
    def __init__(self) -> None:
        self.t = 1_000

    def __call__(self) -> int:
        self.t += 1_000
        return self.t


@pytest.fixture
def video(tmp_path: Path) -> Path:
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (W, H), isColor=False)
    assert writer.isOpened()
    for k in range(6):
        writer.write(test_frame(k))
    writer.release()
    return path


def test_video_file_through_opencv_url(video: Path):
    clock = Clock()
    with open_frame_source(f"opencv:{video}", clock_ns=clock) as src:
        assert isinstance(src, FrameSource) and src.is_open
        records = [src.read(timeout_s=0.1) for _ in range(6)]
        assert all(isinstance(r, FrameRecord) for r in records)
        for k, r in enumerate(records):
            assert r.image.shape == (H, W) and r.image.dtype == np.uint8  # grey by default
            assert np.abs(r.image.astype(int) - test_frame(k)).mean() < 3.0  # MJPG is lossy
            assert r.seq == k
            assert r.t_exposure_ns == pytest.approx(k / 30.0 * 1e9, abs=1e6)  # the video's presentation time
        assert [r.t_receive_ns for r in records] == sorted(r.t_receive_ns for r in records)
        assert src.counters == {"frames": 6, "gaps": 0, "errors": 0}
        assert src.read() is None and src.read() is None  # past the end: None, counted, no exception
        assert src.counters == {"frames": 6, "gaps": 2, "errors": 0} and src.exhausted
    assert not src.is_open


def test_colour_can_be_kept(video: Path):
    src = open_frame_source(f"opencv:{video}", grey=False)
    assert src.read().image.shape == (H, W, 3)
    src.close()


def test_folder_of_pngs_with_timestamps_and_a_gap(tmp_path: Path):
    folder = tmp_path / "frames"
    folder.mkdir()
    numbers = [0, 1, 2, 4, 5]  # frame 3 was dropped by the camera
    for k in numbers:
        cv2.imwrite(str(folder / f"frame_{k:06d}.png"), test_frame(k))
    (folder / "notes.txt").write_text("not an image")
    with (folder / "timestamps.csv").open("w") as fh:
        fh.write("file,t_ns\n")
        for k in numbers:
            fh.write(f"frame_{k:06d}.png,{1_000_000_000 + k * 33_333_333}\n")
    src = open_frame_source(f"folder:{folder}")
    got = []
    while (r := src.read()) is not None:
        got.append(r)
    assert [r.seq for r in got] == numbers
    for r in got:
        assert np.array_equal(r.image, test_frame(r.seq))  # PNG is lossless
        assert r.t_exposure_ns == 1_000_000_000 + r.seq * 33_333_333
    assert src.frames == 5 and src.gaps == 1 + 1  # one missing sequence number, one read past the end
    assert src.errors == 0
    src.close()


def test_folder_with_explicit_timestamps_csv_and_seq_column(tmp_path: Path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    for name in ("b.png", "a.png"):
        cv2.imwrite(str(folder / name), test_frame(0))
    csv_path = tmp_path / "times.csv"
    csv_path.write_text("file,t_ns,seq\na.png,100,7\nb.png,200,8\n")
    src = open_frame_source(f"folder:{folder}?timestamps={csv_path}")
    a, b = src.read(), src.read()
    assert (a.seq, a.t_exposure_ns, b.seq, b.t_exposure_ns) == (7, 100, 8, 200)


def test_unreadable_image_is_a_counted_error_not_a_crash(tmp_path: Path):
    folder = tmp_path / "bad"
    folder.mkdir()
    cv2.imwrite(str(folder / "f0.png"), test_frame(0))
    (folder / "f1.png").write_bytes(b"\x89PNG but not really")
    cv2.imwrite(str(folder / "f2.png"), test_frame(2))
    src = open_frame_source(f"folder:{folder}")
    assert src.read().seq == 0
    assert src.read() is None and src.errors == 1 and src.gaps == 1 and "cannot read" in src.last_error
    assert src.read().seq == 2
    assert src.gaps == 1  # the failed read already accounts for sequence number 1


def test_sources_that_cannot_open_name_the_url(tmp_path: Path):
    missing = tmp_path / "nope.avi"
    with pytest.raises(FrameSourceError, match=f"opencv:{missing}.*no such file"):
        open_frame_source(f"opencv:{missing}")
    not_video = tmp_path / "text.avi"
    not_video.write_text("hello")
    with pytest.raises(FrameSourceError, match="cannot open"):
        open_frame_source(f"opencv:{not_video}")
    with pytest.raises(FrameSourceError, match="not a folder"):
        open_frame_source(f"folder:{tmp_path / 'none'}")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FrameSourceError, match="no image files"):
        open_frame_source(f"folder:{tmp_path / 'empty'}")
    with pytest.raises(FrameSourceError, match="unknown frame-source scheme 'ftp'"):
        open_frame_source("ftp://example.org/x.avi")
    with pytest.raises(FrameSourceError, match="not a frame-source URL"):
        open_frame_source("just-a-name")
    with pytest.raises(FrameSourceError, match="opencv:"):
        open_frame_source("opencv:")


def test_bad_timestamps_csv_is_reported(tmp_path: Path):
    folder = tmp_path / "f"
    folder.mkdir()
    cv2.imwrite(str(folder / "0.png"), test_frame(0))
    (folder / "timestamps.csv").write_text("name,time\n0.png,1\n")
    with pytest.raises(FrameSourceError, match="needs columns file, t_ns"):
        open_frame_source(f"folder:{folder}")


def test_zenoh_source_reads_published_frames_and_counts_gaps():
    from rt_pipeline.io.bus import Bus, BusConfig, free_tcp_port
    from rt_pipeline.wire.messages import FrameHeader

    hub = f"tcp/127.0.0.1:{free_tcp_port()}"
    with Bus(BusConfig(listen=(hub,))) as publisher_bus:
        pub = publisher_bus.publisher("rtp/camera/frame")
        source = open_frame_source("zenoh:rtp/camera/frame", connect=(hub,), capacity=8)
        try:
            assert publisher_bus.wait_matched(pub, 10.0)
            for seq in (0, 1, 3):  # frame 2 never arrives
                image = np.full((48, 64), 10 * seq, np.uint8)
                pub.put(FrameHeader(seq, 1000 + seq, 64, 48, 64, FrameHeader.GREY8, 0).encode() + image.tobytes())
            got = [source.read(timeout_s=5.0) for _ in range(3)]
            assert [r.seq for r in got] == [0, 1, 3]
            assert got[2].t_exposure_ns == 1003 and int(got[2].image[0, 0]) == 30
            assert source.gaps == 1
            assert source.read(timeout_s=0.05) is None and source.gaps == 2  # nothing more: a counted gap
            pub.put(b"not a frame")
            assert source.read(timeout_s=2.0) is None and source.errors == 1  # bad data: counted, no crash
        finally:
            source.close()
def test_a_new_scheme_can_be_registered(tmp_path: Path):
    class Constant(FrameSource):
        def __init__(self, url: str, target: str, **kw: object) -> None:
            super().__init__(url, **kw)
            self.n = int(target)

        def _open(self) -> None:
            self.k = 0

        def _read(self, timeout_s: float | None) -> FrameRecord | None:
            if self.k >= self.n:
                return None
            self.k += 1
            return FrameRecord(np.zeros((2, 2), np.uint8), self._clock_ns(), self.k - 1)

        def _close(self) -> None:
            pass

    register_scheme("const", Constant)
    try:
        src = open_frame_source("const:2")
        assert [src.read().seq, src.read().seq, src.read()] == [0, 1, None]
        assert src.counters == {"frames": 2, "gaps": 1, "errors": 0}
    finally:
        SCHEMES.pop("const")


def test_read_before_open_is_an_error(video: Path):
    src = open_frame_source(f"opencv:{video}", open_now=False)
    with pytest.raises(FrameSourceError, match="not open"):
        src.read()
    src.open()
    assert src.read() is not None
    src.close()
    src.open()  # re-open starts again
    assert src.read().seq == 0
    src.close()


def test_footage_knows_its_size_at_open_and_takes_no_frame(video: Path, tmp_path: Path):
    src = open_frame_source(f"opencv:{video}")
    assert src.size == (W, H) and not src.live and src.stamped
    assert src.frames == 0 and src.read().seq == 0  # opening read no frame: the first read is frame 0
    assert src.read().index == 1  # footage: each frame's position in it
    src.close()
    folder = tmp_path / "f"
    folder.mkdir()
    for k in range(2):
        cv2.imwrite(str(folder / f"{k}.png"), test_frame(k))
    src = open_frame_source(f"folder:{folder}")
    assert src.size == (W, H) and not src.live and src.frames == 0
    assert not src.stamped and "no timestamps CSV" in src.unstamped_reason()
    assert src.read().index == 0
    src.close()


def test_a_timestamps_csv_missing_a_file_is_not_stamped(tmp_path: Path):
    folder = tmp_path / "f"
    folder.mkdir()
    for k in range(3):
        cv2.imwrite(str(folder / f"frame_{k}.png"), test_frame(k))
    (folder / "timestamps.csv").write_text("file,t_ns\nframe_0.png,0\nframe_2.png,66666666\n")
    src = open_frame_source(f"folder:{folder}")
    assert not src.stamped and src.unstamped_reason() == "no t_ns in its timestamps CSV for frame_1.png"
    src.close()


def test_cameras_streams_and_the_bus_are_live():
    from rt_pipeline.io.frames import OpenCVSource, ZenohFrameSource

    assert OpenCVSource.live and ZenohFrameSource.live  # until opened, and a camera or stream stays so
    src = OpenCVSource("opencv:rtsp://127.0.0.1:1/none", "rtsp://127.0.0.1:1/none")
    assert src.live and not src.stamped and "camera or a stream" in src.unstamped_reason()


def test_footage_can_be_peeked_at_and_skipped_without_decoding(video: Path, tmp_path: Path):
    src = open_frame_source(f"opencv:{video}")
    assert src.peek() == (0, 0) and src.peek() == (0, 0)  # looking twice does not move on
    assert src.read().seq == 0
    index, t_ns = src.peek()
    assert index == 1 and t_ns == pytest.approx(1e9 / 30, abs=1e3)
    src.skip()
    src.skip()  # frame 2, never looked at
    r = src.read()
    assert (r.seq, r.index) == (3, 3) and r.t_exposure_ns == pytest.approx(3e9 / 30, abs=1e3)
    assert np.abs(r.image.astype(int) - test_frame(3)).mean() < 3.0
    assert src.skipped == 2 and src.gaps == 0  # skipped on purpose: not gaps
    src.close()
    folder = tmp_path / "f"
    folder.mkdir()
    for k in range(3):
        cv2.imwrite(str(folder / f"frame_{k}.png"), test_frame(k))
    (folder / "timestamps.csv").write_text("file,t_ns\nframe_0.png,0\nframe_1.png,10\nframe_2.png,20\n")
    src = open_frame_source(f"folder:{folder}")
    assert src.peek() == (0, 0)
    src.skip()
    assert src.peek() == (1, 10) and src.read().seq == 1 and src.peek() == (2, 20)
    src.skip()
    assert src.peek() is None and src.read() is None and src.exhausted
    assert src.skipped == 2 and src.gaps == 1  # only the read past the end
    src.close()
