"""The real-time runtime: one OS process per lab computer, started, supervised and stopped by the launcher.

``run_realtime`` makes the serial link's pseudo-terminal pair and the bus's hub, starts each device named in the
config (``launch.devices``) and the workstation as processes (``python -m MODULE``), waits until each reports
READY on its health key, starts them on a common t0 of CLOCK_MONOTONIC, records every stream, watches every
process (a death or a hang is caught within ``realtime.hang_timeout_s``), and ends them all on completion, on
Ctrl-C or on a fault.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import secrets
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from rich.console import Console
from rich.live import Live
from rich.text import Text

from rt_pipeline.errors import LaunchError, UserError
from rt_pipeline.experiment.config import ExperimentConfig, config_from_dict
from rt_pipeline.faults.workstation import MODULE as FAULTY_WORKSTATION
from rt_pipeline.io.bus import Bus, BusConfig, resolve_hub
from rt_pipeline.io.files import write_private
from rt_pipeline.io.recorder import RecorderProcess
from rt_pipeline.io.security import run_security, security_warnings
from rt_pipeline.io.serial_link import PtyPair
from rt_pipeline.launch.devices import DEVICE_ORDER
from rt_pipeline.nodes.workstation import MODULE as WORKSTATION
from rt_pipeline.rt.handshake import CONTROL_KEY_ENV, CONTROL_KEY_FILE, HEARTBEAT, CommandSigner
from rt_pipeline.rt.host import LAUNCHER_PID_ENV, CpuLatencyRequest, NiceRequest
from rt_pipeline.wire import keys
from rt_pipeline.wire.messages import Health, ProcessState, decode

#: a process silent this many hang timeouts while not stopped (runnable, sleeping) counts as hung as well
SILENT_FACTOR = 6
#: a process whose health comes but whose loop has not advanced for this many hang timeouts is too slow: a fault
SLOW_FACTOR = 6
#: ... and before its loop's first tick has ended (one-time costs, the start of every process at t0) this many
FIRST_TICK_SLOW_FACTOR = 18


def _proc_stat(pid: int) -> list[str]:
    """The fields of /proc/PID/stat after the command name (state first), [] when unknown (gone, not Linux)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return []
    return stat.rpartition(")")[2].split() if ")" in stat else []


def cpu_seconds(pid: int) -> float | None:
    """CPU time (user + system, every thread) a process has used so far, None once it has gone (Linux /proc)."""
    fields = _proc_stat(pid)
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK") if len(fields) > 12 else None


class _CpuMeter:
    """CPU seconds per second of the run per process: ``start()`` at t0, ``stop()`` before the stop command."""

    def __init__(self) -> None:
        self.pids: dict[str, int] = {}
        self._start: dict[str, float] = {}
        self._t0 = self._t1 = 0.0
        self.used: dict[str, float] = {}

    def start(self, pids: dict[str, int]) -> None:
        self.pids = pids
        self._t0 = time.monotonic()
        self._start = {n: c for n, pid in pids.items() if (c := cpu_seconds(pid)) is not None}

    def stop(self) -> None:
        if not self._start or self.used:
            return
        self._t1 = time.monotonic()
        self.used = {n: c - self._start[n] for n, pid in self.pids.items()
                     if n in self._start and (c := cpu_seconds(pid)) is not None}

    def report(self) -> dict:
        """{"per_process": {name: cores}, "total": cores, "seconds": s}: cores = CPU s per s of the run."""
        span = self._t1 - self._t0
        if not self.used or span <= 0:
            return {}
        per = {n: round(u / span, 4) for n, u in self.used.items()}
        return {"per_process": per, "total": round(sum(per.values()), 4), "seconds": round(span, 3)}


def _process_state(pid: int) -> str:
    """The kernel's one-letter state of a process (R, S, D, T, t, Z, ...), '' when unknown (not Linux)."""
    fields = _proc_stat(pid)
    return fields[0] if fields else ""


