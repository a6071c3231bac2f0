"""``rtp doctor``: is this host fit for the real-time runs? The checks cyclictest users make, then what to expect.

Each check reads the kernel's own figures (Linux):

- **steal**: CPU time the hypervisor gave to others, from /proc/stat over one second (a guest VM's cores are
  shared; above a few percent, wake-ups come late whatever the guest does);
- **cpuidle**: the idle driver and its deepest state's exit latency (/sys/devices/system/cpu/cpuidle, cpu0's
  states); a deep state with no PM QoS request held makes wake-ups from idle late;
- **PM QoS**: the CPU latency now granted (/dev/cpu_dma_latency) and whether this user can request one
  (``realtime.cpu_latency_us``);
- **SCHED_FIFO**: whether this user may run a loop at ``realtime.fifo_priority`` (tried in a child process);
- **RT throttling**: sched_rt_runtime_us over sched_rt_period_us (the share of each period real-time tasks may
  take before the kernel stops them for the rest of it; -1 is none);
- **bare loop probe**: a 1 kHz loop with nothing to do (``rt.loop_probe``) for ``seconds``, with the settings a
  run uses, and the same loop with no PM QoS request when one can be made, so the request's effect is measured
  on this host.

The verdict says what a run can expect: a probe that misses fewer than 1 in 1000 periods with a p99 under
``GOOD_P99_US`` is "ready"; one that misses up to ``FAIR_MISSED`` is "usable" (runs may come out degraded);
worse is "not ready", with the reason.
"""

from __future__ import annotations

import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from rich.console import Console
from rich.table import Table

from rt_pipeline.rt.host import CPU_DMA_LATENCY, CpuLatencyRequest, current_cpu_latency_us
from rt_pipeline.rt.loop_probe import read_probe, run_probe_process

GOOD_P99_US = 200.0
FAIR_MISSED = 10.0
STEAL_WARN = 0.05
CPUIDLE = Path("/sys/devices/system/cpu/cpuidle")
CPU0_IDLE = Path("/sys/devices/system/cpu/cpu0/cpuidle")


@dataclass
class Check:
    name: str
    value: str
    ok: bool
    advice: str = ""


@dataclass
class Diagnosis:
    checks: list[Check] = field(default_factory=list)
    probes: dict[str, dict] = field(default_factory=dict)
    verdict: str = ""
    expectation: str = ""

    def to_dict(self) -> dict:
        return {"checks": [c.__dict__ for c in self.checks], "probes": self.probes, "verdict": self.verdict,
                "expectation": self.expectation}


def _read(path: Path) -> str | None:
    try:
        return path.read_text().strip()
    except OSError:
        return None


def steal_share(seconds: float = 1.0) -> float | None:
    """The share of all CPU time stolen by the hypervisor over ``seconds`` (/proc/stat), None off Linux."""
    def sample() -> tuple[int, int] | None:
        line = (_read(Path("/proc/stat")) or "").splitlines()[:1]
        if not line or not line[0].startswith("cpu "):
            return None
        v = [int(x) for x in line[0].split()[1:]]
        return sum(v[:8]), v[7] if len(v) > 7 else 0

    a = sample()
    time.sleep(seconds)
    b = sample()
    if a is None or b is None or b[0] == a[0]:
        return None
    return (b[1] - a[1]) / (b[0] - a[0])


def _check_steal() -> Check:
    share = steal_share()
    if share is None:
        return Check("steal", "unknown (no /proc/stat)", True)
    ok = share < STEAL_WARN
    return Check("steal", f"{100 * share:.1f} % of CPU time over 1 s", ok,
                 "" if ok else "the hypervisor runs other guests on these cores: expect late wake-ups; a host with "
                 "dedicated cores, or fewer neighbours, is better")


def _check_cpuidle() -> Check:
    driver = _read(CPUIDLE / "current_driver")
    states = sorted(CPU0_IDLE.glob("state*"), key=lambda p: int(p.name[5:])) if CPU0_IDLE.exists() else []
    deepest = None
    for state in states:
        latency = _read(state / "latency")
        if latency is not None and _read(state / "disable") != "1":
            deepest = (_read(state / "name") or state.name, int(latency))
    text = f"driver {driver or 'unknown'}"
    if deepest:
        text += f", deepest state {deepest[0]} (exit latency {deepest[1]} us)"
    ok = deepest is None or deepest[1] <= 100
    return Check("cpuidle", text, ok, "" if ok else "deep idle states: keep the PM QoS request on "
                 "(realtime.cpu_latency_us = 0, needs root)")


