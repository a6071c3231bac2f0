#!/usr/bin/env python3
"""Send camera velocities to the workstation over a serial line, as a robot PC does (docs/WIRE.md).

A standalone example to adapt for a lab's robot PC: the Python standard library and pyserial only, nothing of
this project. Each sample is one 68-byte frame of docs/WIRE.md, *Serial velocity frame*:

    0x00 COBS( version | seq | sample_time_ns | v_c | omega | crc32 ) 0x00

sent at a fixed rate (30 Hz by default) on absolute deadlines, each stamped with this machine's own monotonic
clock (``time.monotonic_ns()``): with ``link.sample_clock = "arrival"`` (the default) the workstation places the
stamps on its own clock, so no clock synchronisation is needed (docs/WIRE.md, *Time base*).

Where the twists come from: a constant one (``--twist vx vy vz wx wy wz``), or a CSV file with the columns
t_s, vx, vy, vz, wx, wy, wz (``--csv``; linear interpolation between rows, held beyond the first and last).
A real robot PC computes each twist from its encoders instead: replace ``TwistSource``.

    python examples/velocity_sender.py --port /dev/ttyUSB0 --twist 0.01 0 0 0 0 0.05 --duration-s 10
    python examples/velocity_sender.py --port /dev/pts/5 --csv twists.csv

Ctrl-C or SIGTERM ends it cleanly (the frame under way is finished, the port closed).
"""

from __future__ import annotations

import argparse
import bisect
import csv
import signal
import struct
import sys
import time
import zlib

import serial  # pyserial