class _FaultWatch:
    """Which processes died (exit status), hung (no health for ``hang_timeout_s`` once running) or are too slow
    (health comes, their loop does not advance).

    Health comes at 10 Hz from a thread of every process once the run has started, whatever its loop is doing,
    and carries the loop's tick count. A process that stops sending it is reported once as hung: at once if the
    kernel says it is stopped (SIGSTOP), after ``SILENT_FACTOR`` timeouts if it is merely silent (a deadlock of
    the whole process; a loaded machine can starve a process for a few hundred ms without anything wrong). One
    whose health comes but whose ticks stand still for a timeout is slow: noted on stderr and counted
    (``slow``: episodes per process) and, if it stays so for ``SLOW_FACTOR`` timeouts (``FIRST_TICK_SLOW_FACTOR``
    in its loop's first tick), reported as a fault of kind "slow". One that exits before the end with a non-zero
    status or a signal has died. ``check()`` returns the new faults, each with the launcher's clock at detection;
    every message says what to do about it. A device outside the run's process tree (``remote``: on another host,
    or started by hand) is watched by its health alone: silent for a timeout once it has reported its loop
    running, it is lost (a cut link to its host, or a stalled host); between the start command and that report
    (its set-up, ``mlockall`` among it, which can hold its health thread up for a few hundred ms on a loaded
    host) only after ``SILENT_FACTOR`` timeouts, as a process of the run's own tree."""

    def __init__(self, processes: list, hang_timeout_s: float, remote: tuple[str, ...] = ()) -> None:
        self.processes = processes
        self.remote = remote
        self.hang_timeout_s = hang_timeout_s
        self.timeout_ns = round(hang_timeout_s * 1e9)
        self.last_ns: dict[str, int] = {}
        self.running: set[str] = set()
        self.finished: set[str] = set()
        self.faulted: set[str] = set()
        self.hung: set[str] = set()
        self.loop_running: set[str] = set()  # reported RUNNING at least once (its loop has started)
        self.ticks: dict[str, int] = {}  # the newest tick count of each running loop
        self.progress_ns: dict[str, int] = {}  # when that count last advanced (or the loop started)
        self.slow: dict[str, int] = {}  # slow episodes per process
        self._slow_now: set[str] = set()

    def watch_all(self) -> None:
        now = time.monotonic_ns()
        for name in (*(p.name for p in self.processes), *self.remote):
            self.running.add(name)
            self.last_ns[name] = max(self.last_ns.get(name, now), now)

    def heard(self, name: str, state: ProcessState, ticks: int | None = None) -> None:
        """A health message of ``name``; ``ticks``, its loop's tick count, is judged while it is RUNNING."""
        now = time.monotonic_ns()
        self.last_ns[name] = now
        if state >= ProcessState.RUNNING:
            self.running.add(name)
        if state == ProcessState.RUNNING:
            self.loop_running.add(name)
        if state >= ProcessState.STOPPING:  # stopping, failed or held: no longer watched for silence
            self.finished.add(name)
        if state == ProcessState.RUNNING and ticks is not None and self.ticks.get(name) != ticks:
            self.ticks[name] = ticks
            self.progress_ns[name] = now
            self._slow_now.discard(name)

    def check(self) -> list[dict]:
        now = time.monotonic_ns()
        out = []
        for p in self.processes:
            if p.name in self.faulted:
                continue
            code = p.popen.poll()
            if code is not None and code != 0:
                out.append(self._fault(p.name, "died", now, self._died_message(p, code)))
            elif code is None and p.name in self.running and p.name not in self.finished:
                silent_ns = now - self.last_ns.get(p.name, now)
                fault = self._check_silent(p, now, silent_ns) if silent_ns > self.timeout_ns else \
                    self._check_slow(p, now)
                if fault is not None:
                    out.append(fault)
        for name in self.remote:
            silent_ns = now - self.last_ns.get(name, now)
            limit_ns = self.timeout_ns if name in self.loop_running else SILENT_FACTOR * self.timeout_ns
            if name in self.running and name not in self.finished | self.faulted and silent_ns > limit_ns:
                out.append(self._fault(name, "lost", now, f"no health from {name}, which runs outside this launcher, "
                                       f"for {silent_ns / 1e9:.2f} s: the link to its host is cut or its host "
                                       "stalled; what was received before is in the recording"))
        return out

    def _died_message(self, p, code: int) -> str:
        tail = p.log.read_text(errors="replace").strip().splitlines()[-1:] if p.log.exists() else []
        how = f"was killed by signal {-code}" if code < 0 else f"exited with status {code}"
        return f"the {p.name} process {how}" + (f": {tail[0]}" if tail and code > 0 else "") + \
            f"; its log says why (log: {p.log})"

    def _check_silent(self, p, now: int, silent_ns: int) -> dict | None:
        """Hung: no health for a timeout and stopped (SIGSTOP, a debugger), or for ``SILENT_FACTOR`` timeouts."""
        state = _process_state(p.popen.pid)
        if state in ("T", "t"):
            what = "stopped: SIGSTOP or a debugger; SIGCONT lets it go on"
        elif silent_ns > SILENT_FACTOR * self.timeout_ns:
            what = (f"in state {state or '?'}: even its health thread cannot run, a deadlock of the whole process "
                    "(see its log) or a host too loaded for it; lower the load or raise realtime.hang_timeout_s")
        else:
            return None
        self.hung.add(p.name)
        return self._fault(p.name, "hung", now, f"the {p.name} process is not responding (no health for "
                           f"{silent_ns / 1e9:.2f} s, {what}) (log: {p.log})")

    def _check_slow(self, p, now: int) -> dict | None:
        """Slow (judged while its health is fresh): the loop's ticks have stood still for a timeout (noted,
        counted); a fault once that has lasted ``SLOW_FACTOR`` timeouts (``FIRST_TICK_SLOW_FACTOR`` before the
        loop's first tick has ended)."""
        if p.name not in self.progress_ns:
            return None
        stalled_ns = now - self.progress_ns[p.name]
        if stalled_ns <= self.timeout_ns:
            return None
        factor = SLOW_FACTOR if self.ticks.get(p.name, 0) > 0 else FIRST_TICK_SLOW_FACTOR
        advice = (f"lower the load on the host (fewer CPU hogs beside the run) or raise realtime.hang_timeout_s "
                  f"(now {self.hang_timeout_s:g} s; a fault after {factor} times that)")
        if p.name not in self._slow_now:
            self._slow_now.add(p.name)
            episodes = self.slow[p.name] = self.slow.get(p.name, 0) + 1
            if str(episodes).strip("0") == "1":  # the 1st, 10th, 100th ...: a loaded host does not flood the log
                print(f"rtp run: the {p.name} process is slow: its loop has not advanced for {stalled_ns / 1e9:.2f} "
                      f"s though its health comes (slow episode {episodes}); {advice}", file=sys.stderr, flush=True)
        if stalled_ns <= factor * self.timeout_ns:
            return None
        return self._fault(p.name, "slow", now, f"the {p.name} process is too slow for this host: its health comes "
                           f"but its loop has not advanced for {stalled_ns / 1e9:.2f} s (slow episode "
                           f"{self.slow[p.name]}); {advice} (log: {p.log})")

    def _fault(self, name: str, kind: str, now: int, message: str) -> dict:
        self.faulted.add(name)
        return {"process": name, "kind": kind, "detected_ns": now, "last_health_ns": self.last_ns.get(name, 0),
                "message": message}


