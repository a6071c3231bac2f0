"""The serial velocity link: pyserial on both ends, opened by URL (docs/WIRE.md, docs/HARDWARE.md).

- ``PtyPair``: two pseudo-terminals in raw mode joined by a relay thread, as ``socat pty,raw pty,raw`` makes,
  so both ends are real tty paths any serial tool can open. Optional symlinks give the ends stable names
  (like /dev/serial/by-id), so a pair torn down and made again looks like a cable unplugged and replugged.
- The sender is the PUMA workstation's (``hw_emulators.devices.serial_sender``): in the lab it ran on
  another computer, and so it lives with the emulators.
- ``python -m rt_pipeline.io.serial_link monitor URL`` decodes what arrives on a port and prints each sample
  and the decoder's counters: a lab's first check of its own sender.
- ``SerialReader``: reads in its own thread, feeds the streaming ``Decoder`` (a bad frame is counted and
  skipped), hands samples to the consumer through a bounded channel, and survives a port that disappears: it
  reopens with exponential backoff and counts it.
A real port is a URL: ``/dev/ttyUSB0``, ``socket://host:port``, ``loop://`` (tests, one object for both ends),
or any of them wrapped in ``faulty://<url>?<faults>`` (``rt_pipeline.faults.serial``, loaded by pyserial by name
when such a URL is opened).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import os
import select
import signal
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import serial

from rt_pipeline.wire.velocity_frame import PLAUSIBLE_RATE_RADPS, PLAUSIBLE_SPEED_MPS, Decoder

#: the package whose ``protocol_faulty`` module pyserial loads, by name, for a ``faulty://`` URL: the link never
#: imports the fault injector itself
FAULTY_URL_HANDLERS = "rt_pipeline.faults"


def open_port(url: str, baudrate: int = 115200, timeout: float | None = 0.05) -> serial.SerialBase:
    """pyserial's ``serial_for_url`` with 8N1; raises serial.SerialException naming the URL if it cannot."""
    if url.startswith("faulty://") and FAULTY_URL_HANDLERS not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(FAULTY_URL_HANDLERS)
    try:
        return serial.serial_for_url(url, baudrate=baudrate, bytesize=8, parity="N", stopbits=1, timeout=timeout,
                                     write_timeout=1.0)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise serial.SerialException(f"cannot open serial port {url!r}: {exc}") from None


#: bytes the relay holds for an end that does not read, per direction, before it drops what comes (a cable's
#: far end has no buffer at all: what is not read is lost)
RELAY_BUFFER_BYTES = 64 * 1024


