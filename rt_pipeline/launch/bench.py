"""``rtp bench``: the real-time pipeline's latency per stage, each beside a bare baseline measured in the same run.

One run of the full pipeline (four processes, the serial pseudo-terminal, the zenoh hub, the recorder) and, at
the same time and under the same load, side measurements:

* a side publisher process sends, interleaved at 100 Hz (velocity and frame every third tick), the pipeline's
  message types through our ``Bus`` path (per-stream QoS, encoded messages, FIFO subscriber read by a thread, as
  the workstation reads) and the same payload sizes through a bare zenoh put / callback subscriber, on an open
  side bus of its own (one peer link, as the open run's processes mesh);
* the same bare puts through a secured side bus: a router process with user/password authentication and an
  access-control list between two authenticated clients, as a secured run's messages cross the launcher's
  router (``security``: what the secured bus adds on the end-to-end path);
* a bare pseudo-terminal: a writer process on a raw pty, a blocking ``os.read`` at the other end (the serial
  baseline);
* a second serial link in the pacing the pipeline does not use (paced at the configured baud or unpaced), a
  pty relay as the launcher runs it, a sender process and a ``SerialReader``;
* probes on the pipeline's own streams (``rtp/puma/velocity``, ``rtp/*/state``): sample time -> arrival in the
  launcher.

The side buses' receivers, the bare pty's reader and the second link run in a process of their own
(``side_receivers``), so that the launcher's CPU (``cpu``: CPU seconds per second of the measured run, per
process of the pipeline) is the pipeline's, not the bench's.

Stages inside the pipeline come from the processes themselves: the frames' timestamps (exposure, received,
track done, estimate published, all recorded in the estimates), the workstation's serial receive times and
compute times, and each device's loop statistics (wake-up lateness and compute, printed when its loop ends).
Every time is CLOCK_MONOTONIC of this one machine, so differences across processes need no alignment; a device
on another host (``rtp node``) stamps on the run's time base by its node's clock-offset estimate, and the
result says which clock each figure uses (``clock``, ``alignment``). All latencies are in microseconds:
{n, p50, p90, p99, p999, max}.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import subprocess
import sys
import textwrap
import threading
import time
import tty
from collections.abc import Sequence
from pathlib import Path
from typing import ClassVar

import numpy as np
import zenoh
from rich.console import Console
from rich.table import Table

from rt_pipeline.errors import DesignError, LaunchError, WireError
from rt_pipeline.experiment.config import ExperimentConfig
from rt_pipeline.io.bus import Bus, BusConfig, free_tcp_port
from rt_pipeline.io.recorder import read_recording
from rt_pipeline.io.security import Role, random_passwords, write_configs
from rt_pipeline.io.serial_link import PtyPair, SerialReader
from rt_pipeline.launch.realtime import run_realtime
from rt_pipeline.rt.loop_probe import read_probe, run_probe_process
from rt_pipeline.rt.zenoh_config import session_config
from rt_pipeline.wire.messages import CameraVelocity, FrameHeader, RobotState, peek_header
from rt_pipeline.wire.qos import session_settings
from rt_pipeline.wire.velocity_frame import FRAME_SIZE, wire_time_ns

ENCODED_FRAME_BYTES = FRAME_SIZE  # both delimiters and the COBS overhead byte: 68
SIDE_RATE_HZ = 100.0

#: goals of the issue (us); checked against the figures in ``goals`` of the result
GOALS = {
    "end_to_end_p50": 6000.0, "end_to_end_p99": 20000.0, "end_to_end_over_compute_p50": 1.3,
    "serial_unpaced_p99_over_bare": 2.0, "serial_paced_over_wire_p50": 500.0, "zenoh_ratio_p50": 1.5,
    "loop_lateness_p99_over_probe": 1.5, "loop_missed_per_1000": 1.0, "cpu_total_cores": 0.6,
    "security_cost": 0.05,
}


def percentiles(values_us: Sequence[float] | np.ndarray) -> dict[str, float]:
    """{n, p50, p90, p99, p999, max} of raw samples (exact percentiles)."""
    a = np.asarray(values_us, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"n": 0, "p50": float("nan"), "p90": float("nan"), "p99": float("nan"), "p999": float("nan"),
                "max": float("nan")}
    p = np.percentile(a, [50, 90, 99, 99.9])
    return {"n": int(a.size), "p50": float(p[0]), "p90": float(p[1]), "p99": float(p[2]), "p999": float(p[3]),
            "max": float(a.max())}


# -- side measurements ---------------------------------------------------------------------------------------
def _stamp_sink(sink: list, head: int):
    """A zenoh callback that only hands (arrival time, first ``head`` bytes) on: no work in zenoh's thread."""

    def on_sample(sample) -> None:
        sink.append((time.monotonic_ns(), sample.payload.to_bytes()[:head]))

    return on_sample