@dataclass
class _Process:
    name: str
    popen: object
    log: Path


def _spawn(name: str, args: list[str], run_dir: Path, control_key: bytes) -> _Process:
    """``python -m ARGS`` logging to RUN_DIR/NAME.log line by line, told the launcher's PID (it ends with it)
    and the run's control key (in its environment: a command line is readable by every user)."""
    log = run_dir / f"{name}.log"
    env = os.environ | {"PYTHONUNBUFFERED": "1", LAUNCHER_PID_ENV: str(os.getpid()),
                        CONTROL_KEY_ENV: control_key.hex()}
    with log.open("w") as fh:
        popen = subprocess.Popen([sys.executable, "-m", *args], stdout=fh, stderr=subprocess.STDOUT, env=env)
    return _Process(name, popen, log)


class _ClockEcho:
    """The launcher's half of a remote host's clock estimate (``rt_pipeline.launch.node.estimate_clock_offset``):
    each ping on ``rtp/<device>/clock_ping`` is echoed at once on ``rtp/launcher/clock``, the ping's bytes
    followed by this host's CLOCK_MONOTONIC (8 bytes, little-endian) read as it arrived; each device's estimate
    (``rtp/<device>/clock``, JSON) is kept for the run's facts (``clocks``)."""

    def __init__(self, bus: Bus) -> None:
        pong = bus.publisher(keys.LAUNCHER_CLOCK)
        self.estimates: dict[str, dict] = {}

        def echo(sample) -> None:  # the echo is the measurement: done in zenoh's thread, nothing else is
            now = time.monotonic_ns()
            pong.put(sample.payload.to_bytes() + now.to_bytes(8, "little"))

        def estimate(sample) -> None:
            with contextlib.suppress(ValueError):
                self.estimates[str(sample.key_expr).split("/")[1]] = json.loads(sample.payload.to_bytes())

        self._subs = [bus.session.declare_subscriber(keys.ALL_CLOCK_PINGS, echo),
                      bus.session.declare_subscriber(keys.ALL_CLOCKS, estimate)]


