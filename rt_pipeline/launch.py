"""Running an experiment: the lockstep runtime in one process, or one OS process per lab computer.

The devices are named in the config (``[devices]``: a module per device, emulators by default), imported here
by name only: ``rt_pipeline`` has no code dependency on ``hw_emulators``, and a config that names real
hardware ("external") runs the same workstation against it.
"""

from __future__ import annotations

import importlib
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from rt_pipeline.config import ExperimentConfig
from rt_pipeline.core.uio_matrices import ObserverMatrices
from rt_pipeline.io.recorder import RecorderProcess
from rt_pipeline.nodes.truth import TruthLog
from rt_pipeline.nodes.workstation import BusFrames, LinkVelocities, Workstation
from rt_pipeline.rt.clock import SimClock
from rt_pipeline.rt.lockstep import LockstepRuntime, MemoryBus, MemorySerialLink

DEVICE_ORDER = ("puma", "two_link", "camera")
#: the simulated clock at the experiment's t = 0 in lockstep runs (positive, as MCAP time stamps must be)
EPOCH_NS = 1_000_000_000_000
#: lockstep: the devices stop this long after the last frame, the listeners this long after the devices
LOCKSTEP_TAIL_NS = 50_000_000


def device_module(cfg: ExperimentConfig, device: str):
    name = getattr(cfg.devices, device)
    if name == "external":
        return None
    try:
        return importlib.import_module(name)
    except ImportError as exc:
        raise RuntimeError(f"{cfg.source}: devices.{device}: cannot import {name!r} ({exc})") from None


def prepare_lockstep(cfg: ExperimentConfig) -> None:
    """Process start-up for lockstep runs: import the device modules, let each warm up (``warm_up()``: the
    PUMA's compiled kernels), and build each device once on a scratch bus, which plans the camera's motion (kept
    in the plan cache) and makes the scene's textures (kept by the renderer). What is left for ``run_lockstep``
    is the run itself, so its wall time measures how fast the simulation runs (0.4-0.6 s less for a 9 s set)."""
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


_PLAN_CACHE: dict = {}