def _stamp_ages_us(stamped: list[tuple[int, bytes]]) -> list[float]:
    """Arrival less the 8-byte little-endian send stamp, in us, of what a ``_stamp_sink`` took."""
    return [(t - int.from_bytes(stamp, "little")) / 1e3 for t, stamp in stamped]


def _undeclare(subscribers: list) -> None:
    for s in subscribers:
        with contextlib.suppress(Exception):  # already gone with its session is fine
            s.undeclare()


class _ZenohSide:
    """Receivers for the side publisher: ours (FIFO + reader thread) and bare (callback) per payload kind."""

    KINDS = ("velocity", "state", "frame")

    def __init__(self, bus) -> None:

        self._peek = peek_header
        self.ours: dict[str, list[float]] = {k: [] for k in self.KINDS}
        self.bare: dict[str, list[tuple[int, bytes]]] = {k: [] for k in self.KINDS}
        self._threads = []
        self._subs = []
        for kind in self.KINDS:
            sub = bus.subscribe_fifo(f"bench/ours/{kind}", 4096)
            t = threading.Thread(target=self._drain, args=(sub, self.ours[kind]), daemon=True,
                                 name=f"bench-ours-{kind}")
            t.start()
            self._threads.append(t)
            sink = self.bare[kind]
            # the callback only hands the arrival time and the 8-byte stamp on (no work in zenoh's thread)
            self._subs.append(bus.session.declare_subscriber(f"bench/bare/{kind}", _stamp_sink(sink, 8)))

    def _drain(self, sub, sink: list[float]) -> None:
        while True:
            try:
                sample = sub.recv()
            except Exception:  # the subscriber was closed
                return
            now = time.monotonic_ns()
            sink.append((now - self._peek(sample.payload.to_bytes())[2]) / 1e3)

    def bare_us(self, kind: str) -> list[float]:
        return _stamp_ages_us(self.bare[kind])

    def close(self) -> None:
        _undeclare(self._subs)


SIDE_PUBLISHER = "rt_pipeline.launch.bench"


def side_publisher(hub: str, duration_s: float, rate_hz: float = SIDE_RATE_HZ,
                   secured_hub: str | None = None, secured_file: str | None = None) -> int:
    """The side publisher process: interleaves ours and bare puts of each payload kind for ``duration_s``, on the
    open side bus at ``hub`` and, with ``secured_hub``, bare puts through the secured side bus's router as the
    client of ``secured_file``."""
    bus = Bus(BusConfig(connect=(hub,)))
    bare = zenoh.open(session_config(session_settings(connect=(hub,))))
    secured = zenoh.open(session_config(session_settings(connect=(secured_hub,)), secured_file)) \
        if secured_hub else None
    try:
        ours = {k: bus.publisher(f"bench/ours/{k}") for k in _ZenohSide.KINDS}
        raw = {k: bare.declare_publisher(f"bench/bare/{k}") for k in _ZenohSide.KINDS}
        guarded = {k: secured.declare_publisher(f"bench/secured/{k}") for k in _ZenohSide.KINDS} if secured else {}
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not all(p.matching_status.matching for p in (
                *ours.values(), *raw.values(), *guarded.values())):
            time.sleep(0.01)
        pixels = bytes(640 * 480)
        sizes = {"velocity": len(CameraVelocity(0, 0, (0.0,) * 3, (0.0,) * 3).encode()),
                 "state": len(RobotState(0, 0, (0.0,) * 6, (0.0,) * 6, (0.0,) * 3, (1.0, 0.0, 0.0, 0.0)).encode()),
                 "frame": FrameHeader.SIZE + len(pixels)}
        fillers = {k: bytes(n - 8) for k, n in sizes.items()}
        period = 1.0 / rate_hz
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < duration_s:
            k += 1
            delay = t0 + k * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            kinds = _ZenohSide.KINDS if k % 3 == 0 else ("state",)
            for kind in kinds:
                now = time.monotonic_ns()
                if kind == "velocity":
                    ours[kind].put(CameraVelocity(k, now, (0.01, 0.0, 0.0), (0.0, 0.0, 0.07)).encode())
                elif kind == "state":
                    ours[kind].put(RobotState(k, now, (0.1,) * 6, (0.0,) * 6, (0.0, 0.0, 0.8),
                                              (1.0, 0.0, 0.0, 0.0)).encode())
                else:
                    ours[kind].put(FrameHeader(k, now, 640, 480, 640, FrameHeader.GREY8, 8_000_000).encode()
                                   + pixels)
                # the two bare puts in turns, so neither always goes first
                for pub in ((raw[kind], guarded.get(kind)) if k % 2 else (guarded.get(kind), raw[kind])):
                    if pub is not None:
                        pub.put(time.monotonic_ns().to_bytes(8, "little") + fillers[kind])
        time.sleep(0.3)
        return 0
    finally:
        if secured is not None:
            secured.close()
        bare.close()
        bus.close()


