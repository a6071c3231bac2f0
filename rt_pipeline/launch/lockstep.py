"""The lockstep runtime: every device and the workstation stepped in one process on a simulated clock, in a fixed
order, with an in-memory bus and serial line (``rt_pipeline.rt.lockstep``): deterministic for a seed, faster
than real time, the same components as the real-time processes run.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import cv2

from rt_pipeline.core.observers.interface import Estimator
from rt_pipeline.errors import ConfigError
from rt_pipeline.experiment.config import ExperimentConfig
from rt_pipeline.experiment.estimators import make_estimator
from rt_pipeline.faults.inputs import FaultyFrames, FaultyVelocities
from rt_pipeline.io.recorder import MemoryRecorder, RecorderProcess, Recording
from rt_pipeline.launch.devices import DEVICE_ORDER, device_module
from rt_pipeline.nodes.inputs import BusFrames, LinkVelocities
from rt_pipeline.nodes.truth import TruthLog
from rt_pipeline.nodes.workstation import Workstation
from rt_pipeline.rt.clock import SimClock
from rt_pipeline.rt.lockstep import LockstepRuntime, MemoryBus, MemorySerialLink
from rt_pipeline.wire import keys
from rt_pipeline.wire.fault_schedule import Fault, parse_fault_schedule, schedule_text

#: the simulated clock at the experiment's t = 0 in lockstep runs (positive, as MCAP time stamps must be)
EPOCH_NS = 1_000_000_000_000
#: lockstep: the devices stop this long after the last frame, the listeners this long after the devices
LOCKSTEP_TAIL_NS = 50_000_000


def prepare_lockstep(cfg: ExperimentConfig) -> None:
    """Process start-up for lockstep runs: import the device modules, let each warm up (``warm_up()``: the
    PUMA's compiled kernels), and build each device once on a scratch bus, which plans the camera's motion (kept
    in the plan cache) and makes the scene's textures (kept by the renderer). What is left for ``run_lockstep``
    is the run itself, so that its wall time measures how fast the simulation runs."""
    config = cfg.to_dict()
    for device in DEVICE_ORDER:
        module = device_module(cfg, device)
        if module is None:
            continue
        if hasattr(module, "warm_up"):
            module.warm_up()
        module.lockstep_component(config, MemoryBus(), MemorySerialLink(SimClock(EPOCH_NS), None), cache=_PLAN_CACHE)


@dataclass
class RunResult:
    """What a run leaves for the report: the workstation's per-frame results, truth, velocities, counters."""

    cfg: ExperimentConfig
    mode: str
    seed: int
    workstation: Workstation
    truth: TruthLog
    velocity_sent: list = field(default_factory=list)
    counters: dict = field(default_factory=dict)
    recording: Recording | None = None  # with in_memory: the run as its file reads back, frames as None


_PLAN_CACHE: dict = {}


def run_lockstep(cfg: ExperimentConfig, seed: int = 0, log: list | None = None, recording: Path | None = None,
                 faults: tuple[Fault, ...] = (), estimator: Estimator | None = None,
                 notices: bool = True, kc: dict | None = None, in_memory: bool = False) -> RunResult:
    """Every component in one process on a simulated clock: deterministic for a seed.

    ``notices``: the workstation's tracking lines (target found, not found) on stderr; off for studies that run
    many runs behind a progress bar.

    The workstation runs ``estimator`` (default: the config's, ``make_estimator``). With ``recording`` every
    stream goes into that MCAP file (``rt_pipeline.io.recorder``). ``faults`` (default: the config's
    ``faults.schedule``): lost velocities, dropped, black or resized frames, the marker out of view; what was
    injected is in the result's counters ("injected"). ``kc``: where the config's ``camera.K_c`` came from
    (``study.kc.KcChoice.to_dict()``), for the run's facts; None: as configured. ``in_memory``: the
    result's ``recording`` is the run as ``read_recording(recording, skip=(FRAME_TOPIC,))`` would read it back
    (``io.recorder.MemoryRecorder``), with or without a file.
    """
    if faults:  # the plan goes into the config, where the camera finds its scene faults as in real time
        cfg = dataclasses.replace(cfg, faults=dataclasses.replace(cfg.faults, schedule=schedule_text(tuple(faults))))
    faults = parse_fault_schedule(cfg.faults.schedule)
    estimator = make_estimator(cfg) if estimator is None else estimator
    bus = MemoryBus()
    if log is not None:
        bus.log = log
    clock = SimClock(EPOCH_NS - 3_000_000_000)  # before any robot's pre-roll
    link = MemorySerialLink(clock, baudrate=cfg.link.baudrate if cfg.link.paced else None)
    config = cfg.to_dict()
    components = []
    for device in DEVICE_ORDER:
        module = device_module(cfg, device)
        if module is None:
            raise ConfigError(cfg.source, f"devices.{device}", "'external': a lockstep run needs every device emulated")
        components.append(module.lockstep_component(config, bus, link, seed=seed, cache=_PLAN_CACHE))
    truth = TruthLog(bus)
    velocity_sent = bus.subscribe_fifo(keys.PUMA_VELOCITY, 1 << 16)
    frames = BusFrames(bus, clock_ns=clock.now_ns)
    velocities = LinkVelocities(link, max_abs=(cfg.link.max_speed_mps, cfg.link.max_rate_radps))
    if faults:
        frames, velocities = FaultyFrames(frames, faults, EPOCH_NS), FaultyVelocities(velocities, faults, EPOCH_NS)
    workstation = Workstation(cfg, estimator, bus, frames, velocities, clock_ns=clock.now_ns,
                              log=None if notices else (lambda _line: None))
    # The run ends with the measured experiment (its last frame) rather than with the robots' post-rolls,
    # which only bring the arms to rest; the listeners go on a little longer to take what is still in flight.
    last_frame_ns = round(cfg.experiment.duration_s * 1e9 + 1e9 / cfg.camera.frame_rate_hz)
    devices_end_ns = min(max(c.end_time_ns for c in components), last_frame_ns + LOCKSTEP_TAIL_NS)
    end_ns = devices_end_ns + LOCKSTEP_TAIL_NS
    components += [truth, workstation]
    sinks = []
    if recording is not None:  # every message, logged at the simulated time it was published
        sinks.append(RecorderProcess(recording, cfg.to_dict()))
    if in_memory:
        sinks.append(MemoryRecorder(recording if recording is not None else f"{cfg.experiment.id}_lockstep (memory)",
                                    cfg.to_dict()))
    if sinks:
        adds = [sink.add for sink in sinks]
        now = clock.now_ns

        def tap(key: str, data: bytes) -> None:
            t = now()
            for add in adds:
                add(key, data, t)

        bus.tap = tap
    clock.sleep_until(EPOCH_NS + min(c.start_time_ns for c in components[:len(DEVICE_ORDER)]))
    runtime = LockstepRuntime([_GatedComponent(c, EPOCH_NS, devices_end_ns if i < len(DEVICE_ORDER) else None)
                               for i, c in enumerate(components)], clock)
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # one thread runs everything here; OpenCV's pool only competes with the recorder
    try:
        runtime.run(EPOCH_NS + end_ns)
        workstation.flush()
    finally:
        cv2.setNumThreads(threads)
    sent = []
    while (s := velocity_sent.try_recv()) is not None:
        sent.append(s.payload.to_bytes())
    decoder = workstation.velocities.decoder
    counters = {"steps": dict(runtime.steps), "published": dict(bus.published),
                "frames_received": workstation.counters.frames, "crc_errors": decoder.crc_errors,
                "sequence_gaps": decoder.sequence_gaps, "framing_errors": decoder.framing_errors,
                "decoder": decoder.counters(), "workstation": workstation.counters.books()}
    if faults:
        counters["injected"] = {**frames.injected, **velocities.injected}
    facts = {"mode": "lockstep", "seed": seed, "estimator": cfg.observer.estimator, "t0_ns": EPOCH_NS,
             "counters": counters, "loops": {}, "kc": kc}
    memory = None
    for sink in sinks:
        sink.add_metadata("rtp.run", facts)
        if isinstance(sink, MemoryRecorder):
            memory = sink.recording()
        else:
            sink.close()
    return RunResult(cfg, "lockstep", seed, workstation, truth, sent, counters, memory)


class _GatedComponent:
    """Runs a component only inside [start_time_ns, end_time_ns] of the experiment's clock, which is the
    simulated clock minus the epoch; the component's messages carry epoch + experiment time."""

    def __init__(self, component, epoch_ns: int, end_ns: int | None = None) -> None:
        self.c = component
        self.name = component.name
        self.period_ns = component.period_ns
        self.start = component.start_time_ns
        self.end = component.end_time_ns if end_ns is None else min(component.end_time_ns, end_ns)
        self.epoch = epoch_ns
        # a device's flush (its batched samples) once it has ended; the workstation's comes after the run
        self._flush = getattr(component, "flush", None) if end_ns is not None else None
        if hasattr(component, "epoch_ns"):
            component.epoch_ns = epoch_ns

    def step(self, t_ns: int) -> None:
        t = t_ns - self.epoch
        if self.start <= t <= self.end:
            self.c.step(t)
        elif t > self.end and self._flush is not None:
            self._flush()  # the component's end, as a process's loop ends: what it holds (batched samples)
            self._flush = None