def _check_pm_qos(latency_us: int) -> Check:
    granted = current_cpu_latency_us()
    now = "unknown" if granted is None else ("no request held" if granted >= 2_000_000_000 else f"{granted} us")
    request = CpuLatencyRequest(max(0, latency_us))
    can = request.active
    request.close()
    text = f"granted now: {now}; a request of {max(0, latency_us)} us {'can' if can else 'cannot'} be made"
    return Check("PM QoS", text, can, "" if can else f"{CPU_DMA_LATENCY} is root's: run as root, or accept late "
                 "wake-ups from idle")


def _check_fifo(priority: int) -> Check:
    if priority <= 0:
        return Check("SCHED_FIFO", "off in the config (realtime.fifo_priority = 0)", True)
    code = f"import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param({priority}))"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
    ok = proc.returncode == 0
    why = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ""
    return Check("SCHED_FIFO", f"priority {priority} {'permitted' if ok else 'not permitted: ' + why}", ok,
                 "" if ok else "run as root or with CAP_SYS_NICE (an rtprio limit in /etc/security/limits.conf)")


def _check_throttling() -> Check:
    runtime = _read(Path("/proc/sys/kernel/sched_rt_runtime_us"))
    period = _read(Path("/proc/sys/kernel/sched_rt_period_us"))
    if runtime is None or period is None:
        return Check("RT throttling", "unknown", True)
    if int(runtime) < 0:
        return Check("RT throttling", "off (sched_rt_runtime_us = -1)", True)
    share = int(runtime) / int(period)
    return Check("RT throttling", f"real-time tasks may take {100 * share:.0f} % of each {int(period) / 1e3:g} ms",
                 share >= 0.5, "" if share >= 0.5 else "raise /proc/sys/kernel/sched_rt_runtime_us")


def diagnose(seconds: float = 10.0, fifo_priority: int = 50, cpu_latency_us: int = 0) -> Diagnosis:
    """Every check and the probes (``seconds`` each); see the module docstring."""
    d = Diagnosis()
    d.checks = [_check_steal(), _check_cpuidle(), _check_pm_qos(cpu_latency_us), _check_fifo(fifo_priority),
                _check_throttling()]
    can_request = d.checks[2].ok and cpu_latency_us >= 0
    runs = [("as a run has it", cpu_latency_us if can_request else -1)]
    if can_request:
        runs.append(("without the PM QoS request", -1))
    for label, latency in runs:
        proc = run_probe_process(seconds, fifo_priority if d.checks[3].ok else 0, latency)
        d.probes[label] = read_probe(proc, seconds + 60.0)
    main = d.probes.get(runs[0][0], {})
    if not main:
        d.verdict, d.expectation = "not ready", "the loop probe did not run (see its error above)"
        return d
    p99, missed = main["lateness_us"]["p99"], main["missed_per_1000"]
    if missed < 1.0 and p99 < GOOD_P99_US:
        d.verdict = "ready"
        d.expectation = (f"a bare 1 kHz loop wakes within {p99:.0f} us (p99) and misses {missed:.1f} per 1000: "
                         "the robots' loops should meet their goals when the host is not loaded otherwise")
    elif missed <= FAIR_MISSED:
        d.verdict = "usable"
        d.expectation = (f"a bare 1 kHz loop misses {missed:.1f} per 1000 (p99 lateness {p99:.0f} us): runs work, "
                         "and may come out degraded when the robots' loops miss more than "
                         "verdict.max_missed_per_1000")
    else:
        d.verdict = "not ready"
        d.expectation = (f"even a bare 1 kHz loop misses {missed:.1f} per 1000 (p99 lateness {p99:.0f} us): "
                         "real-time runs will be degraded here; use --mode lockstep for results, or mend "
                         "what the checks above name")
    return d


def print_diagnosis(d: Diagnosis, console=None) -> None:
    console = console or Console(width=max(132, Console().width))
    table = Table(title="rtp doctor: this host for real-time runs")
    for col in ("check", "found", "ok", "what to do"):
        table.add_column(col, overflow="fold")
    for c in d.checks:
        table.add_row(c.name, c.value, "yes" if c.ok else "[bold red]no[/]", c.advice)
    for label, p in d.probes.items():
        if p:
            lat = p["lateness_us"]
            table.add_row(f"loop probe ({label})", f"{p['seconds']:g} s at SCHED_FIFO {p['sched_fifo'] or 'off'}: "
                          f"lateness p50 {lat['p50']:.0f} / p99 {lat['p99']:.0f} / max {lat['max']:.0f} us; "
                          f"missed {p['missed']} of {p['ticks'] + p['missed']} ({p['missed_per_1000']:.1f} per 1000)",
                          "", "; ".join(p.get("notes", [])))
    console.print(table)
    console.print(f"verdict: {d.verdict}: {d.expectation}")