#: the secured side bus's two clients: what they may put and receive through its router
SIDE_ROLES = {"bench_pub": Role(("bench/secured/**",), ()), "bench_sub": Role((), ("bench/secured/**",))}


class _SecuredSide:
    """The secured side bus: a router process (authentication, ACL) with fresh passwords, and the receiving
    client here; bare callbacks as on the open side, so the two differ only by the router's hop and checks."""

    def __init__(self, folder: Path) -> None:
        self.hub = f"tcp/127.0.0.1:{free_tcp_port()}"
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        self.files = write_configs(folder, hub=self.hub, passwords=random_passwords(SIDE_ROLES), roles=SIDE_ROLES)
        self.router = subprocess.Popen([sys.executable, "-m", "rt_pipeline.io.security", "router",
                                        str(self.files["router"])], stdout=subprocess.PIPE, text=True)
        ready = self.router.stdout.readline().strip() if self.router.stdout else ""
        if ready != "READY":
            _finish(self.router, 1.0)
            raise LaunchError(f"rtp bench: the secured side bus's router did not start (said {ready!r})")
        self.bus = Bus(BusConfig(connect=(self.hub,), zenoh_config_file=str(self.files["bench_sub"])))
        self.bare: dict[str, list[tuple[int, bytes]]] = {k: [] for k in _ZenohSide.KINDS}
        self._subs = [self.bus.session.declare_subscriber(f"bench/secured/{kind}", _stamp_sink(self.bare[kind], 8))
                      for kind in _ZenohSide.KINDS]

    def publisher_args(self) -> list[str]:
        return [self.hub, str(self.files["bench_pub"])]

    def bare_us(self, kind: str) -> list[float]:
        return _stamp_ages_us(self.bare[kind])

    def close(self) -> None:
        _undeclare(self._subs)
        self.bus.close()
        self.router.terminate()
        _finish(self.router, 5.0)


_BARE_PTY_WRITER = r"""
import os, sys, time
fd = os.open(sys.argv[1], os.O_RDWR | os.O_NOCTTY)
period, end = 1.0 / float(sys.argv[2]), time.monotonic() + float(sys.argv[3])
t0, k = time.monotonic(), 0
while time.monotonic() < end:
    k += 1
    delay = t0 + k * period - time.monotonic()
    if delay > 0:
        time.sleep(delay)
    os.write(fd, time.monotonic_ns().to_bytes(8, "little") + bytes(int(sys.argv[4]) - 8))
"""


def _finish(proc: subprocess.Popen, timeout_s: float) -> None:
    """Let a side process end on its own within ``timeout_s``, else kill it (by its PID) and reap it."""
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=timeout_s)
    if proc.poll() is None:
        proc.kill()
        proc.wait()


class _BarePty:
    """The serial baseline: a writer process on a raw pty's slave, a blocking read of the master here."""

    def __init__(self, duration_s: float, rate_hz: float = 30.0, size: int = ENCODED_FRAME_BYTES) -> None:

        self.size = size
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.samples: list[float] = []
        self._thread = threading.Thread(target=self._read, daemon=True, name="bench-bare-pty")
        self._thread.start()
        self.proc = subprocess.Popen([sys.executable, "-c", _BARE_PTY_WRITER, os.ttyname(self.slave),
                                      str(rate_hz), str(duration_s), str(size)])

    def _read(self) -> None:
        buf = b""
        while True:
            try:
                chunk = os.read(self.master, 4096)
            except OSError:
                return
            if not chunk:
                return
            now = time.monotonic_ns()
            buf += chunk
            while len(buf) >= self.size:
                self.samples.append((now - int.from_bytes(buf[:8], "little")) / 1e3)
                buf = buf[self.size:]

    def close(self) -> None:
        _finish(self.proc, 10.0)
        os.close(self.slave)
        os.close(self.master)


class _SideSerial:
    """A second velocity link (pty relay + sender process + ``SerialReader``) in the other pacing."""

    def __init__(self, run_dir: Path, duration_s: float, paced: bool, baudrate: int, rate_hz: float = 30.0) -> None:

        self.paced = paced
        self.pty = PtyPair(run_dir / "side_serial_a", run_dir / "side_serial_b")
        self.reader = SerialReader(self.pty.url_b, baudrate=baudrate).start()
        count = max(1, int(duration_s * rate_hz))
        cmd = [sys.executable, "-m", "hw_emulators.devices.serial_sender", self.pty.url_a, "--rate", str(rate_hz),
               "--count", str(count), "--baud", str(baudrate)] + (["--paced"] if paced else [])
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
        self.samples: list[float] = []

    def close(self) -> None:
        _finish(self.proc, 10.0)
        time.sleep(0.1)
        self.samples = [(recv - s.sample_time_ns) / 1e3 for s, recv in self.reader.channel.drain()]
        self.reader.stop()
        self.pty.close()