# -- the frame (docs/WIRE.md, Serial velocity frame) -------------------------------------------------------------
VERSION = 1
#: version u8 | seq u32 | sample_time_ns i64 | v_c 3 x f64 | omega 3 x f64, little-endian, no padding: 61 bytes
BODY = struct.Struct("<BIq3d3d")
CRC = struct.Struct("<I")  # CRC-32 (IEEE 802.3, as zlib.crc32) of the 61 bytes before it, little-endian
DELIMITER = b"\x00"
SEQ_MODULUS = 1 << 32  # seq wraps at 2^32


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: each group ending at a 0x00 (or at the end) becomes a code byte, its
    length + 1, then its bytes without the 0x00; a group of 254 non-zero bytes takes code 0xFF and no 0x00."""
    out = bytearray()
    group = bytearray()
    for byte in data:
        if byte == 0:
            out.append(len(group) + 1)
            out += group
            group.clear()
        else:
            group.append(byte)
            if len(group) == 254:
                out.append(0xFF)
                out += group
                group.clear()
    out.append(len(group) + 1)
    out += group
    return bytes(out)


def encode_frame(seq: int, t_ns: int, v_c: tuple[float, float, float],
                 omega: tuple[float, float, float]) -> bytes:
    """One frame: seq (wrapped at 2^32), sample time t_ns (this machine's clock, ns), v_c (m/s) and omega
    (rad/s), the camera's velocity relative to the world in the camera frame."""
    body = BODY.pack(VERSION, seq % SEQ_MODULUS, t_ns, *v_c, *omega)
    return DELIMITER + cobs_encode(body + CRC.pack(zlib.crc32(body))) + DELIMITER


# -- where the twists come from ----------------------------------------------------------------------------------
Twist = tuple[tuple[float, float, float], tuple[float, float, float]]


class TwistSource:
    """``twist(t_s) -> (v_c, omega)`` at t_s seconds after the start; ``end_s``: when it runs out (None: never)."""

    def __init__(self, times_s: list[float], rows: list[tuple[float, ...]], end_s: float | None) -> None:
        self.times_s = times_s
        self.rows = rows
        self.end_s = end_s

    @classmethod
    def constant(cls, values: list[float]) -> TwistSource:
        return cls([0.0], [tuple(values)], None)

    @classmethod
    def from_csv(cls, path: str) -> TwistSource:
        """Rows t_s, vx, vy, vz, wx, wy, wz (a header line naming them is skipped), t_s increasing."""
        times, rows = [], []
        with open(path, newline="") as f:
            for line, record in enumerate(csv.reader(f), start=1):
                if not record or record[0].strip().startswith("#"):
                    continue
                try:
                    values = [float(x) for x in record]
                except ValueError:
                    if line == 1:
                        continue  # the header
                    raise SystemExit(f"{path}:{line}: not 7 numbers: {record}") from None
                if len(values) != 7:
                    raise SystemExit(f"{path}:{line}: expected t_s, vx, vy, vz, wx, wy, wz, got {len(values)} values")
                if times and values[0] <= times[-1]:
                    raise SystemExit(f"{path}:{line}: t_s must increase")
                times.append(values[0])
                rows.append(tuple(values[1:]))
        if not rows:
            raise SystemExit(f"{path}: no rows")
        return cls(times, rows, times[-1])

    def twist(self, t_s: float) -> Twist:
        times, rows = self.times_s, self.rows
        i = bisect.bisect_right(times, t_s) - 1
        if i < 0:
            values = rows[0]
        elif i >= len(rows) - 1:
            values = rows[-1]
        else:
            a, b, f = rows[i], rows[i + 1], (t_s - times[i]) / (times[i + 1] - times[i])
            values = tuple(x + (y - x) * f for x, y in zip(a, b, strict=True))
        return (values[0], values[1], values[2]), (values[3], values[4], values[5])


# -- the loop ----------------------------------------------------------------------------------------------------
class Stop:
    """Set by Ctrl-C (SIGINT) or SIGTERM; the loop checks it at least once a period."""

    def __init__(self) -> None:
        self.requested = False
        signal.signal(signal.SIGINT, self._set)
        signal.signal(signal.SIGTERM, self._set)

    def _set(self, *_: object) -> None:
        self.requested = True


def send(port, source: TwistSource, rate_hz: float, count: int | None, duration_s: float | None,
         stop: Stop) -> dict[str, int]:
    """Send frames on absolute deadlines start + k x period until count, duration, the source's end or a stop.

    A deadline missed by whole periods (the machine was busy) is skipped, not sent late as a burst; seq still
    goes up by one per frame sent, so the receiver sees no gap."""
    period_ns = round(1e9 / rate_hz)
    end_s = duration_s if duration_s is not None else source.end_s
    start_ns = time.monotonic_ns()
    sent = skipped = write_timeouts = 0
    k = 0  # deadline index
    while not stop.requested and (count is None or sent < count):
        deadline_ns = start_ns + k * period_ns
        t_s = k * period_ns / 1e9  # the twist's time, from the start
        if end_s is not None and t_s > end_s + 1e-9:
            break
        now = time.monotonic_ns()
        while now < deadline_ns and not stop.requested:
            time.sleep(min(deadline_ns - now, 50_000_000) / 1e9)
            now = time.monotonic_ns()
        if stop.requested:
            break
        v_c, omega = source.twist(t_s)
        stamp_ns = time.monotonic_ns()  # a robot PC: the time of the encoder sample the twist comes from
        try:
            port.write(encode_frame(sent, stamp_ns, v_c, omega))
        except serial.SerialTimeoutException:
            write_timeouts += 1  # nobody reads the other end: the line is full; go on
        sent += 1
        behind = (time.monotonic_ns() - deadline_ns) // period_ns  # whole periods already past
        skipped += behind
        k += 1 + behind
    return {"sent": sent, "skipped_deadlines": skipped, "write_timeouts": write_timeouts}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Send camera velocities as the serial frames of docs/WIRE.md (8N1, 30 Hz, COBS + CRC-32).",
        epilog="Without --count, --duration-s or --csv it sends until Ctrl-C or SIGTERM.")
    parser.add_argument("--port", required=True, metavar="URL",
                        help="pyserial port or URL: /dev/ttyUSB0, /dev/pts/N (a pty end), socket://host:port, ...")
    parser.add_argument("--baud", type=int, default=115200, help="baud rate, 8N1 (default 115200: link.baudrate)")
    parser.add_argument("--rate-hz", type=float, default=30.0, help="frames per second (default 30)")
    ends = parser.add_mutually_exclusive_group()
    ends.add_argument("--count", type=int, default=None, help="send this many frames, then exit")
    ends.add_argument("--duration-s", type=float, default=None, help="send for this many seconds, then exit")
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--twist", type=float, nargs=6, metavar=("VX", "VY", "VZ", "WX", "WY", "WZ"),
                        default=[0.0] * 6, help="a constant twist: v_c in m/s, omega in rad/s (default all 0)")
    source.add_argument("--csv", default=None, metavar="FILE",
                        help="twists over time: columns t_s, vx, vy, vz, wx, wy, wz (interpolated; ends at the "
                             "last row unless --count or --duration-s says otherwise)")
    args = parser.parse_args(argv)
    if args.rate_hz <= 0 or (args.count is not None and args.count < 0) or (
            args.duration_s is not None and args.duration_s < 0):
        parser.error("--rate-hz must be positive, --count and --duration-s not negative")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    source = TwistSource.from_csv(args.csv) if args.csv else TwistSource.constant(args.twist)
    if args.count is not None:
        source.end_s = None  # --count decides the end, not the CSV's last row
    stop = Stop()
    try:
        port = serial.serial_for_url(args.port, baudrate=args.baud, bytesize=8, parity="N", stopbits=1,
                                     timeout=0.05, write_timeout=1.0)
    except (serial.SerialException, OSError, ValueError) as exc:
        print(f"velocity_sender: cannot open {args.port!r}: {exc}", file=sys.stderr)
        return 2
    try:
        books = send(port, source, args.rate_hz, args.count, args.duration_s, stop)
        if not stop.requested:
            port.flush()  # until the last frame has left the line
    finally:
        port.close()
    print("velocity_sender: " + ", ".join(f"{k} {v}" for k, v in books.items()), file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
