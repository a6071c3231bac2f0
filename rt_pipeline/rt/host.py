"""Linux real-time set-up of a process, each measure applied when permitted and reported in one line when not.

- **CPU wake-up latency** (``CpuLatencyRequest``): a PM QoS request on ``/dev/cpu_dma_latency``, held while the
  file stays open. With 0 written the kernel keeps idle cores out of deep C-states (and a guest out of long
  halts), so a timer wakes a sleeping 1 kHz loop within tens of microseconds instead of up to milliseconds; this
  is what cyclictest does by default and what real-time Linux guides prescribe. The cost is power, for the run.
- **Memory locking** (``lock_memory``): ``mlockall(MCL_CURRENT | MCL_FUTURE)``, so that no page of the loop's
  process is paged out or faulted in lazily mid-loop.
- **Scheduling weight** (``NiceRequest``): a negative nice value for every thread of the launcher while a run
  lasts, inherited by every process it starts, so that the run's processes keep their share of the cores over
  ordinary load on the host (a build, a test runner); the robots' loops go further, to SCHED_FIFO.
- **Ending with the launcher** (``end_with_launcher``): a process started by ``rtp run`` asks the kernel for
  SIGTERM when the launcher dies (``prctl(PR_SET_PDEATHSIG)``), so that a killed launcher leaves no device
  running on.

Each needs root or the matching capability (CAP_SYS_NICE is not enough for the first: the device file is root's
by default; CAP_IPC_LOCK or a high RLIMIT_MEMLOCK for the second; CAP_SYS_NICE or RLIMIT_NICE for the third).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import struct

from rt_pipeline.rt.libc import libc

CPU_DMA_LATENCY = "/dev/cpu_dma_latency"
MCL_CURRENT, MCL_FUTURE = 1, 2
PR_SET_PDEATHSIG = 1
#: set by the launcher in the environment of every process it starts: its own PID
LAUNCHER_PID_ENV = "RTP_LAUNCHER_PID"


def end_with_launcher(sig: int = signal.SIGTERM) -> bool:
    """In a process started by the launcher (``LAUNCHER_PID_ENV`` set): have the kernel send ``sig`` to this
    process when the launcher dies, and send it now if the launcher is already gone. The process's handler of
    ``sig`` ends it as a stop command would. False when not started so, or where prctl is missing."""
    launcher = os.environ.get(LAUNCHER_PID_ENV, "")
    lib = libc()
    if not launcher.isdigit() or lib is None or lib.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
        return False
    if os.getppid() != int(launcher):  # it died before the request was made
        os.kill(os.getpid(), sig)
    return True


class CpuLatencyRequest:
    """Holds a PM QoS CPU latency request of ``latency_us`` (0: the shallowest idle state) until ``close()``.

    ``active`` says whether it is held; ``note`` says why not, in one line, when it is not. A negative latency
    makes no request (``realtime.cpu_latency_us = -1``)."""

    def __init__(self, latency_us: int, path: str = CPU_DMA_LATENCY) -> None:
        self.latency_us = int(latency_us)
        self._fd: int | None = None
        self.note = ""
        if self.latency_us < 0:
            return
        try:
            fd = os.open(path, os.O_WRONLY)
        except OSError as exc:
            self.note = (f"CPU latency request ({self.latency_us} us) not made: {path}: {exc.strerror}; wake-ups "
                         "from idle may be late by up to milliseconds (realtime.cpu_latency_us)")
            return
        try:
            os.write(fd, struct.pack("<i", self.latency_us))
        except OSError as exc:
            os.close(fd)
            self.note = f"CPU latency request ({self.latency_us} us) refused by {path}: {exc.strerror}"
            return
        self._fd = fd

    @property
    def active(self) -> bool:
        return self._fd is not None

    def close(self) -> None:
        """Withdraw the request (closing the file withdraws it; so does the process's exit)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> CpuLatencyRequest:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class NiceRequest:
    """Sets the nice value of every thread of this process to ``nice`` until ``close()``, which puts back each
    thread's own; threads and processes started meanwhile inherit it (Linux keeps a nice value per thread).

    ``active`` says whether it was applied; ``note`` says why not, in one line. ``nice = 0`` changes nothing
    (``realtime.nice``); a value above a thread's present one is never applied (that would lower a priority
    the user gave)."""

    def __init__(self, nice: int) -> None:
        self.nice = int(nice)
        self._previous: dict[int, int] = {}
        self.note = ""
        if self.nice == 0:
            return
        for tid in _thread_ids():
            try:
                old = os.getpriority(os.PRIO_PROCESS, tid)
                if old > self.nice:
                    os.setpriority(os.PRIO_PROCESS, tid, self.nice)
                    self._previous[tid] = old
            except ProcessLookupError:  # the thread has ended meanwhile
                continue
            except OSError as exc:
                self.note = (f"nice {self.nice} not set: {exc.strerror} (needs root, CAP_SYS_NICE or RLIMIT_NICE); "
                             "the run's processes share the cores equally with any other load (realtime.nice)")
                self.close()
                return

    @property
    def active(self) -> bool:
        return bool(self._previous)

    def close(self) -> None:
        """Put every thread changed back to its own value (raising a nice value needs no privilege)."""
        for tid, old in self._previous.items():
            with contextlib.suppress(OSError):
                os.setpriority(os.PRIO_PROCESS, tid, old)
        self._previous = {}

    def __enter__(self) -> NiceRequest:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _thread_ids() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # no procfs: the calling thread only
        return [0]


def current_cpu_latency_us(path: str = CPU_DMA_LATENCY) -> int | None:
    """The latency the kernel now grants (the smallest request held, machine-wide; 2000000000 for none), None
    where it cannot be read."""
    try:
        with open(path, "rb") as fh:
            data = fh.read(4)
    except OSError:
        return None
    return struct.unpack("<i", data)[0] if len(data) == 4 else None


def lock_memory() -> list[str]:
    """``mlockall`` for the calling process; notes on what was not done."""
    mlockall = getattr(libc(), "mlockall", None)
    if mlockall is None:
        return ["memory not locked (no mlockall on this OS)"]
    if mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        return [f"memory not locked (mlockall: {os.strerror(ctypes.get_errno())}); a page fault can delay a tick "
                "(realtime.lock_memory)"]
    return []