class _Probes:
    """Arrival times of the pipeline's own streams here, against each message's sample time."""

    KEYS: ClassVar[dict[str, str]] = {"velocity_age": "rtp/puma/velocity", "puma_state_age": "rtp/puma/state",
            "two_link_state_age": "rtp/two_link/state"}

    @classmethod
    def keys_for(cls, remote: tuple[str, ...]) -> dict[str, str]:
        """The probes of a run whose ``remote`` devices are on other hosts: of those, the truth stream (which
        crosses for the camera) instead of the 1 kHz state, which stays on their host (a subscriber here would
        draw it across)."""
        out = {}
        for name, key in cls.KEYS.items():
            device = name.removesuffix("_state_age")
            out.update({f"{device}_truth_age": f"rtp/{device}/truth"} if device in remote else {name: key})
        return out

    def __init__(self, bus, remote: tuple[str, ...] = ()) -> None:
        self.keys = self.keys_for(remote)
        self.raw: dict[str, list[tuple[int, bytes]]] = {k: [] for k in self.keys}
        self._subs = []
        for name, key in self.keys.items():
            sink = self.raw[name]
            self._subs.append(bus.session.declare_subscriber(key, _stamp_sink(sink, 14)))

    def ages_us(self, name: str) -> list[float]:

        out = []
        for t, head in self.raw[name]:
            with contextlib.suppress(WireError):
                out.append((t - peek_header(head)[2]) / 1e3)
        return out

    def close(self) -> None:
        _undeclare(self._subs)


# -- the run ------------------------------------------------------------------------------------------------
@dataclasses.dataclass
class BenchResult:
    report: dict
    samples: dict[str, list[float]]  # raw samples of the stages that have them (for the figure)


def _micro_timings(cfg: ExperimentConfig, repeat: int = 5) -> dict[str, list[float]]:
    """Compute times measured here, while the pipeline runs: the LMI design (Eq. 3-23) of the run's config (none
    when that design is infeasible)."""
    from rt_pipeline.experiment.gains import make_gains  # lazy: the side publisher imports this module, no solver

    design = []
    try:
        for _ in range(repeat):
            start = time.perf_counter_ns()
            make_gains(cfg, "design", find_max_beta=False)
            design.append((time.perf_counter_ns() - start) / 1e3)
    except DesignError:
        return {}
    return {"lmi_design": design}


def run_bench(cfg: ExperimentConfig, out_dir: Path, seed: int = 0, status: bool = True,
              kc: dict | None = None) -> BenchResult:
    """Run the real-time pipeline with every side measurement beside it; returns the report and raw samples.
    ``kc``: where the config's Kc came from (``study.kc.KcChoice.to_dict()``), for the run's facts. Devices of
    ``cfg.devices.remote`` run on other hosts (``rtp node``): their stages are taken on the run's time base,
    which their nodes align by their clock-offset estimates (the report's ``clock`` and ``alignment``)."""
    duration = cfg.experiment.duration_s
    side_s = duration + 4.0  # the robots' pre-rolls start before t = 0
    recording = out_dir / f"{cfg.experiment.id}_bench_seed{seed}.mcap"
    run_dir = recording.with_suffix("")
    run_dir.mkdir(parents=True, exist_ok=True)
    sides: dict = {}

    def attach(bus, _hub: str) -> None:
        sides["probes"] = _Probes(bus, cfg.devices.remote)
        # the side baselines in a process of their own, so that the launcher's CPU is the pipeline's
        sides["receivers"] = subprocess.Popen(
            [sys.executable, "-m", SIDE_PUBLISHER, "side-receivers", str(run_dir), str(side_s + 3.0),
             "paced" if not cfg.link.paced else "unpaced", str(cfg.link.baudrate)],
            stdout=subprocess.PIPE, text=True)
        ready = sides["receivers"].stdout.readline().strip() if sides["receivers"].stdout else ""
        if ready != "READY":
            raise LaunchError(f"rtp bench: the side measurements did not start (said {ready!r})")
        # the robots' loop with nothing in it, at their priority, under the same load (baselines.loop)
        sides["loop"] = run_probe_process(side_s, cfg.realtime.fifo_priority, cfg.realtime.cpu_latency_us)

    micro: dict[str, list[float]] = {}
    timer = threading.Timer(4.0, lambda: micro.update(_micro_timings(cfg)))
    try:
        timer.start()
        result = run_realtime(cfg, seed=seed, recording=recording, status=status, on_bus=attach, kc=kc)
    finally:
        timer.cancel()
        if "probes" in sides:
            sides["probes"].close()
        if "receivers" in sides:
            _finish(sides["receivers"], 30.0)
            with contextlib.suppress(OSError, ValueError):
                sides["side"] = json.loads((run_dir / SIDE_SAMPLES).read_text())
        if "loop" in sides:
            sides["loop_probe"] = read_probe(sides["loop"], 30.0)
    return _assemble(cfg, read_recording(recording), result, sides, micro, recording)