def with_remote_devices(cfg: ExperimentConfig, listen: str | None, remote: tuple[str, ...]) -> ExperimentConfig:
    """The config of a run that hosts devices on other machines (``rtp run --listen EP --remote puma,two_link``):
    the hub on ``listen``, each remote device "external" and waited for. They join with ``rtp node``; a remote
    device needs the router of a secured bus (a peer bus would link processes directly, on addresses of each
    host's own loopback)."""
    for name in remote:
        if name not in DEVICE_ORDER:
            raise UserError(f"--remote {name!r}: not a device of the lab (allowed: {', '.join(DEVICE_ORDER)})")
    if remote and cfg.bus.security == "off":
        raise UserError(f"--remote needs a secured bus, the router every host joins; {cfg.source}: bus.security "
                        "is 'off' (set 'run' or a folder, docs/SECURITY.md)")
    bus = dataclasses.replace(cfg.bus, hub=listen) if listen else cfg.bus
    devices = dataclasses.replace(cfg.devices, **{name: "external" for name in remote},
                                  wait_for=tuple(dict.fromkeys((*cfg.devices.wait_for, *remote))),
                                  remote=tuple(dict.fromkeys((*cfg.devices.remote, *remote))))
    out = dataclasses.replace(cfg, bus=bus, devices=devices)
    return config_from_dict(out.to_dict(), cfg.source)  # validated as a file would be (the hub's form, ...)