def run_lockstep(cfg: ExperimentConfig, matrices: ObserverMatrices, seed: int = 0,
                 log: list | None = None, recording: Path | None = None, gains: str = "design",
                 faults: tuple = ()) -> RunResult:
    """Every component in one process on a simulated clock (DESIGN.md section 3): deterministic for a seed.

    With ``recording`` every stream goes into that MCAP file (``rt_pipeline.io.recorder``). ``faults``: a plan
    of ``rt_pipeline.nodes.fault_injection.Fault`` (lost velocities, dropped, black or resized frames, the
    marker out of view); what was injected is in the result's counters ("injected").
    """
    bus = MemoryBus()
    if log is not None:
        bus.log = log
    clock = SimClock(EPOCH_NS - 3_000_000_000)  # before any robot's pre-roll
    link = MemorySerialLink(clock, baudrate=cfg.link.baudrate if cfg.link.paced else None)
    if faults:  # the plan goes into the config, where the camera finds its scene faults as in real time
        import dataclasses

        from rt_pipeline.nodes.fault_injection import schedule_text

        cfg = dataclasses.replace(cfg, faults=dataclasses.replace(cfg.faults, schedule=schedule_text(tuple(faults))))
    else:
        from rt_pipeline.nodes.fault_injection import plan_from_config

        faults = plan_from_config(cfg)
    config = cfg.to_dict()
    components = []
    for device in DEVICE_ORDER:
        module = device_module(cfg, device)
        if module is None:
            raise RuntimeError(f"devices.{device} = 'external': a lockstep run needs every device emulated")
        components.append(module.lockstep_component(config, bus, link, seed=seed, cache=_PLAN_CACHE))
    truth = TruthLog(bus)
    velocity_sent = bus.subscribe_fifo("rtp/puma/velocity", 1 << 16)
    frames = BusFrames(bus, clock_ns=clock.now_ns)
    velocities = LinkVelocities(link, max_abs=(cfg.link.max_speed_mps, cfg.link.max_rate_radps))
    if faults:
        from rt_pipeline.nodes.fault_injection import FaultyFrames, FaultyVelocities

        frames, velocities = FaultyFrames(frames, tuple(faults), EPOCH_NS), \
            FaultyVelocities(velocities, tuple(faults), EPOCH_NS)
    workstation = Workstation(cfg, matrices, bus, frames, velocities, clock_ns=clock.now_ns)
    # The run ends with the measured experiment (its last frame) rather than with the robots' post-rolls,
    # which only bring the arms to rest; the listeners go on a little longer to take what is still in flight.
    last_frame_ns = round(cfg.experiment.duration_s * 1e9 + 1e9 / cfg.camera.frame_rate_hz)
    devices_end_ns = min(max(c.end_time_ns for c in components), last_frame_ns + LOCKSTEP_TAIL_NS)
    end_ns = devices_end_ns + LOCKSTEP_TAIL_NS
    components += [truth, workstation]
    recorder = None
    if recording is not None:  # every message, logged at the simulated time it was published
        recorder = RecorderProcess(recording, cfg.to_dict())
        add = recorder.add
        now = clock.now_ns
        bus.tap = lambda key, data: add(key, data, now())
    clock.sleep_until(EPOCH_NS + min(c.start_time_ns for c in components[:len(DEVICE_ORDER)]))
    runtime = LockstepRuntime([_GatedComponent(c, EPOCH_NS, devices_end_ns if i < len(DEVICE_ORDER) else None)
                               for i, c in enumerate(components)], clock)
    import cv2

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
                "sequence_gaps": decoder.sequence_gaps, "framing_errors": decoder.framing_errors}
    if faults:
        counters["injected"] = {**frames.injected, **velocities.injected}
    if recorder is not None:
        recorder.add_metadata("rtp.run", {"mode": "lockstep", "seed": seed, "gains": gains, "t0_ns": EPOCH_NS,
                                          "counters": counters, "loops": {}})
        recorder.close()
    return RunResult(cfg, "lockstep", seed, workstation, truth, sent, counters)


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
        if hasattr(component, "epoch_ns"):
            component.epoch_ns = epoch_ns

    def step(self, t_ns: int) -> None:
        t = t_ns - self.epoch
        if self.start <= t <= self.end:
            self.c.step(t)





# -- the real-time runtime: one OS process per lab computer -----------------------------------------------
#: a process silent this many hang timeouts while not stopped (runnable, sleeping) counts as hung as well
SILENT_FACTOR = 6