def _assemble(cfg, rec, result: dict, sides: dict, micro: dict, recording: Path) -> BenchResult:
    samples: dict[str, list[float]] = {}
    est = [e for e in rec.topics.get("rtp/observer/estimate", []) if e.get("published_ns")]
    half_exposure = cfg.camera.exposure_s * 1e9 / 2.0
    if est:
        def stage(fn) -> list[float]:
            return [fn(e) / 1e3 for e in est]

        samples["end_to_end"] = stage(lambda e: e["published_ns"] - e["sample_time_ns"] - half_exposure)
        samples["end_to_end_from_mid_exposure"] = stage(lambda e: e["published_ns"] - e["sample_time_ns"])
        samples["frame"] = stage(lambda e: e["received_ns"] - e["sample_time_ns"] - half_exposure)
        samples["track"] = stage(lambda e: e["tracked_ns"] - e["received_ns"])
        samples["publish"] = stage(lambda e: e["published_ns"] - e["tracked_ns"])
    procs = result.get("process_stats", {})
    ws = procs.get("workstation", {})
    pipeline_serial = "serial_velocity_paced" if cfg.link.paced else "serial_velocity"
    side_serial = "serial_velocity" if cfg.link.paced else "serial_velocity_paced"
    side = sides.get("side")
    if side is None:  # no baselines: no ratio could be honest
        raise LaunchError(f"rtp bench: the side measurements wrote no samples ({recording.with_suffix('')}/"
                          f"{SIDE_SAMPLES}); the run's recording is kept: {recording}")
    samples[pipeline_serial] = list(ws.get("serial_us", []))
    samples[side_serial] = side["serial"]
    samples["track_compute"] = list(ws.get("track_us", []))
    samples["observer_step"] = list(ws.get("observer_us", []))
    for kind in _ZenohSide.KINDS:
        samples[f"zenoh_{kind}"] = side["ours"][kind]
    for name in sides["probes"].keys:
        samples[name] = sides["probes"].ages_us(name)
    samples.update(micro)
    stages = {name: percentiles(v) for name, v in samples.items()}
    loops = {}
    for name, st in procs.items():
        if "lateness_us" not in st:
            continue
        stages[f"loop_lateness_{name}"] = st["lateness_us"]
        stages[f"loop_compute_{name}"] = st["compute_us"]
        # what was due: a robot's ticks; the camera's frames, whose dropped ones are its missed (rendered + dropped)
        total = st["rendered"] + st["dropped"] if "rendered" in st else st["ticks"] + st["missed"]
        loops[name] = {"period_us": st["period_us"], "ticks": st["ticks"], "missed": st["missed"],
                       "overruns": st["overruns"], "missed_per_1000": 1000.0 * st["missed"] / max(1, total),
                       "lateness_p99_us": st["lateness_us"]["p99"]}
        if "render_us" in st:
            stages["render"] = st["render_us"]
    kinds = _ZenohSide.KINDS
    for kind in kinds:
        samples[f"zenoh_secured_{kind}"] = side["secured"][kind]
        stages[f"zenoh_secured_{kind}"] = percentiles(samples[f"zenoh_secured_{kind}"])
    baselines = {f"zenoh_{kind}": percentiles(side["bare"][kind]) for kind in kinds}
    for kind in kinds:
        baselines[f"zenoh_secured_{kind}"] = baselines[f"zenoh_{kind}"]
    baselines["pty"] = percentiles(side["pty"])
    wire_us = wire_time_ns(ENCODED_FRAME_BYTES, cfg.link.baudrate) / 1e3
    ratios = {f"zenoh_{k}": _ratio(stages[f"zenoh_{k}"], baselines[f"zenoh_{k}"]) for k in kinds}
    ratios |= {f"zenoh_secured_{k}": _ratio(stages[f"zenoh_secured_{k}"], baselines[f"zenoh_{k}"])
               for k in kinds}
    ratios["serial_velocity"] = _ratio(stages["serial_velocity"], baselines["pty"])
    ratios["serial_velocity_p99"] = _ratio(stages["serial_velocity"], baselines["pty"], "p99")
    probe = sides.get("loop_probe", {})
    if probe:
        baselines["loop"] = probe["lateness_us"] | {"missed_per_1000": probe["missed_per_1000"]}
    for name in ("puma", "two_link"):
        if f"loop_lateness_{name}" in stages and "loop" in baselines:
            ratios[f"loop_lateness_{name}"] = _ratio(stages[f"loop_lateness_{name}"], baselines["loop"], "p99")
    # the frame's own work, the baseline of end to end: render + track + observer, p50 each
    parts = [stages[k] for k in ("render", "track_compute", "observer_step") if k in stages]
    baselines["end_to_end"] = {"n": min((st["n"] for st in parts), default=0),
                               "p50": sum(st["p50"] for st in parts), "of": "render + track_compute + observer_step"}
    ratios["end_to_end"] = _ratio(stages["end_to_end"], baselines["end_to_end"]) if "end_to_end" in stages \
        else float("nan")
    report = {
        "experiment": cfg.experiment.id, "duration_s": cfg.experiment.duration_s, "recording": str(recording),
        "clock": _clock_text(cfg.devices.remote, result.get("clocks", {})),
        "alignment": {name: result.get("clocks", {}).get(name) for name in cfg.devices.remote},
        "elsewhere": {name: "on another host: its loop's figures are in its node's log there"
                      for name in cfg.devices.remote},
        "cpus": os.cpu_count(), "stages": stages, "baselines": baselines, "ratios": ratios, "loops": loops,
        "serial": {"pipeline_link": "paced" if cfg.link.paced else "unpaced", "baud": cfg.link.baudrate,
                   "wire_time_us": wire_us,
                   "paced_p50_minus_wire_us": stages["serial_velocity_paced"]["p50"] - wire_us},
        "counters": result.get("counters", {}),
        "cpu": result.get("cpu", {}),
        "security": _security_cost(cfg, stages, baselines),
    }
    report["goals"] = _goals(report)
    return BenchResult(report, samples)


