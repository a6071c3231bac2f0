"""Benchmarks of the real-time runtime and links, all on this machine's loopback.

    .venv/bin/python benchmarks/bench_links.py [--loop-seconds 60] [--json PATH]

1. 1 kHz loop wake-up lateness with the other core loaded by a busy process: plain absolute sleeps (timer slack
   1 ns), SCHED_FIFO (when permitted), SCHED_FIFO + 200 us spin.
2. Serial frame one-way latency over a raw pty pair (sender in another process), unpaced and paced at 115200.
3. zenoh one-way latency between two processes for a 64-byte message and a 640x480 grey frame: our Bus path
   (per-stream QoS, encoded messages, FIFO handler read by a thread) beside a bare put/subscribe of the same
   payload (default QoS, a Python callback), in the same run.
Latencies use CLOCK_MONOTONIC on both sides (one machine). Goals: loop p99 < 100 us and < 1/1000 missed;
serial unpaced p99 < 200 us; our zenoh p50 within 1.5x of the bare one.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import numpy as np

from rt_pipeline.io.bus import Bus, BusConfig, free_tcp_port
from rt_pipeline.io.serial_link import SerialReader
from rt_pipeline.rt.periodic import LoopOptions, PeriodicLoop, configure_current_thread
from rt_pipeline.wire.messages import peek_header
from rt_pipeline.wire.velocity_frame import FRAME_SIZE, wire_time_ns

ROOT = Path(__file__).resolve().parents[1]



def summarise(values_us: list[float] | np.ndarray) -> dict[str, float]:
    a = np.asarray(values_us, dtype=float)
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)), "p90": float(np.percentile(a, 90)),
            "p99": float(np.percentile(a, 99)), "p999": float(np.percentile(a, 99.9)), "max": float(a.max())}


# -- 1. loop lateness -------------------------------------------------------------------------------------
def loop_lateness(seconds: float, options: LoopOptions) -> dict:
    notes = configure_current_thread(options)
    loop = PeriodicLoop(options)
    lateness = np.empty(int(seconds * 1e9 / options.period_ns) + 10)
    n = 0
    end = time.monotonic_ns() + int(seconds * 1e9)

    def step(deadline: int) -> None:
        nonlocal n
        lateness[n] = (time.monotonic_ns() - deadline) / 1e3
        n += 1

    loop.run(step, lambda: time.monotonic_ns() >= end or n >= lateness.size)
    # back to normal scheduling for the rest of the benchmark
    if options.sched_fifo_priority is not None:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    out = summarise(lateness[:n])
    out.update({"missed": loop.stats.missed, "ticks": loop.stats.ticks, "notes": notes,
                "missed_per_1000": 1000.0 * loop.stats.missed / max(1, loop.stats.ticks + loop.stats.missed)})
    return out


def with_other_core_loaded(fn, *args):
    burner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.2)
        return fn(*args)
    finally:
        burner.kill()
        burner.wait()


# -- 2. serial --------------------------------------------------------------------------------------------
def serial_latency(count: int, rate_hz: float, paced: bool, fifo: int | None = 60) -> dict:
    """Sender, pty relay (as the launcher runs it) and reader in three processes, as in a run; the relay and
    reader threads at SCHED_FIFO ``fifo`` when permitted (None: normal scheduling)."""
    cmd = [sys.executable, "-m", "rt_pipeline.io.serial_link", "pty-pair"] + (["--fifo", str(fifo)] if fifo else [])
    relay = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        ends = json.loads(relay.stdout.readline())
        reader = SerialReader(ends["b"], fifo_priority=fifo).start()
        cmd = [sys.executable, "-m", "hw_emulators.devices.serial_sender", ends["a"], "--rate", str(rate_hz),
               "--count", str(count)] + (["--paced"] if paced else [])
        proc = subprocess.Popen(cmd, cwd=ROOT)
        got = []
        deadline = time.monotonic() + count / rate_hz + 15
        while len(got) < count and time.monotonic() < deadline:
            item = reader.channel.get(timeout=0.2)
            if item is not None:
                got.append(item)
        proc.wait(timeout=20)
        reader.stop()
    finally:
        relay.terminate()
        relay.wait(timeout=5)
    lat = [(recv - s.sample_time_ns) / 1e3 for s, recv in got]
    out = summarise(lat)
    out["lost"] = count - len(got)
    if paced:
        wire_us = wire_time_ns(FRAME_SIZE, 115200) / 1e3
        out["wire_time_us"] = wire_us
        out["p50_minus_wire_us"] = out["p50"] - wire_us
    return out


BARE_WRITER = r"""
import os, sys, time
fd = os.open(sys.argv[1], os.O_RDWR | os.O_NOCTTY)
for i in range(int(sys.argv[2])):
    time.sleep(1.0 / float(sys.argv[3]))
    os.write(fd, time.monotonic_ns().to_bytes(8, "little") + bytes(59))