def _process_state(pid: int) -> str:
    """The kernel's one-letter state of a process (R, S, D, T, t, Z, ...), '' when unknown (not Linux)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return ""
    return stat.rpartition(")")[2].split()[0] if ")" in stat else ""


class _FaultWatch:
    """Which processes died (exit status) or hung (no health for ``hang_timeout_s`` once running).

    Health comes at 10 Hz from every process once the run has started; one that stops sending it is reported
    once: at once if the kernel says it is stopped (SIGSTOP), after ``SILENT_FACTOR`` timeouts if it is merely
    silent (a deadlock; a loaded machine can starve a process for a few hundred ms without anything wrong);
    so is one that exits before the end with a non-zero status or a signal. ``check()`` returns the new
    faults, each with the launcher's clock at detection."""

    def __init__(self, processes: list, hang_timeout_s: float) -> None:
        self.processes = processes
        self.timeout_ns = round(hang_timeout_s * 1e9)
        self.last_ns: dict[str, int] = {}
        self.running: set[str] = set()
        self.finished: set[str] = set()
        self.faulted: set[str] = set()
        self.hung: set[str] = set()

    def watch_all(self) -> None:
        now = time.monotonic_ns()
        for p in self.processes:
            self.running.add(p.name)
            self.last_ns[p.name] = max(self.last_ns.get(p.name, now), now)

    def heard(self, name: str, state: int) -> None:
        self.last_ns[name] = time.monotonic_ns()
        if state >= 2:
            self.running.add(name)
        if state >= 3:
            self.finished.add(name)

    def check(self) -> list[dict]:
        now = time.monotonic_ns()
        out = []
        for p in self.processes:
            if p.name in self.faulted:
                continue
            code = p.popen.poll()
            if code is not None and code != 0:
                tail = p.log.read_text(errors="replace").strip().splitlines()[-1:] if p.log.exists() else []
                how = f"was killed by signal {-code}" if code < 0 else f"exited with status {code}"
                message = f"the {p.name} process {how}" + (f": {tail[0]}" if tail and code > 0 else "") + \
                    f" (log: {p.log})"
                out.append(self._fault(p.name, "died", now, message))
            elif code is None and p.name in self.running and p.name not in self.finished \
                    and now - self.last_ns.get(p.name, now) > self.timeout_ns:
                silent_ns = now - self.last_ns[p.name]
                state = _process_state(p.popen.pid)
                # stopped (SIGSTOP, a debugger): at once; silent but runnable (a loaded machine): only much later
                if state in ("T", "t") or silent_ns > SILENT_FACTOR * self.timeout_ns:
                    what = "stopped" if state in ("T", "t") else f"in state {state or '?'}"
                    self.hung.add(p.name)
                    out.append(self._fault(p.name, "hung", now, f"the {p.name} process is not responding (no "
                                           f"health for {silent_ns / 1e9:.2f} s, {what}) (log: {p.log})"))
        return out

    def _fault(self, name: str, kind: str, now: int, message: str) -> dict:
        self.faulted.add(name)
        return {"process": name, "kind": kind, "detected_ns": now, "last_health_ns": self.last_ns.get(name, 0),
                "message": message}


class LaunchError(RuntimeError):
    """A run could not start or a process failed; the message names the process."""


@dataclass
class _Process:
    name: str
    popen: object
    log: Path


def _spawn(name: str, args: list[str], run_dir: Path) -> _Process:
    import subprocess
    import sys

    log = run_dir / f"{name}.log"
    fh = log.open("w")
    popen = subprocess.Popen([sys.executable, "-m", *args], stdout=fh, stderr=subprocess.STDOUT)
    return _Process(name, popen, log)


