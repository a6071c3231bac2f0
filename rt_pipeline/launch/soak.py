"""``rtp soak``: the real-time pipeline under seeded random faults of every kind, then the books are checked.

The set's camera twist is swung about zero (``soak_config``) so the marker stays in view for any duration.

Injected, all from one seed:

* serial: a ``faulty://`` line on the PUMA's sending end (``link.inject``): bit flips, truncated frames, stray
  delimiters, garbage, drops, duplicates, reordering, NaN and out-of-range values, about 5 % of the frames;
* inputs (``faults.schedule``): every few seconds one of a velocity dropout (the source goes stale), dropped,
  black or resized frames, the marker out of view, for 0.2-0.6 s;
* processes: a robot or the camera stopped (SIGSTOP) for 0.1-0.2 s and continued (a stall below the hang
  timeout, so the run goes on).

Checked at the end: every message the launcher took from the bus is in the recording, per stream; the
workstation's books (frames, estimates, velocities) match the recording; every injected fault was counted;
each process's memory (RSS, sampled every second) stayed flat over the second half; and the robots' 1 kHz loops
missed fewer than 1 in 1000 periods outside the stall windows.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np

from rt_pipeline.experiment.config import ExperimentConfig
from rt_pipeline.faults.workstation import MODULE as FAULTY_WORKSTATION
from rt_pipeline.io.recorder import FRAME_TOPIC, read_recording
from rt_pipeline.launch.devices import DEVICE_ORDER
from rt_pipeline.launch.realtime import run_realtime
from rt_pipeline.wire.fault_schedule import FAULT_KINDS
from rt_pipeline.wire.messages import ProcessState

SERIAL_RATES = {"bitflip": 0.01, "truncate": 0.005, "stray": 0.005, "garbage": 0.005, "drop": 0.005,
                "duplicate": 0.005, "reorder": 0.005, "nan": 0.005, "range": 0.005}
STALLED = ("puma", "two_link", "camera")
MEMORY_GROWTH_MB_PER_MIN = 5.0


def fault_schedule(duration_s: float, rng: np.random.Generator) -> str:
    """One input fault every 4-8 s from t = 2 s, each 0.2-0.6 s long, kinds in turn from a shuffled order."""
    entries, t, k = [], 2.0, 0
    kinds = list(rng.permutation(FAULT_KINDS))
    while t < duration_s - 1.0:
        length = float(rng.uniform(0.2, 0.6))
        entries.append(f"{kinds[k % len(kinds)]} {t:.3f} {t + length:.3f}")
        k += 1
        t += length + float(rng.uniform(4.0, 8.0))
    return "; ".join(entries)


def long_run_config(cfg: ExperimentConfig, duration_s: float) -> ExperimentConfig:
    """The set's config for a run longer than the set: the camera's twist swung about zero (amplitude = the
    set's nominal, period 12 s) so the camera and the target stay in each other's view however long the run.
    Around each reversal of the camera's velocity the depth is unobservable and the estimate drifts, so a long
    run's RMS is no match for the set's thesis table (with a moving target, the camera's y velocity alone makes
    the depth observable); real time and lockstep of one long run remain comparable.
    An lmi estimator becomes the thesis's (the set's printed K and Y): a twist about zero has no nominal parallax
    to design gains for."""
    cm = cfg.camera_motion
    swing = dataclasses.replace(
        cm, linear_mps=(0.0, 0.0, 0.0), angular_radps=(0.0, 0.0, 0.0), period_s=12.0,
        figure_linear_range_mps=(), figure_angular_range_radps=(),  # no longer the thesis figure's motion
        linear_amplitude_mps=tuple(abs(n) + a for n, a in zip(cm.linear_mps, cm.linear_amplitude_mps, strict=True)),
        angular_amplitude_radps=tuple(abs(n) + a for n, a in zip(cm.angular_radps, cm.angular_amplitude_radps,
                                                                  strict=True)))
    observer = cfg.observer
    if observer.estimator == "lmi" and cfg.thesis is not None:
        observer = dataclasses.replace(observer, estimator="thesis")
    return dataclasses.replace(cfg, experiment=dataclasses.replace(cfg.experiment, duration_s=duration_s),
                               camera_motion=swing, observer=observer)


def soak_config(cfg: ExperimentConfig, duration_s: float, seed: int) -> ExperimentConfig:
    """``long_run_config`` with every fault on, from the seed."""
    rng = np.random.default_rng(seed)
    inject = f"seed={seed}&" + "&".join(f"{k}={v}" for k, v in SERIAL_RATES.items())
    cfg = long_run_config(cfg, duration_s)
    return dataclasses.replace(
        cfg,
        link=dataclasses.replace(cfg.link, inject=inject),
        faults=dataclasses.replace(cfg.faults, schedule=fault_schedule(duration_s, rng)),
        realtime=dataclasses.replace(cfg.realtime, on_process_fault="continue"))


def _modules(cfg: ExperimentConfig) -> dict[str, str]:
    """The module each process of the soak's run is started as (the workstation with its input faults)."""
    devices = {d: getattr(cfg.devices, d) for d in DEVICE_ORDER if getattr(cfg.devices, d) != "external"}
    return devices | {"workstation": FAULTY_WORKSTATION}