"""


def bare_pty_latency(count: int, rate_hz: float) -> dict:
    """The bare baseline: one raw pty, a writer process on its slave, a blocking os.read on the master here."""
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    proc = subprocess.Popen([sys.executable, "-c", BARE_WRITER, path, str(count), str(rate_hz)])
    lat, buf = [], b""
    try:
        while len(lat) < count:
            buf += os.read(master, 4096)
            now = time.monotonic_ns()
            while len(buf) >= 67:
                lat.append((now - int.from_bytes(buf[:8], "little")) / 1e3)
                buf = buf[67:]
    finally:
        proc.wait(timeout=30)
        os.close(master)
        os.close(slave)
    return summarise(lat)


# -- 3. zenoh ---------------------------------------------------------------------------------------------
PUBLISHER = r"""
import sys, time, zenoh, json
sys.path.insert(0, sys.argv[1])
from rt_pipeline.io.bus import Bus, BusConfig
from rt_pipeline.wire.messages import RobotState, FrameHeader
hub, mode, size, count, rate = sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5]), float(sys.argv[6])
filler = bytes(size)
if mode == "ours":
    bus = Bus(BusConfig(connect=(hub,)))
    key = "rtp/bench/state" if size <= 64 else "rtp/bench/frame"
    pub = bus.publisher(key)
    bus.wait_matched(pub, 10.0)
    time.sleep(0.3)
    q = (0.1,) * 6
    for seq in range(count):
        time.sleep(1.0 / rate)
        t = time.monotonic_ns()
        if size <= 64:
            pub.put(RobotState(seq, t, q[:1], q[:1], (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)).encode())
        else:
            pub.put(FrameHeader(seq, t, 640, 480, 640, 0, 0).encode() + filler)
    time.sleep(0.5)
    bus.close()
else:
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    c.insert_json5("connect/endpoints", json.dumps([hub]))
    s = zenoh.open(c)
    pub = s.declare_publisher("bare/bench")
    t0 = time.monotonic()
    while not pub.matching_status.matching and time.monotonic() - t0 < 10:
        time.sleep(0.01)
    time.sleep(0.3)
    for seq in range(count):
        time.sleep(1.0 / rate)
        pub.put(time.monotonic_ns().to_bytes(8, "little") + filler[8:])
    time.sleep(0.5)
    s.close()
"""


def zenoh_latency(size: int, count: int, rate_hz: float) -> dict:
    hub = f"tcp/127.0.0.1:{free_tcp_port()}"
    results = {}
    with Bus(BusConfig(listen=(hub,))) as bus:
        # ours: FIFO handler, read by a dedicated thread (as the workstation does)
        key = "rtp/bench/state" if size <= 64 else "rtp/bench/frame"
        sub = bus.subscribe_fifo(key, capacity=count + 10)
        ours: list[float] = []

        def drain() -> None:
            while len(ours) < count:
                try:
                    sample = sub.recv()
                except Exception:
                    return
                now = time.monotonic_ns()
                ours.append((now - peek_header(sample.payload.to_bytes())[2]) / 1e3)

        reader = threading.Thread(target=drain, daemon=True)
        reader.start()
        subprocess.run([sys.executable, "-c", PUBLISHER, str(ROOT), hub, "ours", str(size), str(count), str(rate_hz)],
                       check=True, timeout=count / rate_hz + 30)
        reader.join(timeout=2)
        # bare: session.declare_subscriber with a Python callback
        bare: list[float] = []

        def on_sample(sample) -> None:
            data = sample.payload.to_bytes()
            bare.append((time.monotonic_ns() - int.from_bytes(data[:8], "little")) / 1e3)

        bare_sub = bus.session.declare_subscriber("bare/bench", on_sample)
        subprocess.run([sys.executable, "-c", PUBLISHER, str(ROOT), hub, "bare", str(size), str(count), str(rate_hz)],
                       check=True, timeout=count / rate_hz + 30)
        time.sleep(0.2)
        bare_sub.undeclare()
    results["ours"] = summarise(ours)
    results["bare"] = summarise(bare)
    results["ours"]["lost"] = count - len(ours)
    results["bare"]["lost"] = count - len(bare)
    results["ratio_p50"] = results["ours"]["p50"] / results["bare"]["p50"] if bare else float("nan")
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--loop-seconds", type=float, default=60.0)
    parser.add_argument("--json", metavar="PATH")
    args = parser.parse_args()
    report: dict = {}
    print(f"1 kHz loop, {args.loop_seconds:g} s each, other core loaded ...", flush=True)
    if args.loop_seconds > 0:
        report["loop_plain"] = with_other_core_loaded(loop_lateness, args.loop_seconds, LoopOptions())
        report["loop_fifo"] = with_other_core_loaded(
            loop_lateness, args.loop_seconds, LoopOptions(sched_fifo_priority=50))
        report["loop_fifo_spin"] = with_other_core_loaded(
            loop_lateness, args.loop_seconds, LoopOptions(sched_fifo_priority=50, spin_ns=200_000))
    print("serial over a pty pair ...", flush=True)
    report["serial_unpaced"] = serial_latency(600, 50.0, paced=False)
    report["serial_unpaced_no_fifo"] = serial_latency(600, 50.0, paced=False, fifo=None)
    report["baseline_pty"] = bare_pty_latency(600, 50.0)
    report["serial_paced_115200"] = serial_latency(300, 30.0, paced=True)
    print("zenoh between two processes ...", flush=True)
    report["zenoh_64B"] = zenoh_latency(64, 2000, 200.0)
    report["zenoh_frame_640x480"] = zenoh_latency(640 * 480 + 27, 300, 30.0)
    for name, r in report.items():
        print(f"{name:22s} " + json.dumps(r, default=str))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
