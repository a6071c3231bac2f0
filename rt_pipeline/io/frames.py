"""Frame sources for the workstation, chosen by URL (swapping in a real camera is a URL change, docs/HARDWARE.md).

    opencv:0                     camera 0 through cv2.VideoCapture (the real mvBlueFox or any webcam)
    opencv:/path/video.avi       a video file; any other cv2.VideoCapture-able URL works too
    opencv:rtsp://host/stream    (e.g. a network stream)
    folder:/path/to/images       sorted image files (png, jpg, bmp, tif, pgm, ppm); an optional timestamps CSV
                                 (``folder:/path?timestamps=/path/times.csv``, else ``timestamps.csv`` in the folder)
    zenoh:rtp/camera/frame       any publisher of frames on the bus (the emulated camera; the workstation itself
                                 subscribes directly, with a callback that stamps each arrival)

``open_frame_source(url)`` returns an opened `FrameSource`. ``read(timeout_s)`` returns a `FrameRecord` or None;
None means no frame this time (end of stream, a failed read, an unreadable file) and is counted, never raised,
so a missing frame cannot stop the pipeline. Counters: ``frames`` (delivered), ``gaps`` (missing sequence
numbers plus reads that returned no frame), ``errors`` (reads that failed with an error, e.g. a corrupt image).
A source that cannot be opened raises `FrameSourceError` naming the URL.

Timestamps: ``t_receive_ns`` is the workstation's clock when the frame was read (time.monotonic_ns unless a
clock is injected); ``t_exposure_ns`` is the source's own exposure time stamp when it has one (a timestamps
CSV, a video's presentation time, a camera's driver time stamp), else None.

Timestamps CSV (folder source): a header and columns ``file`` (file name in the folder) and ``t_ns`` (exposure
mid-time, integer ns); an optional ``seq`` column gives the sequence numbers (else they come from the trailing
integer of the file name, else the file's position).
"""

from __future__ import annotations

import csv
import math
import re
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs

import cv2
import numpy as np
from numpy.typing import NDArray

from rt_pipeline.errors import FrameSourceError, WireError
from rt_pipeline.io.bus import Bus, BusConfig
from rt_pipeline.wire.messages import FrameHeader, decode_frame

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".pnm", ".webp")


@dataclass(frozen=True, slots=True)
class FrameRecord:
    """One frame: the image (grey uint8 H x W unless the source was opened with grey=False), time stamps
    (ns) and the source's sequence number."""

    image: NDArray[np.uint8]
    t_receive_ns: int
    seq: int
    t_exposure_ns: int | None = None