class PtyPair:
    """Two raw pseudo-terminals whose slaves are the link's two ends; a relay thread copies between masters.

    The relay never blocks: it reads both masters whenever they have bytes and writes each side's bytes when that
    side's master takes them. Bytes for an end that does not read wait in a buffer of ``buffer_bytes``; beyond
    it they are dropped and counted (``dropped``: bytes per destination end, "a" and "b"), so a side that never
    reads its end cannot stop the other direction."""

    def __init__(self, link_a: str | Path | None = None, link_b: str | Path | None = None,
                 fifo_priority: int | None = None, buffer_bytes: int = RELAY_BUFFER_BYTES) -> None:
        self.fifo_priority = fifo_priority
        self.notes: list[str] = []
        self._fds: list[int] = []
        self.master_a, slave_a = os.openpty()
        self.master_b, slave_b = os.openpty()
        self._fds = [self.master_a, slave_a, self.master_b, slave_b]
        for fd in (slave_a, slave_b):
            tty.setraw(fd)  # before the first byte, or the line discipline echoes and translates
        self.path_a = os.ttyname(slave_a)
        self.path_b = os.ttyname(slave_b)
        # the relay keeps its own slave fds open, so a master never sees EIO while no end is open
        self._slaves = (slave_a, slave_b)
        self.links: list[Path] = []
        for link, target in ((link_a, self.path_a), (link_b, self.path_b)):
            if link is not None:
                link = Path(link)
                with contextlib.suppress(FileNotFoundError):
                    link.unlink()
                link.symlink_to(target)
                self.links.append(link)
        self.bytes_relayed = 0
        self.buffer_bytes = int(buffer_bytes)
        self.dropped = {"a": 0, "b": 0}
        for fd in (self.master_a, self.master_b):
            os.set_blocking(fd, False)
        self._wake_r, self._wake_w = os.pipe()
        self._stop = False
        self._thread = threading.Thread(target=self._relay, name="pty-relay", daemon=True)
        self._thread.start()

    @property
    def url_a(self) -> str:
        return str(self.links[0]) if self.links else self.path_a

    @property
    def url_b(self) -> str:
        return str(self.links[1]) if len(self.links) > 1 else self.path_b

    def _relay(self) -> None:
        if self.fifo_priority:
            self.notes = _realtime_thread(self.fifo_priority)
        peer = {self.master_a: self.master_b, self.master_b: self.master_a}
        end = {self.master_a: "a", self.master_b: "b"}
        pending = {self.master_a: bytearray(), self.master_b: bytearray()}  # bytes waiting to go into each master
        while not self._stop:
            writable = [fd for fd, data in pending.items() if data]
            try:
                readable, ready_out, _ = select.select([self.master_a, self.master_b, self._wake_r], writable, [])
            except (OSError, ValueError):
                return
            if self._wake_r in readable:
                return
            try:
                for fd in readable:
                    self._take(fd, pending[peer[fd]], end[peer[fd]])
                for fd in ready_out:
                    self._give(fd, pending[fd])
            except OSError:
                return

    def _take(self, fd: int, out: bytearray, destination: str) -> None:
        """Read what ``fd`` has; keep it for the peer up to the buffer's size, drop and count the rest."""
        try:
            data = os.read(fd, 4096)
        except BlockingIOError:
            return
        room = self.buffer_bytes - len(out)
        out += data[:max(room, 0)]
        if len(data) > room:
            self.dropped[destination] += len(data) - max(room, 0)
        self.bytes_relayed += len(data)

    @staticmethod
    def _give(fd: int, data: bytearray) -> None:
        with contextlib.suppress(BlockingIOError):  # its end's input queue is full: the bytes wait in the buffer
            del data[:os.write(fd, data)]

    def close(self) -> None:
        """Tear the pair down: both ends see their port vanish (read errors), as with a cable pulled."""
        self._stop = True
        os.write(self._wake_w, b"x")
        self._thread.join(timeout=1.0)
        for fd in (*self._fds, self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        for link in self.links:
            with contextlib.suppress(FileNotFoundError):
                link.unlink()

    def __enter__(self) -> PtyPair:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _realtime_thread(priority: int) -> list[str]:
    """SCHED_FIFO for the calling thread (Linux: policy is per thread), so it wakes at once when bytes arrive."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return []
    except (OSError, AttributeError) as exc:
        return [f"SCHED_FIFO {priority} not permitted for the serial thread ({exc})"]


class BoundedChannel:
    """A thread-safe FIFO of at most ``capacity`` items; when full the oldest is dropped and counted."""

    def __init__(self, capacity: int = 1024) -> None:
        self._items: collections.deque = collections.deque(maxlen=capacity)
        self._cond = threading.Condition()
        self.dropped = 0
        self.put_count = 0

    def put(self, item: object) -> None:
        with self._cond:
            if len(self._items) == self._items.maxlen:
                self.dropped += 1
            self._items.append(item)
            self.put_count += 1
            self._cond.notify()

    def get(self, timeout: float | None = None) -> object | None:
        with self._cond:
            if not self._items and not self._cond.wait_for(lambda: self._items, timeout=timeout):
                return None
            return self._items.popleft()

    def drain(self) -> list:
        with self._cond:
            items = list(self._items)
            self._items.clear()
            return items

    def __len__(self) -> int:
        return len(self._items)


@dataclass
class ReaderCounters:
    reads: int = 0
    bytes: int = 0
    port_errors: int = 0
    reopens: int = 0


class SerialReader:
    """Read a serial port in a thread, decode velocity frames, put ``(sample, receive_ns)`` on a channel.

    ``port_factory`` opens the port (by default ``open_port(url)``); pass one returning an existing object to
    share ``loop://`` with a sender. ``on_sample`` (optional) is called in the reader thread after each put:
    keep it to a hand-off.
    """

    def __init__(self, url: str, baudrate: int = 115200, capacity: int = 1024,
                 port_factory: Callable[[], serial.SerialBase] | None = None,
                 backoff_s: tuple[float, float] = (0.01, 1.0),
                 clock_ns: Callable[[], int] = time.monotonic_ns, fifo_priority: int | None = None,
                 max_abs: tuple[float, float] | None = None) -> None:
        self.url = url
        # max_abs: (m/s, rad/s) beyond which a valid frame's values are implausible (counted as out_of_range)
        self.decoder = Decoder() if max_abs is None else Decoder(max_abs=max_abs[0], max_abs_omega=max_abs[1])
        self.opened = threading.Event()  # set while the port is open (tests wait for it before writing)
        self.channel = BoundedChannel(capacity)
        self.counters = ReaderCounters()
        self._factory = port_factory or (lambda: open_port(url, baudrate, timeout=0.05))
        self._backoff = backoff_s
        self._clock_ns = clock_ns
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"serial-reader {url}", daemon=True)
        self.last_error = ""
        self.fifo_priority = fifo_priority
        self.notes: list[str] = []

    def start(self) -> SerialReader:
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        if self.fifo_priority:
            self.notes = _realtime_thread(self.fifo_priority)
        delay = self._backoff[0]
        port = None
        while not self._stop.is_set():
            if port is None:
                try:
                    port = self._factory()
                    delay = self._backoff[0]
                    self.opened.set()
                except (serial.SerialException, OSError) as exc:
                    self.last_error = str(exc)
                    self._stop.wait(delay)
                    delay = min(2.0 * delay, self._backoff[1])
                    continue
            try:
                waiting = port.in_waiting
                data = port.read(waiting if waiting else 1)
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                # the port vanished (cable pulled, pty torn down): count it, close, reopen with backoff
                self.counters.port_errors += 1
                self.opened.clear()
                self.last_error = str(exc)
                with contextlib.suppress(Exception):
                    port.close()
                port = None
                self.counters.reopens += 1
                continue
            if not data:
                continue
            received = self._clock_ns()
            self.counters.reads += 1
            self.counters.bytes += len(data)
            for sample in self.decoder.feed(data):
                self.channel.put((sample, received))
        if port is not None:
            with contextlib.suppress(Exception):
                port.close()


def main(argv: list[str] | None = None) -> int:
    """``python -m rt_pipeline.io.serial_link pty-pair [--link-a PATH] [--link-b PATH]`` or
    ``... monitor URL [--baud B] [--count N] [--timeout-s T] [--quiet]``"""
    parser = argparse.ArgumentParser(prog="python -m rt_pipeline.io.serial_link")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("pty-pair", help="make a raw pty pair (a cable stand-in), print its two paths as JSON, "
                                        "relay until killed")
    p.add_argument("--link-a", default=None, help="symlink to create for end A (default: none)")
    p.add_argument("--link-b", default=None, help="symlink to create for end B (default: none)")
    p.add_argument("--fifo", type=int, default=None, help="SCHED_FIFO priority for the relay thread (default: off)")
    m = sub.add_parser("monitor", help="decode velocity frames arriving on a port as the workstation does: one "
                                       "line per sample, then the decoder's counters as JSON")
    m.add_argument("url", help="pyserial URL of the port: /dev/ttyUSB0, a pty end, socket://host:port")
    m.add_argument("--baud", type=int, default=115200, help="baud rate, 8N1 (default: 115200)")
    m.add_argument("--count", type=int, default=0, help="stop after this many samples (default: 0, no limit)")
    m.add_argument("--timeout-s", type=float, default=10.0,
                   help="stop after this long without a sample (default: 10)")
    m.add_argument("--quiet", action="store_true", help="only the counters at the end")
    m.add_argument("--max-speed", type=float, default=PLAUSIBLE_SPEED_MPS,
                   help=f"|v_c| component beyond this (m/s) is out of range, as link.max_speed_mps (default: "
                        f"{PLAUSIBLE_SPEED_MPS:g})")
    m.add_argument("--max-rate", type=float, default=PLAUSIBLE_RATE_RADPS,
                   help=f"|omega| component beyond this (rad/s) is out of range, as link.max_rate_radps (default: "
                        f"{PLAUSIBLE_RATE_RADPS:g})")
    args = parser.parse_args(argv)
    if args.command == "monitor":
        return _monitor(args.url, args.baud, args.count, args.timeout_s, args.quiet, (args.max_speed, args.max_rate))
    return _serve_pty_pair(args.link_a, args.link_b, args.fifo)


def _monitor(url: str, baudrate: int, count: int, timeout_s: float, quiet: bool,
             max_abs: tuple[float, float]) -> int:
    """Exit 0 when samples arrived and no frame was rejected, 1 otherwise (the counters say why). A partial frame
    before the first good one (the monitor joined a stream mid-frame) is reported, not held against the sender."""
    reader = SerialReader(url, baudrate=baudrate, max_abs=max_abs).start()
    got, first_ns, joined_mid_frame = 0, None, 0
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        while not stop.is_set() and (count <= 0 or got < count):
            item = reader.channel.get(timeout=timeout_s)
            if item is None:
                break
            sample, received = item
            got += 1
            if first_ns is None:
                first_ns = received - sample.sample_time_ns
                joined_mid_frame = reader.decoder.framing_errors
            if not quiet:
                v, w = sample.v_c, sample.omega
                lag = received - sample.sample_time_ns - first_ns
                print(f"seq {sample.seq} t {sample.sample_time_ns} ns (arrival {lag:+d} ns against the first) "
                      f"v_c {v[0]:+.6f} {v[1]:+.6f} {v[2]:+.6f} m/s omega {w[0]:+.6f} {w[1]:+.6f} {w[2]:+.6f} rad/s",
                      flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        reader.stop()
    counters = reader.decoder.counters()
    rejected = sum(counters[k] for k in ("crc_errors", "framing_errors", "non_finite", "out_of_range", "duplicates",
                                         "reordered")) - joined_mid_frame
    print(json.dumps({"url": url, "samples": got, **counters, "joined_mid_frame": joined_mid_frame,
                      **({"port_error": reader.last_error} if reader.last_error else {})}), flush=True)
    return 0 if got and not rejected else 1


def _serve_pty_pair(link_a: str | None, link_b: str | None, fifo: int | None = None) -> int:
    pair = PtyPair(link_a, link_b, fifo_priority=fifo)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    print(json.dumps({"a": pair.url_a, "b": pair.url_b, "pid": os.getpid()}), flush=True)
    stop.wait()
    pair.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