def run_realtime(cfg: ExperimentConfig, seed: int = 0, recording: Path | None = None,
                 status: bool = True, ready_timeout_s: float = 60.0, lead_s: float = 0.5,
                 on_bus=None, kc: dict | None = None, live=None) -> dict:
    """Make the pty pair and the zenoh hub, start the four processes, wait until each reports READY, start them
    on a common t0, record every stream, and shut everything down on completion, on Ctrl-C or when a process
    dies (LaunchError naming it; the recording so far is kept and readable).

    ``on_bus(bus, hub)`` (optional) is called once the launcher's session is up, before the processes start
    (``rtp bench`` attaches its probes there). The result holds the recording's path, the loops' health, the
    workstation's counters and, per process, the statistics it printed when its loop ended. ``kc``: where the
    config's ``camera.K_c`` came from (``study.kc.KcChoice.to_dict()``), for the run's facts; None: as configured.
    ``live`` (an ``io.live.LiveView``): every payload recorded is also offered to it (a Foxglove live view);
    what it sent and dropped goes into the run's facts (``live``)."""
    recording = Path(recording) if recording is not None else Path("out") / f"{cfg.experiment.id}_realtime.mcap"
    run_dir = recording.with_suffix("")
    run_dir.mkdir(parents=True, exist_ok=True)
    try:
        hub = resolve_hub(cfg.bus.hub)
    except OSError as exc:  # a host that is not this machine's, or does not resolve
        raise LaunchError(f"cannot listen on bus.hub {cfg.bus.hub!r}: {exc}") from None
    cfg = dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, hub=hub))  # the run's config names its hub
    resolved = run_dir / "config.json"
    resolved.write_text(json.dumps(cfg.to_dict()))
    security = run_security(cfg.bus.security, run_dir, hub)
    control_key = secrets.token_bytes(32)  # this run's: commands signed with it are the only ones taken
    write_private(run_dir / CONTROL_KEY_FILE, control_key.hex() + "\n")  # before a device outside may look
    if security is not None and not security.fresh:
        for warning in security_warnings(security.folder):
            print(f"rtp run: warning: {warning}", file=sys.stderr, flush=True)
    weight = NiceRequest(cfg.realtime.nice)  # before the run's sessions, threads and processes start
    try:
        bus = Bus(security.router_bus(hub) if security is not None else BusConfig(listen=(hub,)))
    except Exception as exc:  # zenoh raises its own error type for an endpoint it cannot listen on
        weight.close()
        raise LaunchError(f"cannot open the bus hub on {hub} (bus.hub): {exc}") from None
    latency = CpuLatencyRequest(cfg.realtime.cpu_latency_us)  # for the whole run, every process's wake-ups
    for note in (weight.note, latency.note):
        if note:
            print(f"rtp run: {note}", file=sys.stderr, flush=True)
    puma_end, workstation_end, pty = _serial_ends(cfg, run_dir)
    secured = f"secured (role files in {security.folder})" if security is not None else "open to any local process"
    print(f"rtp run: bus hub {hub}; bus {secured}; serial: workstation {workstation_end}, PUMA "
          f"{puma_end or '(external, not opened here)'}; run config {resolved}", file=sys.stderr, flush=True)
    if cfg.link.inject and puma_end:  # rt_pipeline.faults.serial on the PUMA's end: a bad line, by URL
        puma_end = f"faulty://{puma_end}?{cfg.link.inject}"
    if on_bus is not None:
        on_bus(bus, hub)
    facts = {"mode": "realtime", "seed": seed, "estimator": cfg.observer.estimator, "hub": hub,
             "security": "off" if security is None else ("run" if security.fresh else str(security.folder)),
             "serial": {"workstation": workstation_end, "puma": puma_end}, "kc": kc, "ended": False}
    # the facts known at the start go in first: a file whose launcher was killed still says what run it holds
    recorder = RecorderProcess(recording, cfg.to_dict(), run=facts)
    streams = [bus.subscribe_fifo(key, 1 << 16) for key in _recorded_keys(cfg)]
    health = bus.subscribe_fifo(keys.ALL_HEALTH, 4096)
    control = bus.publisher(keys.LAUNCHER_CONTROL)
    announce = bus.publisher(keys.LAUNCHER_CONFIG)  # for devices on other hosts (rtp node), until the start
    announcement = json.dumps({"config": cfg.to_dict(), "seed": seed})
    clocks = _ClockEcho(bus)
    signer = CommandSigner(control_key)
    stop_recording = threading.Event()

    ours = _run_prefixes(cfg)
    refused_keys: dict[str, int] = {}

    def take(sample) -> None:
        key = str(sample.key_expr)
        if key.startswith(ours):
            data = sample.payload.to_bytes()
            recorder.add(key, data, time.monotonic_ns())
            if live is not None:
                live.offer(key, data)
        elif len(refused_keys) < 64 or key in refused_keys:  # a flood of made-up keys is counted, not listed
            refused_keys[key] = refused_keys.get(key, 0) + 1

    def drain() -> int:
        taken = 0
        for stream in streams:
            while (sample := stream.try_recv()) is not None:
                take(sample)
                taken += 1
        return taken

    def record() -> None:
        try:
            while not stop_recording.is_set():
                if not drain():
                    recorder.flush()  # to the writer process: a launcher killed now loses nothing it took
                    time.sleep(0.005)  # drain in batches: the log time is when the recorder took the message
            drain()
        except RuntimeError:  # the writer has gone: recorder.failure says why, and the run's loop ends the run
            return

    recorder_thread = threading.Thread(target=record, name="recorder", daemon=True)
    recorder_thread.start()
    processes: list[_Process] = []
    common = ["--config", str(resolved), "--connect", hub]

    def joining(role: str) -> list[str]:
        return common + (["--zenoh-config", str(security.role_file(role))] if security is not None else [])

    failure = None
    faults: list[dict] = []
    watch: _FaultWatch | None = None
    states: dict[str, Health] = {}
    cpu = _CpuMeter()
    line: _StatusLine | None = None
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
            processes.append(_spawn(device, [module, *joining(device), "--seed", str(seed), *extra], run_dir,
                                    control_key))
        workstation = FAULTY_WORKSTATION if cfg.faults.schedule else WORKSTATION
        ws_args = [workstation, *joining("workstation"), "--serial", workstation_end]
        processes.append(_spawn("workstation", ws_args, run_dir, control_key))
        names = {p.name for p in processes} | set(cfg.devices.wait_for)

        watch = _FaultWatch(processes, cfg.realtime.hang_timeout_s, remote=cfg.devices.wait_for)

        def poll_health() -> None:
            while (sample := health.try_recv()) is not None:
                msg = decode(sample.payload.to_bytes())
                if isinstance(msg, Health):
                    name = str(sample.key_expr).split("/")[1]
                    states[name] = msg
                    watch.heard(name, msg.state, msg.ticks)

        def check_processes(allow_continue: bool) -> None:
            if why := recorder.failure:  # nothing more could be recorded: never a run that records nothing
                faults.append({"process": "recorder", "kind": "died", "detected_ns": time.monotonic_ns(),
                               "last_health_ns": 0, "message": why})
                raise LaunchError(why)
            for fault in watch.check():
                faults.append(fault)
                if not allow_continue or cfg.realtime.on_process_fault == "stop":
                    raise LaunchError(fault["message"])
                print(f"rtp run: {fault['message']}; the run goes on without it", file=sys.stderr, flush=True)

        deadline = time.monotonic() + ready_timeout_s
        next_announce = 0.0
        while True:
            if time.monotonic() >= next_announce:
                announce.put(announcement)
                next_announce = time.monotonic() + 0.5
            poll_health()
            check_processes(allow_continue=False)
            ready = {n for n, h in states.items() if h.state != ProcessState.STARTING}
            if names <= ready:
                break
            if time.monotonic() > deadline:
                missing = sorted(names - ready)
                outside = [n for n in missing if n in cfg.devices.wait_for]
                hint = (f" ({', '.join(outside)}: external, expected to join the bus at {hub} and report on "
                        f"rtp/<device>/health; see docs/HARDWARE.md)") if outside else ""
                raise LaunchError(f"not ready after {ready_timeout_s:g} s: {', '.join(missing)}{hint}")
            time.sleep(0.02)
        pre_roll_s = 3.0  # the robots' pre-rolls start before t = 0
        t0 = time.monotonic_ns() + round((lead_s + pre_roll_s) * 1e9)
        control.put(signer.encode({"command": "start", "t0_ns": t0}))
        print(f"rtp run: {', '.join(sorted(names))} ready; started, t = 0 in {lead_s + pre_roll_s:g} s (the robots' "
              "pre-roll first)", file=sys.stderr, flush=True)
        watch.watch_all()  # from now on every process reports at 10 Hz until it stops
        end = t0 + round((cfg.experiment.duration_s + 3.0) * 1e9)
        measured_end = t0 + round(cfg.experiment.duration_s * 1e9)
        line = _StatusLine(status)
        next_status = 0.0
        stall = _StallWatch(cfg.realtime.peer_stale_s)
        while time.monotonic_ns() < end:
            if message := stall.check():
                faults.append({"process": "launcher", "kind": "stalled", "detected_ns": time.monotonic_ns(),
                               "last_health_ns": 0, "message": message})
                raise LaunchError(message)
            poll_health()
            if held := sorted(n for n, h in states.items() if h.state == ProcessState.HELD):
                why = "the launcher stalled, or the link to a device's host was cut" \
                    if set(held) & set(cfg.devices.wait_for) else "the launcher stalled"
                message = (f"{', '.join(held)} held {'its arm' if len(held) == 1 else 'their arms'} at rest: no "
                           f"heartbeat of the launcher reached {'it' if len(held) == 1 else 'them'} for over "
                           f"realtime.peer_stale_s ({cfg.realtime.peer_stale_s:g} s; {why}); the run is not the one "
                           "asked for")
                faults.append({"process": held[0], "kind": "held", "detected_ns": time.monotonic_ns(),
                               "last_health_ns": 0, "message": message})
                raise LaunchError(message)
            check_processes(allow_continue=True)
            now_ns = time.monotonic_ns()
            if not cpu.pids and now_ns >= t0:  # the measured run: t0 to its end, pre- and post-rolls left out
                cpu.start({p.name: p.popen.pid for p in processes} | {"recorder": recorder.pid,
                                                                     "launcher": os.getpid()})
            elif now_ns >= measured_end:
                cpu.stop()
            if all(p.popen.poll() is not None or p.name in watch.faulted for p in processes
                   if p.name != "workstation") and time.monotonic_ns() > measured_end:
                break
            if time.monotonic() >= next_status:
                control.put(signer.encode(HEARTBEAT))  # the robots stop their arms if this goes silent
                line.update((time.monotonic_ns() - t0) / 1e9, states, recorder.counts)
                next_status = time.monotonic() + 0.1
            time.sleep(0.02)  # the hang watch's resolution: detection within hang_timeout_s + 20 ms
    except KeyboardInterrupt:
        failure = LaunchError("interrupted (Ctrl-C); the processes were stopped")
    except LaunchError as exc:
        failure = exc
    finally:
        if line is not None:
            line.close()
        cpu.stop()
        control.put(signer.encode({"command": "stop"}))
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
        process_stats = _process_stats(run_dir)
        loops = _loops(states, process_stats)
        counters = _workstation_counters(process_stats.get("workstation", {}))
        facts.update(serial=facts["serial"] | {"relay_dropped": dict(pty.dropped) if pty else {}},
                     cpu_latency_request_us=cfg.realtime.cpu_latency_us if latency.active else None,
                     nice=cfg.realtime.nice if weight.active else 0,
                     cpu=cpu.report(), t0_ns=locals().get("t0", 0), loops=loops, counters=counters,
                     failure=str(failure) if failure else "", faults=faults,
                     refused=_refused(process_stats, refused_keys), clocks=dict(clocks.estimates), ended=True,
                     **({"live": {"url": live.url, "sent": dict(live.sent), "dropped": live.dropped}}
                        if live is not None else {}))
        failure = _finish_recording(recorder, facts, run_dir, failure)
        bus.close()
        latency.close()
        weight.close()
        if pty is not None:
            pty.close()
    if failure is not None:
        raise failure
    return {"recording": str(recording), "loops": loops, "counters": counters, "faults": faults,
            "cpu": cpu.report(), "clocks": dict(clocks.estimates),
            "recorded_counts": dict(recorder.counts),
            "process_stats": process_stats}