def run_realtime(cfg: ExperimentConfig, config_arg, gains, seed: int = 0, recording: Path | None = None,
                 status: bool = True, ready_timeout_s: float = 60.0, lead_s: float = 0.5,
                 on_bus=None) -> dict:
    """Make the pty pair and the zenoh hub, start the four processes, wait until each reports READY, start them
    on a common t0, record every stream, and shut everything down on completion, on Ctrl-C or when a process
    dies (LaunchError naming it; the recording so far is kept and readable).

    ``on_bus(bus, hub)`` (optional) is called once the launcher's session is up, before the processes start
    (``rtp bench`` attaches its probes there). The result holds the recording's path, the loops' health, the
    workstation's counters and, per process, the statistics it printed when its loop ended."""
    import json
    import threading

    from rt_pipeline.io.bus import Bus, BusConfig, free_tcp_port
    from rt_pipeline.io.serial_link import PtyPair
    from rt_pipeline.wire import keys
    from rt_pipeline.wire.messages import Health, decode

    recording = Path(recording) if recording is not None else Path("out") / f"{cfg.experiment.id}_realtime.mcap"
    run_dir = recording.with_suffix("")
    run_dir.mkdir(parents=True, exist_ok=True)
    resolved = run_dir / "config.json"
    resolved.write_text(json.dumps(cfg.to_dict()))
    hub = f"tcp/127.0.0.1:{free_tcp_port()}"
    bus = Bus(BusConfig(listen=(hub,)))
    pty = None
    if cfg.link.url == "pty":
        pty = PtyPair(run_dir / "serial_puma", run_dir / "serial_workstation")
        puma_end, workstation_end = pty.url_a, pty.url_b
    else:
        puma_end, workstation_end = cfg.link.url, cfg.link.url
    if cfg.link.inject:  # rt_pipeline.io.faulty on the PUMA's end: a bad line, by URL
        puma_end = f"faulty://{puma_end}?{cfg.link.inject}"
    if on_bus is not None:
        on_bus(bus, hub)
    recorder = RecorderProcess(recording, cfg.to_dict())
    everything = bus.subscribe_fifo("rtp/**", 1 << 16)
    health = bus.subscribe_fifo(keys.ALL_HEALTH, 4096)
    control = bus.publisher("rtp/launcher/control")
    stop_recording = threading.Event()

    def record() -> None:
        while not stop_recording.is_set():
            sample = everything.try_recv()
            if sample is None:
                recorder.flush()  # to the writer process: a launcher killed now loses nothing it took
                time.sleep(0.005)  # drain in batches: the log time is when the recorder took the message
                continue
            recorder.add(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic_ns())
        while (sample := everything.try_recv()) is not None:
            recorder.add(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic_ns())

    recorder_thread = threading.Thread(target=record, name="recorder", daemon=True)
    recorder_thread.start()
    processes: list[_Process] = []
    common = ["--config", str(resolved), "--connect", hub]
    failure = None
    faults: list[dict] = []
    watch: _FaultWatch | None = None
    states: dict[str, Health] = {}
    try:
        for device in DEVICE_ORDER:
            module = getattr(cfg.devices, device)
            if module == "external":
                continue
            extra = ["--serial", puma_end] if device == "puma" else []
            if device in ("puma", "two_link") and cfg.realtime.fifo_priority:
                extra += ["--fifo", str(cfg.realtime.fifo_priority)]
            if device == "camera" and cfg.realtime.camera_fifo_priority:
                extra += ["--fifo", str(cfg.realtime.camera_fifo_priority)]
            processes.append(_spawn(device, [module, *common, "--seed", str(seed), *extra], run_dir))
        ws_args = ["rt_pipeline.nodes.workstation", *common, "--serial", workstation_end]
        if gains is not None:
            ws_args += ["--gains", gains.source]
        processes.append(_spawn("workstation", ws_args, run_dir))
        names = {p.name for p in processes}

        watch = _FaultWatch(processes, cfg.realtime.hang_timeout_s)

        def poll_health() -> None:
            while (sample := health.try_recv()) is not None:
                msg = decode(sample.payload.to_bytes())
                if isinstance(msg, Health):
                    name = str(sample.key_expr).split("/")[1]
                    states[name] = msg
                    watch.heard(name, msg.state)

        def check_processes(allow_continue: bool) -> None:
            for fault in watch.check():
                faults.append(fault)
                if not allow_continue or cfg.realtime.on_process_fault == "stop":
                    raise LaunchError(fault["message"])
                print(f"rtp run: {fault['message']}; the run goes on without it", file=sys.stderr, flush=True)

        deadline = time.monotonic() + ready_timeout_s
        while True:
            poll_health()
            check_processes(allow_continue=False)
            ready = {n for n, h in states.items() if h.state >= 1}
            if names <= ready:
                break
            if time.monotonic() > deadline:
                raise LaunchError(f"not ready after {ready_timeout_s:g} s: {', '.join(sorted(names - ready))}")
            time.sleep(0.02)
        pre_roll_s = 3.0  # the robots' pre-rolls start before t = 0
        t0 = time.monotonic_ns() + round((lead_s + pre_roll_s) * 1e9)
        control.put(json.dumps({"command": "start", "t0_ns": t0}).encode())
        watch.watch_all()  # from now on every process reports at 10 Hz until it stops
        end = t0 + round((cfg.experiment.duration_s + 3.0) * 1e9)
        line = _StatusLine(status)
        next_status = 0.0
        while time.monotonic_ns() < end:
            poll_health()
            check_processes(allow_continue=True)
            if all(p.popen.poll() is not None or p.name in watch.faulted for p in processes
                   if p.name != "workstation") and time.monotonic_ns() > t0 + round(cfg.experiment.duration_s * 1e9):
                break
            if time.monotonic() >= next_status:
                control.put(b'{"command": "heartbeat"}')  # the robots stop their arms if this goes silent
                line.update((time.monotonic_ns() - t0) / 1e9, states, recorder.counts)
                next_status = time.monotonic() + 0.1
            time.sleep(0.02)  # the hang watch's resolution: detection within hang_timeout_s + 20 ms
        line.close()
    except KeyboardInterrupt:
        failure = LaunchError("interrupted (Ctrl-C); the processes were stopped")
    except LaunchError as exc:
        failure = exc
    finally:
        control.put(json.dumps({"command": "stop"}).encode())
        for p in processes:
            if watch is not None and p.name in watch.hung:
                p.popen.kill()  # a stopped (SIGSTOP) process cannot act on the stop command
            try:
                p.popen.wait(timeout=5.0)
            except Exception:  # still running after the stop command: end it
                p.popen.terminate()
                try:
                    p.popen.wait(timeout=3.0)
                except Exception:
                    p.popen.kill()
        time.sleep(0.2)
        stop_recording.set()
        recorder_thread.join(timeout=5.0)
        loops = {n: {"lateness_p99_us": h.lateness_p99_us, "missed": h.missed, "ticks": h.ticks}
                 for n, h in states.items() if n != "workstation"}
        counters = _workstation_counters(run_dir / "workstation.log")
        recorder.add_metadata("rtp.run", {"mode": "realtime", "seed": seed,
                                          "gains": gains.source if gains else "design",
                                          "t0_ns": locals().get("t0", 0), "loops": loops, "counters": counters,
                                          "failure": str(failure) if failure else "", "faults": faults})
        recorder.close()
        bus.close()
        if pty is not None:
            pty.close()
    if failure is not None:
        raise failure
    return {"recording": str(recording), "loops": loops, "counters": counters, "faults": faults,
            "recorded_counts": dict(recorder.counts),
            "process_stats": _process_stats(run_dir)}