class FrameSource(ABC):
    """A stream of frames. Subclasses implement ``_open``, ``_read`` and ``_close``."""

    scheme = ""

    def __init__(self, url: str, *, grey: bool = True, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self.url = url
        self.grey = grey
        self._clock_ns = clock_ns
        self.frames = 0
        self.gaps = 0
        self.errors = 0
        self.is_open = False
        self.exhausted = False
        self.last_error = ""
        self._last_seq: int | None = None

    # lifecycle -----------------------------------------------------------------------------------------
    def open(self) -> FrameSource:
        """Open the source (idempotent); raises FrameSourceError naming the URL if it cannot be opened."""
        if not self.is_open:
            self._open()
            self.is_open = True
            self.exhausted = False
        return self

    def close(self) -> None:
        if self.is_open:
            try:
                self._close()
            finally:
                self.is_open = False

    def __enter__(self) -> FrameSource:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def read(self, timeout_s: float | None = None) -> FrameRecord | None:
        """The next frame, or None (counted as a gap) when there is none; never raises for a bad frame."""
        if not self.is_open:
            raise FrameSourceError(f"{self.url}: read() on a source that is not open")
        try:
            record = self._read(timeout_s)
        except Exception as exc:  # a failed read is a counted gap, never fatal
            self.errors += 1
            self.gaps += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            return None
        if record is None:
            self.gaps += 1
            return None
        if self._last_seq is not None and record.seq > self._last_seq + 1:
            self.gaps += record.seq - self._last_seq - 1
        self._last_seq = record.seq
        self.frames += 1
        return record

    @property
    def counters(self) -> dict[str, int]:
        return {"frames": self.frames, "gaps": self.gaps, "errors": self.errors}

    # helpers -------------------------------------------------------------------------------------------
    def _convert(self, image: NDArray) -> NDArray[np.uint8]:
        if image.dtype != np.uint8:
            if image.dtype == np.uint16:
                image = (image >> 8).astype(np.uint8)
            else:
                raise ValueError(f"unsupported pixel type {image.dtype}")
        if self.grey and image.ndim == 3:
            if image.shape[2] == 1:
                return np.ascontiguousarray(image[:, :, 0])
            code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
            return cv2.cvtColor(image, code)
        return image

    @abstractmethod
    def _open(self) -> None: ...

    @abstractmethod
    def _read(self, timeout_s: float | None) -> FrameRecord | None: ...

    @abstractmethod
    def _close(self) -> None: ...


class OpenCVSource(FrameSource):
    """cv2.VideoCapture: a camera index (``opencv:0``), a file path or any URL cv2 can open.

    ``timeout_s`` is passed to the backend as CAP_PROP_READ_TIMEOUT_MSEC when it supports it (network streams);
    files return at once and cameras block for at most one frame period in their driver.
    """

    scheme = "opencv"

    def __init__(self, url: str, target: str, **kwargs: Any) -> None:
        super().__init__(url, **kwargs)
        self._target: int | str = int(target) if re.fullmatch(r"\d+", target) else target
        self._cap: Any = None
        self._index = 0
        self._timeout_ms: float | None = None

    def _open(self) -> None:
        target = self._target
        if target == "":
            raise FrameSourceError(f"{self.url}: no camera index, file or URL after 'opencv:'")
        if isinstance(target, str) and "://" not in target and not Path(target).exists():
            raise FrameSourceError(f"{self.url}: no such file: {target}")
        cap = cv2.VideoCapture(target)
        if not cap.isOpened():
            cap.release()
            what = f"camera {target}" if isinstance(target, int) else repr(target)
            raise FrameSourceError(f"{self.url}: cv2.VideoCapture cannot open {what}")
        self._cap = cap
        self._index = 0
        self._timeout_ms = None

    def _read(self, timeout_s: float | None) -> FrameRecord | None:
        if self.exhausted:
            return None
        if timeout_s is not None and timeout_s > 0 and self._timeout_ms != timeout_s * 1e3:
            self._timeout_ms = timeout_s * 1e3
            self._cap.set(cv2.CAP_PROP_READ_TIMEOUT_MSEC, self._timeout_ms)  # ignored by backends without it
        ok, image = self._cap.read()
        t_receive = self._clock_ns()
        if not ok or image is None:
            if isinstance(self._target, str) and "://" not in self._target:
                self.exhausted = True  # a file: end of stream
            return None
        pos = self._cap.get(cv2.CAP_PROP_POS_FRAMES)
        seq = int(pos) - 1 if pos and pos > 0 else self._index
        self._index = seq + 1
        pos_ms = self._cap.get(cv2.CAP_PROP_POS_MSEC)
        t_exp = round(pos_ms * 1e6) if isinstance(self._target, str) and math.isfinite(pos_ms) else None
        return FrameRecord(self._convert(image), t_receive, seq, t_exp)

    def _close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class FolderSource(FrameSource):
    """Sorted image files in a folder, with optional exposure time stamps from a CSV file."""

    scheme = "folder"

    def __init__(self, url: str, target: str, timestamps: str | None = None, **kwargs: Any) -> None:
        super().__init__(url, **kwargs)
        path, _, query = target.partition("?")
        self.folder = Path(path)
        q = parse_qs(query)
        self.timestamps_path = Path(timestamps) if timestamps else (Path(q["timestamps"][0]) if "timestamps" in q
                                                                      else None)
        self._files: list[Path] = []
        self._seq: list[int] = []
        self._t: list[int | None] = []
        self._next = 0

    def _open(self) -> None:
        if not str(self.folder):
            raise FrameSourceError(f"{self.url}: no folder after 'folder:'")
        if not self.folder.is_dir():
            raise FrameSourceError(f"{self.url}: not a folder: {self.folder}")
        files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
        if not files:
            raise FrameSourceError(f"{self.url}: no image files ({', '.join(IMAGE_SUFFIXES)}) in {self.folder}")
        csv_path = self.timestamps_path
        if csv_path is None and (self.folder / "timestamps.csv").is_file():
            csv_path = self.folder / "timestamps.csv"
        times: dict[str, tuple[int | None, int | None]] = {}
        if csv_path is not None:
            times = self._read_timestamps(csv_path)
        self._files, self._seq, self._t = [], [], []
        for i, f in enumerate(files):
            t_ns, seq = times.get(f.name, (None, None))
            if seq is None:
                m = re.search(r"(\d+)(?=\D*$)", f.stem)
                seq = int(m.group(1)) if m else i
            self._files.append(f)
            self._seq.append(seq)
            self._t.append(t_ns)
        order = sorted(range(len(files)), key=lambda k: (self._seq[k], self._files[k].name))
        self._files = [self._files[k] for k in order]
        self._seq = [self._seq[k] for k in order]
        self._t = [self._t[k] for k in order]
        self._next = 0

    def _read_timestamps(self, path: Path) -> dict[str, tuple[int | None, int | None]]:
        try:
            fh = path.open(newline="")
        except OSError as exc:
            raise FrameSourceError(f"{self.url}: cannot open timestamps CSV {path}: {exc.strerror}") from None
        out: dict[str, tuple[int | None, int | None]] = {}
        with fh:
            reader = csv.DictReader(fh)
            header = reader.fieldnames or []
            if "file" not in header or "t_ns" not in header:
                raise FrameSourceError(f"{self.url}: timestamps CSV {path} needs columns file, t_ns "
                                       f"(found {', '.join(header) or 'no header'})")
            for line, row in enumerate(reader, start=2):
                try:
                    t_ns = int(row["t_ns"])
                    seq = int(row["seq"]) if row.get("seq") not in (None, "") else None
                except (TypeError, ValueError):
                    raise FrameSourceError(f"{self.url}: {path}: line {line}: t_ns and seq must be integers, "
                                           f"got {row.get('t_ns')!r}, {row.get('seq')!r}") from None
                out[row["file"]] = (t_ns, seq)
        return out

    def _read(self, timeout_s: float | None) -> FrameRecord | None:
        if self._next >= len(self._files):
            self.exhausted = True
            return None
        k = self._next
        self._next += 1
        image = cv2.imread(str(self._files[k]), cv2.IMREAD_UNCHANGED)
        if image is None:
            self._last_seq = self._seq[k]  # counted once, as this failed read, not again as a sequence gap
            raise OSError(f"cannot read image {self._files[k]}")
        return FrameRecord(self._convert(image), self._clock_ns(), self._seq[k], self._t[k])

    def _close(self) -> None:
        self._next = 0


class ZenohFrameSource(FrameSource):
    """The emulated camera (or any publisher of ``FrameHeader`` + grey pixels) on zenoh:
    ``zenoh:rtp/camera/frame``. Options: ``bus`` (an open ``rt_pipeline.io.bus.Bus`` to share) or ``connect``
    (endpoints for a session of its own; default: none, so it only hears what reaches it through a listener).
    Frames are kept latest-first in a small ring (``capacity``): a consumer that falls behind skips frames, which
    the sequence numbers count as gaps, instead of falling ever further behind real time."""

    scheme = "zenoh"

    def __init__(self, url: str, target: str, bus: Any = None, connect: tuple[str, ...] = (),
                 capacity: int = 2, **kwargs: Any) -> None:
        super().__init__(url, **kwargs)
        self.key = target or "rtp/camera/frame"
        self._bus = bus
        self._own_bus = bus is None
        self._connect = tuple(connect)
        self._capacity = int(capacity)
        self._sub = None
        self.bad_messages = 0

    def _open(self) -> None:
        try:
            if self._bus is None:
                self._bus = Bus(BusConfig(connect=self._connect))
            self._sub = self._bus.subscribe_latest(self.key, self._capacity)
        except Exception as exc:
            raise FrameSourceError(f"{self.url}: cannot subscribe on zenoh: {exc}") from None

    def _read(self, timeout_s: float | None) -> FrameRecord | None:
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            sample = self._sub.try_recv()
            if sample is not None:
                data = sample.payload.to_bytes()
                try:
                    header = decode_frame(data)
                except WireError:
                    self.bad_messages += 1
                    raise ValueError("a message on the frame key is not a valid frame") from None
                pixels = np.frombuffer(data, np.uint8, offset=FrameHeader.SIZE).reshape(header.height, header.stride)
                return FrameRecord(pixels[:, : header.width], self._clock_ns(), header.seq, header.sample_time_ns)
            if deadline is not None and time.monotonic() >= deadline:
                return None
            time.sleep(0.0005)

    def _close(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None
        if self._own_bus and self._bus is not None:
            self._bus.close()
            self._bus = None


SourceFactory = Callable[..., FrameSource]
SCHEMES: dict[str, SourceFactory] = {}


def register_scheme(scheme: str, factory: SourceFactory) -> None:
    """Make ``scheme:...`` URLs open with ``factory(url, target, **options)`` (replaces an earlier entry)."""
    if not re.fullmatch(r"[a-z][a-z0-9+.-]*", scheme):
        raise ValueError(f"invalid URL scheme {scheme!r}")
    SCHEMES[scheme] = factory


register_scheme("opencv", OpenCVSource)
register_scheme("folder", FolderSource)
register_scheme("zenoh", ZenohFrameSource)


def open_frame_source(url: str, *, open_now: bool = True, **options: Any) -> FrameSource:
    """The frame source for ``url`` (see the module docstring), opened unless ``open_now`` is False.

    Options: ``grey`` (default True: convert to 8-bit grey), ``clock_ns`` (receive-time clock), and for folders
    ``timestamps`` (a CSV path). Raises FrameSourceError for an unknown scheme or a source that cannot be
    opened, NotImplementedError for a registered scheme that is not implemented yet.
    """
    if not isinstance(url, str) or ":" not in url:
        raise FrameSourceError(f"{url!r}: not a frame-source URL (expected scheme:target, schemes: "
                               f"{', '.join(sorted(SCHEMES))})")
    scheme, _, target = url.partition(":")
    factory = SCHEMES.get(scheme)
    if factory is None:
        raise FrameSourceError(f"{url}: unknown frame-source scheme {scheme!r} (known: {', '.join(sorted(SCHEMES))})")
    source = factory(url, target, **options)
    if open_now:
        source.open()
    return source
