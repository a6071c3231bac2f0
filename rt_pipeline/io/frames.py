"""Frame sources for the workstation, chosen by URL (swapping in a real camera is a URL change, docs/HARDWARE.md).

    opencv:0                     camera 0 through cv2.VideoCapture (the real mvBlueFox or any webcam)
    opencv:/path/video.avi       a video file; any other cv2.VideoCapture-able file works too
    opencv:rtsp://host/stream    a network stream (any target with "://"; a device file such as /dev/video0 too)
    folder:/path/to/images       sorted image files (png, jpg, bmp, tif, pgm, ppm); an optional timestamps CSV
                                 (``folder:/path?timestamps=/path/times.csv``, else ``timestamps.csv`` in the folder)
    zenoh:rtp/camera/frame       any publisher of frames on the bus (the emulated camera; the workstation itself
                                 subscribes directly, with a callback that stamps each arrival)

``open_frame_source(url)`` returns an opened `FrameSource`. ``read(timeout_s)`` returns a `FrameRecord` or None;
None means no frame this time (end of stream, a failed read, an unreadable file) and is counted, never raised,
so a missing frame cannot stop the pipeline. Counters: ``frames`` (delivered), ``gaps`` (missing sequence
numbers plus reads that returned no frame), ``errors`` (reads that failed with an error, e.g. a corrupt image);
``exhausted`` is True once footage has reached its end. A source that cannot be opened raises
`FrameSourceError` naming the URL. Opening takes no frame: it reads only the frame size (``size``, (width,
height) px: a video's stream properties, a folder's first image; None where it is not known before a frame, a
stream's), so that a source of the wrong size is refused before a run starts.

Live or footage (``FrameSource.live``): a camera, a stream or the bus is live, it delivers frames at its own
rate; footage (a video file, a folder) holds recorded frames, each with its position in the footage
(``FrameRecord.index``, from 0) and, when ``stamped``, a time stamp of its own; ``peek()`` tells the next
frame's index and time stamp without decoding it and ``skip()`` passes over it (counted in ``skipped``, not as a
gap). Footage is read as fast as it decodes; `FramePacing` is the rule that places it on a run's clock (the
workstation's input, ``rt_pipeline.nodes.inputs.SourceFrames``, and the offline replay,
``rt_pipeline.study.replay``, both use it).

Timestamps: ``t_receive_ns`` is the clock when the frame was read (time.monotonic_ns unless a clock is
injected); ``t_exposure_ns`` is the source's own time stamp when it has one, else None. Footage's stamps are
time since the footage's start (its t = 0, not its first frame): a video file's presentation time
(CAP_PROP_POS_MSEC, 0 at the first frame of a file that starts at 0), a folder's ``t_ns``. A zenoh frame
carries its publisher's exposure mid-time on CLOCK_MONOTONIC. Cameras and network streams have none (their
frames are stamped when they are read).

Timestamps CSV (folder source): a header and columns ``file`` (file name in the folder) and ``t_ns`` (exposure
mid-time, integer ns since the footage's start); an optional ``seq`` column gives the sequence numbers (else they
come from the trailing integer of the file name, else the file's position). `FolderWriter` writes such a folder
(lossless PNG files and their timestamps.csv), e.g. a recording's frames (``rtp frames``).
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
    (ns), the source's sequence number and, for footage, the frame's position in it (from 0; None when live)."""

    image: NDArray[np.uint8]
    t_receive_ns: int
    seq: int
    t_exposure_ns: int | None = None
    index: int | None = None