def _pids(run_dir: Path, modules: dict[str, str]) -> dict[str, int]:
    out = {}
    for name, module in modules.items():
        found = subprocess.run(["pgrep", "-f", f"{module} --config {run_dir}"], capture_output=True,
                               text=True).stdout.split()
        if found:
            out[name] = int(found[0])
    return out


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


class _Driver(threading.Thread):
    """Samples every process's memory each second and stalls a device now and then (SIGSTOP, then SIGCONT)."""

    def __init__(self, run_dir: Path, duration_s: float, seed: int, modules: dict[str, str]) -> None:
        super().__init__(daemon=True, name="soak-driver")
        self.run_dir, self.duration_s, self.modules = run_dir, duration_s, modules
        self.rng = np.random.default_rng(seed + 1)
        self.memory: dict[str, list[tuple[float, float]]] = {}
        self.stalls: list[dict] = []
        self.stop = threading.Event()
        self.t0_ns: int | None = None  # set by the probe on the first running health
        self.pids: dict[str, int] = {}

    def run(self) -> None:
        next_stall: float | None = None  # the first stall comes 3-6 s after the run has started
        while not self.stop.is_set():
            if len(self.pids) < len(self.modules):
                self.pids = _pids(self.run_dir, self.modules)
            if self.t0_ns is not None and next_stall is None:
                next_stall = time.monotonic() + float(self.rng.uniform(3.0, 6.0))
            now = time.monotonic()
            for name, pid in [*self.pids.items(), ("launcher", os.getpid())]:
                rss = _rss_mb(pid)
                if rss is not None:
                    self.memory.setdefault(name, []).append((now, rss))
            if next_stall is not None and now >= next_stall:
                elapsed = (time.monotonic_ns() - self.t0_ns) / 1e9
                if elapsed < self.duration_s - 1.0:
                    self._stall(str(self.rng.choice(STALLED)), float(self.rng.uniform(0.1, 0.2)))
                next_stall = time.monotonic() + float(self.rng.uniform(5.0, 9.0))
            self.stop.wait(0.2 if self.t0_ns is not None else 0.05)

    def _stall(self, name: str, length_s: float) -> None:
        pid = self.pids.get(name)
        if pid is None:
            return
        start = time.monotonic_ns()
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGSTOP)
            time.sleep(length_s)
            os.kill(pid, signal.SIGCONT)
        self.stalls.append({"process": name, "start_ns": start, "end_ns": time.monotonic_ns()})

    def release(self) -> None:
        self.stop.set()
        for pid in self.pids.values():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGCONT)


def run_soak(cfg: ExperimentConfig, duration_s: float, out_dir: Path, seed: int = 0, status: bool = True) -> dict:
    cfg = soak_config(cfg, duration_s, seed)
    recording = out_dir / f"{cfg.experiment.id}_soak_seed{seed}.mcap"
    run_dir = recording.with_suffix("")
    driver = _Driver(run_dir, duration_s, seed, _modules(cfg))

    def attach(bus, _hub: str) -> None:
        def on_health(sample) -> None:
            # the camera's first RUNNING health (state byte after the 14-byte header): t = 0 of the run
            if driver.t0_ns is None and sample.payload.to_bytes()[14:15] == bytes([ProcessState.RUNNING]):
                driver.t0_ns = time.monotonic_ns()

        driver.health_sub = bus.session.declare_subscriber("rtp/camera/health", on_health)
        driver.start()

    try:
        result = run_realtime(cfg, seed=seed, recording=recording, status=status, on_bus=attach)
    finally:
        driver.release()
        driver.join(timeout=5)
    rec = read_recording(recording, skip=(FRAME_TOPIC,))  # the books need the frames' count, not their pixels
    return _check(cfg, rec, result, driver)