def _clock_text(remote: tuple[str, ...], clocks: dict) -> str:
    """How the stages' times were aligned: one machine's clock, or the nodes' offset estimates."""
    if not remote:
        return "CLOCK_MONOTONIC of this machine for every process (no alignment needed)"
    parts = []
    for name in remote:
        c = clocks.get(name)
        parts.append(f"{name} {c['offset_ns'] / 1e9:+.6f} s +- {c['uncertainty_ns'] / 1e3:.0f} us "
                     f"(lowest round trips of {c['pings']} pings)" if c else f"{name}: no estimate received")
    return ("CLOCK_MONOTONIC of this host; the devices on other hosts stamp on the run's time base, each host's "
            "clock shifted by its node's offset estimate (run's clock less the host's): " + "; ".join(parts))


def _security_cost(cfg: ExperimentConfig, stages: dict, baselines: dict) -> dict:
    """What the secured bus adds to the end-to-end latency: on that path two messages cross the bus (the pose
    at the exposure's end to the camera, state-sized; the frame to the workstation), each one router hop
    more than on the open bus. p50 of the secured side bus less the open one, per message, over end to end."""
    added = {kind: stages[f"zenoh_secured_{kind}"]["p50"] - baselines[f"zenoh_{kind}"]["p50"]
             for kind in ("state", "frame")}
    e2e = stages.get("end_to_end", {}).get("p50", float("nan"))
    total = added["state"] + added["frame"]
    return {"run": cfg.bus.security, "added_p50_us": added, "added_end_to_end_p50_us": total,
            "end_to_end_p50_us": e2e, "fraction_of_end_to_end": total / e2e if e2e > 0 else float("nan"),
            "path": "pose to camera (state-sized) + frame to workstation: one router hop each"}


def _ratio(ours: dict, base: dict, q: str = "p50") -> float:
    return ours[q] / base[q] if base.get("n") and base[q] > 0 else float("nan")