class FrameSource(ABC):
    """A stream of frames. Subclasses implement ``_open``, ``_read`` and ``_close``; footage sets ``live`` False,
    gives each frame its ``index``, says whether every frame has a time stamp of its own (``stamped``) and may
    implement ``_peek`` and ``_skip`` (the next frame's index and stamp without decoding it; passing over it)."""

    scheme = ""
    #: frames come at the source's own rate (a camera, a stream); False: footage, read as fast as it decodes
    live = True

    def __init__(self, url: str, *, grey: bool = True, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self.url = url
        self.grey = grey
        self._clock_ns = clock_ns
        self.frames = 0
        self.gaps = 0
        self.errors = 0
        self.skipped = 0
        self.is_open = False
        self.exhausted = False
        self.last_error = ""
        self.size: tuple[int, int] | None = None  # (width, height) px when known at open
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

    def peek(self) -> tuple[int | None, int | None] | None:
        """(index, time stamp) of the next frame of footage, without decoding it; None at its end or where the
        source cannot tell (a live one, one without ``_peek``, a failed look)."""
        if not self.is_open:
            raise FrameSourceError(f"{self.url}: peek() on a source that is not open")
        try:
            return self._peek()
        except Exception:  # a failed look is no answer, never fatal
            return None

    def skip(self) -> None:
        """Pass over the next frame without decoding it (the one ``peek`` told of): counted in ``skipped``, not
        as a gap."""
        seq = self._skip()
        if seq is not None:
            self._last_seq = seq
        self.skipped += 1

    def _peek(self) -> tuple[int | None, int | None] | None:
        return None

    def _skip(self) -> int | None:
        raise NotImplementedError(f"{self.url}: this source cannot skip a frame")

    @property
    def counters(self) -> dict[str, int]:
        return {"frames": self.frames, "gaps": self.gaps, "errors": self.errors}

    @property
    def stamped(self) -> bool:
        """Every frame carries a time stamp of its own (``FrameRecord.t_exposure_ns``)."""
        return False

    def unstamped_reason(self) -> str:
        """Why ``stamped`` is False, in a few words (for a message)."""
        return "its frames have no time stamps of their own"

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

    A regular file is footage: its frames' ``index`` is their number in the file and their time stamp the
    presentation time (CAP_PROP_POS_MSEC); a failed read is its end (``exhausted``). A camera index, a device
    file or a URL with "://" is live: no time stamp, and a failed read is only a gap. ``size`` comes from
    CAP_PROP_FRAME_WIDTH / HEIGHT when the backend gives them at open.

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
        self._grabbed = False  # a file: the next frame is grabbed (peeked at), not yet retrieved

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
        self._grabbed = False
        self.live = not (isinstance(target, str) and "://" not in target and Path(target).is_file())
        w, h = cap.get(cv2.CAP_PROP_FRAME_WIDTH), cap.get(cv2.CAP_PROP_FRAME_HEIGHT)
        self.size = (round(w), round(h)) if w > 0 and h > 0 else None

    @property
    def stamped(self) -> bool:
        return not self.live

    def unstamped_reason(self) -> str:
        return "a camera or a stream has no time stamps of its own"

    def _peek(self) -> tuple[int | None, int | None] | None:
        if self.live or self.exhausted:
            return None
        if not self._grabbed:
            if not self._cap.grab():  # the next frame, not converted (retrieve does that)
                self.exhausted = True
                return None
            self._grabbed = True
        pos, pos_ms = self._cap.get(cv2.CAP_PROP_POS_FRAMES), self._cap.get(cv2.CAP_PROP_POS_MSEC)
        index = int(pos) - 1 if pos and pos > 0 else self._index
        return index, (round(pos_ms * 1e6) if math.isfinite(pos_ms) else None)

    def _skip(self) -> int | None:
        peeked = self._peek()
        if peeked is None:
            return None
        self._grabbed = False
        self._index = peeked[0] + 1
        return peeked[0]

    def _read(self, timeout_s: float | None) -> FrameRecord | None:
        if self.exhausted:
            return None
        if timeout_s is not None and timeout_s > 0 and self._timeout_ms != timeout_s * 1e3:
            self._timeout_ms = timeout_s * 1e3
            self._cap.set(cv2.CAP_PROP_READ_TIMEOUT_MSEC, self._timeout_ms)  # ignored by backends without it
        if self._grabbed:
            self._grabbed = False
            ok, image = self._cap.retrieve()
        else:
            ok, image = self._cap.read()
        t_receive = self._clock_ns()
        if not ok or image is None:
            if not self.live:
                self.exhausted = True  # a file: end of stream
            return None
        pos = self._cap.get(cv2.CAP_PROP_POS_FRAMES)
        seq = int(pos) - 1 if pos and pos > 0 else self._index
        self._index = seq + 1
        if self.live:
            return FrameRecord(self._convert(image), t_receive, seq)
        pos_ms = self._cap.get(cv2.CAP_PROP_POS_MSEC)
        t_exp = round(pos_ms * 1e6) if math.isfinite(pos_ms) else None
        return FrameRecord(self._convert(image), t_receive, seq, t_exp, seq)

    def _close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class FolderSource(FrameSource):
    """Sorted image files in a folder, with optional exposure time stamps from a CSV file: footage, whose frame
    ``index`` is its ``seq`` when the timestamps CSV gives one for every file (frames numbered from the
    footage's start, as ``rtp frames`` writes them: a frame missing from the folder keeps its slot), else the
    file's position in sequence-number order (an unreadable file keeps its place). ``size`` is the first
    image's, read at open."""

    scheme = "folder"
    live = False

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
        self._index: list[int] = []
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
        numbered = all(times.get(f.name, (None, None))[1] is not None for f in files)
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
        self._index = list(self._seq) if numbered else list(range(len(files)))
        self._next = 0
        first = cv2.imread(str(self._files[0]), cv2.IMREAD_UNCHANGED)  # its size only: no frame is taken
        self.size = None if first is None else (first.shape[1], first.shape[0])

    @property
    def stamped(self) -> bool:
        return bool(self._files) and all(t is not None for t in self._t)

    def unstamped_reason(self) -> str:
        missing = [f.name for f, t in zip(self._files, self._t, strict=True) if t is None]
        if len(missing) == len(self._files):
            return f"no timestamps CSV ({self.folder / 'timestamps.csv'} or ?timestamps=PATH)"
        return f"no t_ns in its timestamps CSV for {missing[0]}" + (f" and {len(missing) - 1} more file(s)"
                                                                   if len(missing) > 1 else "")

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

    def _peek(self) -> tuple[int | None, int | None] | None:
        return (self._index[self._next], self._t[self._next]) if self._next < len(self._files) else None

    def _skip(self) -> int | None:
        if self._next >= len(self._files):
            return None
        self._next += 1
        return self._seq[self._next - 1]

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
        return FrameRecord(self._convert(image), self._clock_ns(), self._seq[k], self._t[k], self._index[k])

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


# -- pacing footage on a run's clock ----------------------------------------------------------------------
PACING_MODES = ("rate", "timestamps")
#: a frame of footage taken more than this many frame periods after its release time is dropped (the reader is
#: behind): what goes out stays fresh, as the emulated camera's backlog of three frames does
MAX_LATE_PERIODS = 3


class FramePacing:
    """Where footage's frames fall on a run's clock: the one rule of the workstation's input (real time) and the
    offline replay (the stamps alone).

    ``offset_ns(index, t_source_ns)`` is frame ``index``'s time since the run's t = 0, both its exposure mid-time
    (its ``FrameHeader.sample_time_ns`` is t0_ns + offset) and its release time (it is handed over then):

    - ``"rate"``: ``index * period_ns`` with ``period_ns = round(1e9 / frame_rate_hz)``, the emulated camera's
      exposure mid-time of its frame k (``hw_emulators.devices.camera``: t0 + k * period);
    - ``"timestamps"``: ``t_source_ns``, the frame's own time stamp taken as time since the footage's start (a
      folder's ``t_ns``, a video's CAP_PROP_POS_MSEC): the footage's t = 0 falls on the run's t = 0, so a frame
      stamped 0 is released at the start and the spacing is the stamps'.

    ``time_ns`` is that offset alone (no bookkeeping). A frame whose offset is not after the previous frame's is
    out of order: ``offset_ns`` gives None and counts it in ``out_of_order`` (it is dropped).
    ``late(offset_ns, elapsed_ns)``: ``elapsed_ns`` after t = 0 is more than ``MAX_LATE_PERIODS`` frame periods
    past the frame's release time (in real time a reader that comes to such a frame skips it undecoded).
    """

    def __init__(self, mode: str, frame_rate_hz: float) -> None:
        if mode not in PACING_MODES:
            raise ValueError(f"pacing {mode!r} is not one of {', '.join(PACING_MODES)}")
        if not frame_rate_hz > 0:
            raise ValueError(f"frame rate must be > 0, got {frame_rate_hz!r}")
        self.mode = mode
        self.period_ns = round(1e9 / frame_rate_hz)
        self.max_late_ns = MAX_LATE_PERIODS * self.period_ns
        self.out_of_order = 0
        self._last_ns: int | None = None

    def time_ns(self, index: int | None, t_source_ns: int | None) -> int:
        """Frame ``index``'s time since the run's t = 0 (class docstring). ValueError when the mode needs what
        the frame does not have (an index, a time stamp)."""
        if self.mode == "rate":
            if index is None:
                raise ValueError("rate pacing needs the frame's position in the footage")
            return index * self.period_ns
        if t_source_ns is None:
            raise ValueError("timestamps pacing needs the frame's own time stamp")
        return int(t_source_ns)

    def offset_ns(self, index: int | None, t_source_ns: int | None) -> int | None:
        """``time_ns`` of the next frame taken, or None (counted) when it is not after the previous one's."""
        t = self.time_ns(index, t_source_ns)
        if self._last_ns is not None and t <= self._last_ns:
            self.out_of_order += 1
            return None
        self._last_ns = t
        return t

    def late(self, offset_ns: int, elapsed_ns: int) -> bool:
        """The frame released at ``offset_ns`` is taken at ``elapsed_ns`` (both since t = 0), too late to go out."""
        return elapsed_ns - offset_ns > self.max_late_ns


# -- writing a folder source ------------------------------------------------------------------------------
TIMESTAMPS_CSV = "timestamps.csv"


class FolderWriter:
    """Frames into a folder that ``folder:DIR`` reads back exactly: lossless PNG files ``frame_NNNNNN.png``
    (N: the frame's position, from 0) and ``timestamps.csv`` (columns file, t_ns, seq). ``t_ns`` is the frame's
    time since the footage's start (what ``FramePacing`` "timestamps" takes). A folder that already holds image
    files or a timestamps.csv is refused (``FrameSourceError``): its frames would be read with the new ones.
    Use as a context manager; ``count`` frames written."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        old = [p.name for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES or p.name == TIMESTAMPS_CSV]
        if old:
            raise FrameSourceError(f"{self.folder}: already holds {sorted(old)[0]} ({len(old)} image or timestamps "
                                   "file(s)): choose an empty folder")
        self.count = 0
        self._csv = (self.folder / TIMESTAMPS_CSV).open("w", newline="")
        self._writer = csv.writer(self._csv)
        self._writer.writerow(("file", "t_ns", "seq"))

    def add(self, image: NDArray[np.uint8], t_ns: int, seq: int) -> Path:
        """Write one frame (grey or colour, 8 or 16 bit), stamped ``t_ns`` ns since the footage's start."""
        path = self.folder / f"frame_{self.count:06d}.png"
        if not cv2.imwrite(str(path), np.ascontiguousarray(image)):
            raise FrameSourceError(f"{path}: cannot write the PNG file")
        self._writer.writerow((path.name, int(t_ns), int(seq)))
        self.count += 1
        return path

    def close(self) -> None:
        if not self._csv.closed:
            self._csv.close()

    def __enter__(self) -> FolderWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