def _process_stats(run_dir: Path) -> dict:
    """What each process printed on its last lines: the devices' loop statistics, the workstation's samples."""
    import json

    out = {}
    for log in sorted(run_dir.glob("*.log")):
        for line in reversed(log.read_text(errors="replace").splitlines()):
            if line.startswith('{"device_stats"'):
                out[log.stem] = json.loads(line)["device_stats"]
                break
            if line.startswith('{"workstation"'):
                out[log.stem] = json.loads(line)["workstation"]
                break
    return out


def _workstation_counters(log: Path) -> dict:
    import json

    if not log.exists():
        return {}
    for line in reversed(log.read_text().splitlines()):
        if line.startswith('{"workstation"'):
            w = json.loads(line)["workstation"]
            return {"frames_received": w["frames"], "crc_errors": w["crc_errors"],
                    "sequence_gaps": w["sequence_gaps"], "velocities_received": w["velocities"]}
    return {}


class _StatusLine:
    """One live line (rich): run time, frames tracked, loop health."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._live = None
        if enabled:
            from rich.console import Console
            from rich.live import Live

            self._live = Live("", console=Console(stderr=True), refresh_per_second=8, transient=False)
            self._live.start()

    def update(self, t_s: float, states: dict, counts: dict) -> None:
        if not self._live:
            return
        parts = [f"t = {t_s:6.2f} s", f"frames {counts.get('rtp/camera/frame', 0)}",
                 f"estimates {counts.get('rtp/observer/estimate', 0)}"]
        for name in ("puma", "two_link"):
            h = states.get(name)
            if h is not None and h.state == 2:
                parts.append(f"{name} p99 {h.lateness_p99_us:.0f} us, missed {h.missed}")
        self._live.update(" | ".join(parts))

    def close(self) -> None:
        if self._live:
            self._live.stop()
            if not self._live.console.is_terminal:  # rich ends the last status without a newline in a log
                self._live.console.line()