def _check(cfg: ExperimentConfig, rec, result: dict, driver: _Driver) -> dict:
    checks: dict[str, dict] = {}
    recorded = result.get("recorded_counts", {})
    in_file = {k: len(v) for k, v in rec.topics.items()}
    missing = {k: n - in_file.get(k, 0) for k, n in recorded.items() if n != in_file.get(k, 0)}
    checks["every_message_taken_is_recorded"] = {"ok": not missing and rec.complete, "streams": len(recorded),
                                                "messages": sum(recorded.values()), "missing": missing}
    ws = result.get("process_stats", {}).get("workstation", {})
    wc = ws.get("counters", {})
    estimates = in_file.get("rtp/observer/estimate", 0)
    republished = in_file.get("rtp/workstation/velocity", 0)
    decoder = wc.get("decoder", {})
    dropped = wc.get("injected", {}).get("velocity_dropout", 0)  # decoded, then withheld by the schedule
    checks["workstation_books_match_the_recording"] = {
        "ok": wc.get("estimates") == estimates == wc.get("frames") and wc.get("velocities") == republished
        == decoder.get("frames_ok", 0) - dropped,
        "velocity_dropout": dropped,
        "frames": wc.get("frames"), "estimates": wc.get("estimates"), "estimates_recorded": estimates,
        "velocities": wc.get("velocities"), "velocities_recorded": republished,
        "decoded": decoder.get("frames_ok")}
    serial_errors = {k: decoder.get(k, 0) for k in ("crc_errors", "framing_errors", "sequence_gaps", "duplicates",
                                                    "reordered", "non_finite", "out_of_range")}
    injected = wc.get("injected", {})
    sent = in_file.get("rtp/puma/velocity", 0)
    checks["faults_were_injected_and_counted"] = {
        "ok": sum(serial_errors.values()) > 0 and (not injected or wc.get("lost", 0) + wc.get("stale_frames", 0) > 0)
        and decoder.get("frames_ok", 0) < sent,
        "velocity_frames_sent": sent, "serial_counters": serial_errors, "input_faults_injected": injected,
        "frames_lost": wc.get("lost"), "stale_frames": wc.get("stale_frames"), "restarts": wc.get("restarts"),
        "stalls": [{"process": s["process"], "length_s": (s["end_ns"] - s["start_ns"]) / 1e9} for s in driver.stalls],
        "process_faults": result.get("faults", [])}
    checks["memory_stayed_flat"] = _memory(driver.memory)
    checks["loops_within_goals_outside_stalls"] = _loops(rec, driver.stalls)
    return {"experiment": cfg.experiment.id, "duration_s": cfg.experiment.duration_s, "recording": str(rec.path),
            "link_inject": cfg.link.inject, "schedule": cfg.faults.schedule, "checks": checks,
            "ok": all(c["ok"] for c in checks.values())}


def _memory(samples: dict[str, list[tuple[float, float]]]) -> dict:
    out = {"ok": True, "processes": {}}
    for name, rows in samples.items():
        if len(rows) < 6:
            continue
        t = np.array([r[0] for r in rows])
        mb = np.array([r[1] for r in rows])
        half = t >= t[0] + 0.5 * (t[-1] - t[0])
        slope = float(np.polyfit(t[half] - t[half][0], mb[half], 1)[0] * 60.0) if half.sum() >= 3 else 0.0
        flat = slope < MEMORY_GROWTH_MB_PER_MIN
        out["processes"][name] = {"start_mb": float(mb[0]), "end_mb": float(mb[-1]), "max_mb": float(mb.max()),
                                  "second_half_slope_mb_per_min": slope, "flat": flat,
                                  "every_5_s_mb": [round(float(v), 1) for v in mb[::25]]}
        out["ok"] = out["ok"] and flat
    return out


def _loops(rec, stalls: list[dict]) -> dict:
    """Missed periods of each robot loop from its health stream, outside the stall windows (0.1 s before to
    0.5 s after each, any process: a stalled camera or robot also loads the others)."""
    windows = [(s["start_ns"] - 100_000_000, s["end_ns"] + 500_000_000) for s in stalls]
    out = {"ok": True}
    for name in ("puma", "two_link"):
        rows = [h for h in rec.topics.get(f"rtp/{name}/health", []) if h.get("state") == 2]
        ticks = missed = excluded = 0
        for a, b in itertools.pairwise(rows):
            dt, dm = b["ticks"] - a["ticks"], b["missed"] - a["missed"]
            if any(lo <= b["sample_time_ns"] and a["sample_time_ns"] <= hi for lo, hi in windows):
                excluded += dt + dm
                continue
            ticks += dt
            missed += dm
        per_1000 = 1000.0 * missed / max(1, ticks + missed)
        out[name] = {"periods": ticks + missed, "missed": missed, "missed_per_1000": per_1000,
                     "periods_in_stall_windows": excluded}
        out["ok"] = out["ok"] and per_1000 < 1.0
    return out
