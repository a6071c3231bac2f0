"""The PUMA workstation's side of the serial velocity link (the thesis's QNX PC -> laptop cable, 30 Hz).

Opens its port by pyserial URL (a pty end made by the launcher, /dev/ttyUSB0, socket://, loop://), encodes
each sample with the shared frame codec (``rt_pipeline.wire.velocity_frame``) and writes it, optionally paced
to the baud rate so the emulated cable has the real one's latency. ``python -m hw_emulators.devices.serial_sender
URL`` sends a test pattern (tests and benchmarks).
"""

from __future__ import annotations

import argparse
import contextlib
import threading
import time
from collections.abc import Callable

import serial

from rt_pipeline.wire.messages import CameraVelocity
from rt_pipeline.wire.velocity_frame import encode, wire_time_ns

#: faulty://<url>?<faults> (rt_pipeline.faults.serial) on the sending end too: pyserial imports the handler module
#: by this package's name when such a URL is opened, so the emulators keep no code dependency on it
FAULTY_URL_HANDLERS = "rt_pipeline.faults"


class _Queue:
    """A bounded FIFO for the paced writer thread (oldest dropped and counted when full)."""

    def __init__(self, capacity: int) -> None:
        self._items: list[bytes] = []
        self._capacity = capacity
        self._cond = threading.Condition()
        self.dropped = 0

    def put(self, item: bytes) -> None:
        with self._cond:
            if len(self._items) >= self._capacity:
                self._items.pop(0)
                self.dropped += 1
            self._items.append(item)
            self._cond.notify()

    def get(self, timeout: float) -> bytes | None:
        with self._cond:
            if not self._items and not self._cond.wait_for(lambda: self._items, timeout=timeout):
                return None
            return self._items.pop(0)


class SerialSender:
    """Write velocity frames; ``send(sample)`` never blocks the caller for long.

    Unpaced (the default), ``send`` writes the 68-byte frame at once from the caller's thread: a write to a tty
    that is not full returns in microseconds, and a hand-off to another thread would cost a wake-up (tens to
    hundreds of microseconds on a busy machine). With ``paced`` a writer thread holds each frame for its wire
    time at ``baudrate`` (8N1) and never starts a frame before the previous one has left the line, so the
    receiver sees a real cable's latency and throughput; ``send`` then only enqueues.
    """

    def __init__(self, url: str, baudrate: int = 115200, paced: bool = False, capacity: int = 256,
                 port_factory: Callable[[], serial.SerialBase] | None = None) -> None:
        self.url = url
        self.baudrate = baudrate
        self.paced = paced
        self._queue = _Queue(capacity)
        self._factory = port_factory or self._open
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"serial-sender {url}", daemon=True)
        self.sent = 0
        self.write_errors = 0
        self.last_error = ""
        self._port: serial.SerialBase | None = None

    def _open(self) -> serial.SerialBase:
        if self.url.startswith("faulty://") and FAULTY_URL_HANDLERS not in serial.protocol_handler_packages:
            serial.protocol_handler_packages.append(FAULTY_URL_HANDLERS)
        try:
            return serial.serial_for_url(self.url, baudrate=self.baudrate, bytesize=8, parity="N", stopbits=1,
                                         timeout=0.05, write_timeout=1.0)
        except (OSError, ValueError) as exc:  # SerialException is an OSError
            raise serial.SerialException(f"cannot open serial port {self.url!r}: {exc}") from None

    @property
    def dropped(self) -> int:
        return self._queue.dropped

    def start(self) -> SerialSender:
        if self.paced:
            self._thread.start()
        return self

    def send(self, sample: CameraVelocity) -> None:
        frame = encode(sample)
        if self.paced:
            self._queue.put(frame)
        else:
            self._port = self._write(self._port, frame)

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self.paced:
            self._queue.put(b"")  # wake the thread
            self._thread.join(timeout)
        elif self._port is not None:
            with contextlib.suppress(Exception):
                self._port.close()
            self._port = None

    def _write(self, port: serial.SerialBase | None, frame: bytes) -> serial.SerialBase | None:
        """Write one frame, opening the port first if needed; returns the port (None after a failure)."""
        if port is None:
            try:
                port = self._factory()
            except (serial.SerialException, OSError) as exc:
                self.write_errors += 1
                self.last_error = str(exc)
                return None
        try:
            port.write(frame)
            self.sent += 1
            return port
        except (serial.SerialException, OSError) as exc:
            self.write_errors += 1
            self.last_error = str(exc)
            with contextlib.suppress(Exception):
                port.close()
            return None

    def _run(self) -> None:
        port = None
        line_free_ns = 0
        while not self._stop.is_set():
            frame = self._queue.get(timeout=0.1)
            if not frame:
                continue
            start = max(time.monotonic_ns(), line_free_ns)
            line_free_ns = start + wire_time_ns(len(frame), self.baudrate)
            remaining = line_free_ns - time.monotonic_ns()
            if remaining > 0:
                time.sleep(remaining / 1e9)  # the frame is on the wire; it arrives when its last byte does
            port = self._write(port, frame)
        if port is not None:
            with contextlib.suppress(Exception):
                port.close()


def _send_pattern(url: str, rate_hz: float, count: int, baudrate: int, paced: bool) -> int:
    """Send ``count`` frames at ``rate_hz`` (sample time = monotonic ns); used by tests and benchmarks."""
    sender = SerialSender(url, baudrate=baudrate, paced=paced).start()
    period = 1.0 / rate_hz
    t0 = time.monotonic()
    for seq in range(count):
        target = t0 + seq * period
        delay = target - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        sender.send(CameraVelocity(seq, time.monotonic_ns(), (0.01, 0.05, 0.0), (0.0, 0.0, -0.05)))
    deadline = time.monotonic() + 5.0
    while sender.sent + sender.write_errors < count and time.monotonic() < deadline:
        time.sleep(0.005)
    sender.stop()
    return 0 if sender.sent == count else 1


def main(argv: list[str] | None = None) -> int:
    """``python -m hw_emulators.devices.serial_sender URL [--rate HZ] [--count N] [--baud B] [--paced]``"""
    parser = argparse.ArgumentParser(prog="python -m hw_emulators.devices.serial_sender",
                                     description="send a test pattern of velocity frames")
    parser.add_argument("url")
    parser.add_argument("--rate", type=float, default=30.0)
    parser.add_argument("--count", type=int, default=300)
    parser.add_argument("--baud", type=int, default=115200)
    parser.add_argument("--paced", action="store_true")
    args = parser.parse_args(argv)
    return _send_pattern(args.url, args.rate, args.count, args.baud, args.paced)


if __name__ == "__main__":
    raise SystemExit(main())
