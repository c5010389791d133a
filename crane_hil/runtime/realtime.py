"""Real-time hygiene for the control loop on Linux, each step best-effort (README "Timing policy").

* SCHED_FIFO priority (``os.sched_setscheduler``), with SCHED_RESET_ON_FORK so no child inherits
  it;
* CPU affinity: the loop is pinned to the last CPU, so on a 2-core machine the first stays free for
  everything else (an emulator, the recorder's writer thread inherits the pin but sleeps);
* memory locked (``mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)`` through ctypes: pages stay
  resident once touched, without faulting the whole address space in at once);
* the garbage collector frozen (start-up heap out of its passes) and disabled while the loop runs.

A real-time priority thread that spins starves every ordinary process on its CPU. Nothing in the
loop spins under SCHED_FIFO: :func:`loop_clock` gives a clock that sleeps all the way to each
deadline when the priority was obtained (the kernel wakes a FIFO thread promptly; the spin of
:class:`~crane_hil.clock.MonotonicClock` is for ordinary priority), the Dynamixel driver blocks in
``select`` while it waits for a reply, and the kernel's RT throttling (95 % by default) is left on.
``--no-rt`` skips all of it. Nothing here is needed for a test to pass.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
from dataclasses import dataclass, field

from crane_hil.clock import MonotonicClock

#: SCHED_FIFO priority of the loop (1..99): above every ordinary task, below the threaded interrupt
#: handlers (50), so the serial adapter's interrupts are served before the loop
FIFO_PRIORITY = 40
_MCL_CURRENT, _MCL_FUTURE, _MCL_ONFAULT = 1, 2, 4


@dataclass
class RealtimeReport:
    """What :func:`enter_realtime` obtained; :meth:`line` says it in one line."""

    priority: str = "not tried"
    affinity: str = "not tried"
    memory: str = "not tried"
    gc: str = "not tried"
    fifo: bool = False
    _gc_was_enabled: bool = field(default=True, repr=False)

    def line(self) -> str:
        return (f"real-time: priority {self.priority}; CPU affinity {self.affinity}; "
                f"memory {self.memory}; garbage collector {self.gc}")

    def as_dict(self) -> dict[str, str | bool]:
        return {
            "priority": self.priority,
            "affinity": self.affinity,
            "memory": self.memory,
            "gc": self.gc,
            "fifo": self.fifo,
        }


def set_fifo_priority(priority: int = FIFO_PRIORITY) -> str | None:
    """SCHED_FIFO for the calling thread; None when obtained, else why not (one phrase)."""
    if not hasattr(os, "sched_setscheduler"):
        return "not available on this platform"
    policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
    try:
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    except PermissionError:
        return "not permitted (needs CAP_SYS_NICE or an rtprio limit: ulimit -r)"
    except OSError as exc:
        return f"refused ({exc.strerror or exc})"
    return None


def set_normal_priority() -> None:
    """Back to SCHED_OTHER for the calling thread (best-effort)."""
    if hasattr(os, "sched_setscheduler"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def pin_last_cpu() -> str:
    """Pin the calling thread (and the threads it starts later) to the last CPU; says how."""
    if not hasattr(os, "sched_setaffinity"):
        return "not available on this platform"
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        return f"left as is (one CPU: {cpus})"
    try:
        os.sched_setaffinity(0, {cpus[-1]})
    except OSError as exc:
        return f"refused ({exc.strerror or exc})"
    return f"pinned to CPU {cpus[-1]} of {cpus} (the others stay free)"


def _lock_memory() -> str:
    name = ctypes.util.find_library("c")
    if name is None:
        return "not locked (no libc found)"
    libc = ctypes.CDLL(name, use_errno=True)
    for flags, how in (
        (_MCL_CURRENT | _MCL_FUTURE | _MCL_ONFAULT, "locked (mlockall, on fault)"),
        (_MCL_CURRENT | _MCL_FUTURE, "locked (mlockall)"),
    ):
        if libc.mlockall(flags) == 0:
            return how
        err = ctypes.get_errno()
        if err != 22:  # EINVAL: a kernel without MCL_ONFAULT; try without it
            return f"not locked ({os.strerror(err)}; raise ulimit -l)"
    return "not locked (mlockall refused)"


def enter_realtime(enabled: bool = True) -> RealtimeReport:
    """Apply every step (``enabled=False``: none, for ``--no-rt``); undo with
    :func:`leave_realtime`."""
    report = RealtimeReport()
    if not enabled:
        report.priority = report.affinity = report.memory = report.gc = "skipped (--no-rt)"
        return report
    why = set_fifo_priority()
    report.fifo = why is None
    report.priority = f"SCHED_FIFO {FIFO_PRIORITY}" if why is None else f"normal: SCHED_FIFO {why}"
    report.affinity = pin_last_cpu()
    report.memory = _lock_memory()
    gc.collect()
    gc.freeze()
    report._gc_was_enabled = gc.isenabled()
    gc.disable()
    report.gc = "frozen and disabled during the loop"
    return report


def leave_realtime(report: RealtimeReport) -> None:
    """Give the garbage collector back (priority and the rest end with the process)."""
    if report.gc.startswith("frozen") and report._gc_was_enabled:
        gc.enable()


def loop_clock(report: RealtimeReport | None) -> MonotonicClock:
    """The wall clock for the loop: no spin under SCHED_FIFO (it would starve the CPU's other
    tasks), the usual sleep-then-spin otherwise."""
    return MonotonicClock(spin_s=0.0 if report is not None and report.fifo else 200e-6)


__all__ = [
    "FIFO_PRIORITY",
    "RealtimeReport",
    "enter_realtime",
    "leave_realtime",
    "loop_clock",
    "set_fifo_priority",
    "set_normal_priority",
]