class _StallWatch:
    """The launcher's own loop, timed: ``check()`` once a pass returns "" or, once, a message when the pass
    came more than ``limit_s`` after the one before (the launcher was stopped, SIGSTOP, or starved): its
    heartbeat was silent that long, so the robots have brought their arms to rest."""

    def __init__(self, limit_s: float) -> None:
        self.limit_ns = round(limit_s * 1e9)
        self._last = time.monotonic_ns()

    def check(self) -> str:
        now = time.monotonic_ns()
        gap, self._last = now - self._last, now
        if gap <= self.limit_ns:
            return ""
        return (f"the launcher stalled for {gap / 1e9:.2f} s (stopped or starved; more than realtime.peer_stale_s "
                f"= {self.limit_ns / 1e9:g} s): its heartbeat was silent, so the robots brought their arms to rest")


def _finish_recording(recorder: RecorderProcess, facts: dict, run_dir: Path,
                      failure: LaunchError | None) -> LaunchError | None:
    """The run's facts into the recording ("rtp.run", replacing the start's) and beside it (RUN_DIR/run.json,
    also when the recording cannot take them), then the file closed; the run's failure, or the recorder's when
    the run had none."""
    with contextlib.suppress(OSError):
        (run_dir / "run.json").write_text(json.dumps(facts))
    try:
        if not recorder.failure:
            recorder.add_metadata("rtp.run", facts)
        recorder.close()
    except RuntimeError as exc:
        if failure is None:
            failure = LaunchError(str(exc))
    return failure