def _goals(r: dict) -> dict:
    s, ratios, loops = r["stages"], r["ratios"], r["loops"]
    g = GOALS
    nan = float("nan")
    out = {
        "end_to_end_p50_under_6ms": (s["end_to_end"]["p50"], g["end_to_end_p50"]),
        "end_to_end_p99_under_20ms": (s["end_to_end"]["p99"], g["end_to_end_p99"]),
        "end_to_end_p50_within_1.3x_compute": (ratios.get("end_to_end", nan), g["end_to_end_over_compute_p50"]),
        "serial_unpaced_p99_within_2x_bare_pty": (ratios["serial_velocity_p99"], g["serial_unpaced_p99_over_bare"]),
        "serial_paced_within_0.5ms_of_wire_time": (r["serial"]["paced_p50_minus_wire_us"],
                                                   g["serial_paced_over_wire_p50"]),
        "zenoh_velocity_p50_within_1.5x_bare": (ratios["zenoh_velocity"], g["zenoh_ratio_p50"]),
        "zenoh_state_p50_within_1.5x_bare": (ratios["zenoh_state"], g["zenoh_ratio_p50"]),
        "cpu_total_at_most_0.6_core": (r["cpu"].get("total", nan), g["cpu_total_cores"] + 1e-9),
        "secured_bus_under_5pct_of_end_to_end": (r["security"]["fraction_of_end_to_end"], g["security_cost"]),
    }
    if r.get("alignment"):  # devices on other hosts: this host's processes are not the pipeline's CPU
        del out["cpu_total_at_most_0.6_core"]
    for name in ("puma", "two_link"):
        if name in loops:
            out[f"loop_lateness_{name}_p99_within_1.5x_probe"] = (ratios.get(f"loop_lateness_{name}", nan),
                                                                  g["loop_lateness_p99_over_probe"])
            out[f"loop_missed_{name}_under_1_per_1000"] = (loops[name]["missed_per_1000"], g["loop_missed_per_1000"])
    return {k: {"measured": v, "goal": goal, "met": bool(v < goal)} for k, (v, goal) in out.items()}


# -- output -------------------------------------------------------------------------------------------------
def print_table(report: dict, console=None) -> None:
    console = console or Console(width=max(132, Console().width))
    table = Table(title=f"rtp bench {report['experiment']}: latency and compute (us)")
    for col in ("stage", "n", "p50", "p90", "p99", "p99.9", "max", "baseline p50", "ratio"):
        table.add_column(col, justify="left" if col == "stage" else "right", no_wrap=True)
    for name, st in report["stages"].items():
        base = report["baselines"].get(name) or (report["baselines"]["pty"] if name == "serial_velocity" else None)
        ratio = report["ratios"].get(name)
        table.add_row(name, str(st["n"]), *(_fmt(st[k]) for k in ("p50", "p90", "p99", "p999", "max")),
                      _fmt(base["p50"]) if base else "", f"{ratio:.2f}" if ratio is not None else "")
    console.print(table)
    goals = Table(title="goals")
    for col in ("goal", "measured", "target", "met"):
        goals.add_column(col, no_wrap=True)
    for name, g in report["goals"].items():
        goals.add_row(name, _fmt(g["measured"]), _fmt(g["goal"]), "yes" if g["met"] else "[bold red]no[/]")
    console.print(goals)
    sec = report.get("security")
    if sec:
        added = sec["added_p50_us"]
        console.print(f"secured bus (this run's bus.security = {sec['run']!r}): a router hop adds p50 "
                      f"{added['state']:.0f} us to a state-sized message and {added['frame']:.0f} us to a frame "
                      f"(secured side bus less the open one); on the end-to-end path "
                      f"{sec['added_end_to_end_p50_us']:.0f} us of {sec['end_to_end_p50_us']:.0f} us p50 = "
                      f"{100 * sec['fraction_of_end_to_end']:.1f} %")
    if report.get("alignment"):
        console.print(f"clock: {report['clock']}")
        console.print("not measured here: " + "; ".join(f"{k} {v}" for k, v in report["elsewhere"].items()))
    cpu = report.get("cpu", {})
    if cpu.get("per_process"):
        table = Table(title=f"CPU over the measured run ({cpu['seconds']:.1f} s): cores = CPU s per s")
        table.add_column("process")
        table.add_column("cores", justify="right")
        for name, cores in sorted(cpu["per_process"].items(), key=lambda kv: -kv[1]):
            table.add_row(name, f"{cores:.3f}")
        table.add_row("[bold]total[/]", f"[bold]{cpu['total']:.3f}[/]")
        console.print(table)


def _fmt(v: float) -> str:
    if v != v:
        return "nan"
    return f"{v:.0f}" if abs(v) >= 100 else f"{v:.2f}"