#: what the run's recording takes of a device on another host (``devices.remote``), which records its own
#: streams: what crosses the network anyway (the camera needs the truth; the velocities and health), never
#: its 1 kHz state, so that zenoh, which forwards only what someone subscribes to, leaves that on its host
REMOTE_STREAMS = ("truth", "velocity", "true_velocity", "health", "clock", "clock_ping")


def _recorded_keys(cfg: ExperimentConfig) -> list[str]:
    """The keys the launcher subscribes to for the recording: everything (``rtp/**``: stray keys are seen and
    counted), or, with remote devices, every other process's prefix and ``REMOTE_STREAMS`` of each remote one."""
    if not cfg.devices.remote:
        return [keys.ALL]
    local = [d for d in DEVICE_ORDER if d not in cfg.devices.remote] + ["workstation", "observer", "launcher"]
    return [f"{keys.PREFIX}/{name}/**" for name in local] + \
        [keys.key(d, stream) for d in cfg.devices.remote for stream in REMOTE_STREAMS]


def _run_prefixes(cfg: ExperimentConfig) -> tuple[str, ...]:
    """The key prefixes of the run's own processes: the devices the config names (also external ones), the
    workstation, the observer and the launcher. The recorder keeps to them."""
    names = [d for d in DEVICE_ORDER if getattr(cfg.devices, d)] + ["workstation", "observer", "launcher"]
    return tuple(f"{keys.PREFIX}/{name}/" for name in names)