def plot(result: BenchResult, path: Path) -> Path:
    """Latency distributions: an empirical CDF per stage with raw samples, and p50 / p99 / max of all stages
    beside their baselines (log scale)."""
    import matplotlib  # lazy: a second to import, for the figure only

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after the backend is chosen

    r = result.report
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(15, 7), gridspec_kw={"width_ratios": [1, 1.2]})
    for name in ("end_to_end", "frame", "track", "serial_velocity", "serial_velocity_paced", "zenoh_velocity",
                 "zenoh_state", "zenoh_frame", "observer_step"):
        v = np.sort(np.asarray(result.samples.get(name, []), dtype=float))
        if v.size:
            ax1.plot(v, np.arange(1, v.size + 1) / v.size, label=f"{name} (n={v.size})")
    for goal, level, style in ((GOALS["end_to_end_p50"], 0.5, "--"), (GOALS["end_to_end_p99"], 0.99, ":")):
        ax1.axvline(goal, color="k", lw=0.9, ls=style,
                    label=f"goal: end_to_end p{round(level * 100)} under {goal / 1000:g} ms")
        ax1.axhline(level, color="0.6", lw=0.6, ls=style)
    ax1.set_xscale("log")
    ax1.set_xlabel("latency (us)")
    ax1.set_ylabel("fraction of samples")
    ax1.set_title("empirical CDFs")
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=8)
    rows = [(n, s) for n, s in r["stages"].items() if s["n"]] + \
        [(f"baseline {n}", s) for n, s in r["baselines"].items() if s["n"] and "p99" in s]  # distributions
    y = np.arange(len(rows))
    for i, (name, s) in enumerate(rows):
        colour = "grey" if name.startswith("baseline") else "C0"
        ax2.plot([s["p50"], s["p99"]], [i, i], color=colour, lw=5, solid_capstyle="butt")
        ax2.plot(s["max"], i, "|", color="C3", ms=10)
        if name == "end_to_end":
            ax2.plot([GOALS["end_to_end_p50"], GOALS["end_to_end_p99"]], [i, i], "kv", ms=7,
                     label="goals: end_to_end p50, p99")
    ax2.set_yticks(y, [n for n, _ in rows], fontsize=8)
    ax2.set_xscale("log")
    ax2.set_xlabel("us (bar: p50 to p99, red tick: max)")
    if ax2.get_legend_handles_labels()[0]:
        ax2.legend(fontsize=8, loc="lower right")
    missed = [name for name, g in r.get("goals", {}).items() if not g["met"]]
    met = f"goals met: {len(r.get('goals', {})) - len(missed)} of {len(r.get('goals', {}))}"
    not_met = textwrap.fill("not met: " + ", ".join(missed), 100) if missed else ""
    ax2.set_title(f"{r['experiment']}, {r['duration_s']:g} s, {r['cpus']} CPUs; {met}\n{not_met}".rstrip(),
                  fontsize=9)
    ax2.grid(True, which="both", axis="x", alpha=0.3)
    ax2.invert_yaxis()
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


#: the side measurements' samples, written by the side-receivers process into the run's folder
SIDE_SAMPLES = "side_samples.json"


def side_receivers(run_dir: Path, duration_s: float, paced: bool, baudrate: int) -> int:
    """The side measurements of ``rtp bench`` in a process of their own: the open side bus (listening) and the
    secured one (its router) with their receivers, the side publisher (started once they listen), the bare pty
    and the second velocity link in the other pacing. Says READY on stdout once the receivers are up; after
    ``duration_s`` writes every sample (us) to RUN_DIR/``SIDE_SAMPLES``."""
    side_hub = f"tcp/127.0.0.1:{free_tcp_port()}"
    side_bus = Bus(BusConfig(listen=(side_hub,)))
    zen = _ZenohSide(side_bus)
    secured = _SecuredSide(run_dir / "side_security")
    publisher = subprocess.Popen([sys.executable, "-m", SIDE_PUBLISHER, "side-publisher", side_hub,
                                  str(duration_s), *secured.publisher_args()])
    pty = _BarePty(duration_s)
    serial = _SideSerial(run_dir, duration_s, paced=paced, baudrate=baudrate)
    print("READY", flush=True)
    try:
        _finish(publisher, duration_s + 15.0)
    finally:
        for part in (pty, serial, zen, secured):
            part.close()
        side_bus.close()
    out = {"ours": zen.ours, "bare": {k: zen.bare_us(k) for k in zen.KINDS},
           "secured": {k: secured.bare_us(k) for k in zen.KINDS}, "pty": pty.samples, "serial": serial.samples}
    (run_dir / SIDE_SAMPLES).write_text(json.dumps(out))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m rt_pipeline.launch.bench side-publisher HUB SECONDS [SECURED_HUB CLIENT_FILE]``: the side
    publisher process of ``rtp bench``; ``... side-receivers RUN_DIR SECONDS paced|unpaced BAUD``: its side
    measurements (``side_receivers``)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) == 5 and args[0] == "side-receivers":
        return side_receivers(Path(args[1]), float(args[2]), args[3] == "paced", int(args[4]))
    if len(args) == 3 and args[0] == "side-publisher":
        return side_publisher(args[1], float(args[2]))
    if len(args) == 5 and args[0] == "side-publisher":
        return side_publisher(args[1], float(args[2]), secured_hub=args[3], secured_file=args[4])
    print(main.__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