def _refused(stats: dict, refused_keys: dict[str, int]) -> dict:
    """What the run's processes refused, by kind: commands not signed with the run's control key, messages
    stamped outside the window around the receiver's clock (``bus.sample_window_s``: poses at the camera,
    frames at the workstation; velocities: ``link.sender_clock_window_s``), and messages on keys of no
    process of the run (not recorded), each {who or key: count}; kinds with nothing refused are left out."""
    out: dict[str, dict] = {"control": {}, "off_clock": {}, "keys": dict(refused_keys)}
    for name, st in stats.items():
        books = st.get("counters", {}) if name == "workstation" else st
        if books.get("control_refused"):
            out["control"][name] = int(books["control_refused"])
        off = {"camera poses": st.get("off_clock", 0) if name == "camera" else 0,
               "workstation frames": books.get("frame_source", {}).get("off_clock", 0),
               "workstation velocities": books.get("velocities_off_clock", 0) if name == "workstation" else 0}
        out["off_clock"] |= {k: int(v) for k, v in off.items() if v}
    return {kind: v for kind, v in out.items() if v}


def _loops(states: dict[str, Health], stats: dict) -> dict:
    """Each device loop's last health, and ``periods``: the work it had due, against which ``missed`` counts. A
    robot's missed periods are of its 1 kHz ticks (ticks + missed); the camera's are frames dropped, of the frames
    due (rendered + dropped, from its statistics line; ``unit`` "frames")."""
    out = {}
    for name, h in states.items():
        if name == "workstation":
            continue
        loop = {"lateness_p99_us": h.lateness_p99_us, "missed": h.missed, "ticks": h.ticks,
                "periods": h.ticks + h.missed}
        st = stats.get(name, {})
        if "rendered" in st and "dropped" in st:
            loop.update(periods=int(st["rendered"]) + int(st["dropped"]), unit="frames")
        out[name] = loop
    return out


def _serial_ends(cfg: ExperimentConfig, run_dir: Path) -> tuple[str, str, PtyPair | None]:
    """(PUMA's end, workstation's end, the pty pair or None): link.url "pty" makes a pair whose ends are also
    RUN_DIR/serial_puma and RUN_DIR/serial_workstation; otherwise link.url is the workstation's end and
    link.puma_url the emulated PUMA's ("" when the PUMA is external)."""
    if cfg.link.url == "pty":
        pty = PtyPair(run_dir / "serial_puma", run_dir / "serial_workstation")
        return pty.url_a, pty.url_b, pty
    return cfg.link.puma_url, cfg.link.url, None


def _process_stats(run_dir: Path) -> dict:
    """What each process printed on its last lines: the devices' loop statistics, the workstation's samples."""
    out = {}
    for log in sorted(run_dir.glob("*.log")):
        for line in reversed(log.read_text(errors="replace").splitlines()):
            kind = line[2:].partition('"')[0]
            if line.startswith('{"') and kind in ("device_stats", "workstation"):
                with contextlib.suppress(ValueError):  # a line cut short (a full disk) is no statistics
                    out[log.stem] = json.loads(line)[kind]
                    break
    return out


def _workstation_counters(w: dict) -> dict:
    """The run's counters from the workstation's final books (its statistics line; {} without one)."""
    if not w:
        return {}
    books = w.get("counters", {})
    return {"frames_received": w["frames"], "crc_errors": w["crc_errors"], "sequence_gaps": w["sequence_gaps"],
            "velocities_received": w["velocities"], "decoder": books.get("decoder", {}),
            "workstation": {k: v for k, v in books.items() if isinstance(v, int)}}


class _StatusLine:
    """One live line (rich): run time, frames tracked, loop health."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._live = None
        if enabled:
            self._live = Live("", console=Console(stderr=True), refresh_per_second=8, transient=False)
            self._live.start()

    def update(self, t_s: float, states: dict, counts: dict) -> None:
        if not self._live:
            return
        parts = [f"t = {t_s:6.2f} s", f"frames {counts.get('rtp/camera/frame', 0)}",
                 f"estimates {counts.get('rtp/observer/estimate', 0)}"]
        for name in ("puma", "two_link"):
            h = states.get(name)
            if h is not None and h.state == ProcessState.RUNNING:
                parts.append(f"{name} p99 {h.lateness_p99_us:.0f} us, missed {h.missed}")
        self._live.update(Text(" | ".join(parts)))  # plain text: no markup parsing or highlighting, 10 times a second

    def close(self) -> None:
        if self._live:
            self._live.stop()
            if not self._live.console.is_terminal:  # rich ends the last status without a newline in a log
                self._live.console.line()
