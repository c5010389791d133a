"""``crane-hil doctor``: will a 2 ms loop hold on this host, and what to change if not.

It measures how late a loop that sleeps to absolute 2 ms deadlines wakes, with normal priority and
with SCHED_FIFO (when it can be had), and with ``--port`` checks the serial adapter's USB latency
timer. The verdict follows the timing policy (README "Timing policy"): the host is fit when the
typical tick is on time (p99 lateness at most half a period) and its worst freeze stays well inside
``safety.max_state_age`` (80 ms at the default watchdog, less two periods for the read in flight).
``--json`` prints one object. Exit 0 fit, 1 not fit or a port that is not there, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from crane_hil.cli.values import given
from crane_hil.errors import ConfigError, PortError

PERIOD = 0.002
#: a fit host: p99 lateness at most this, s (half a period)
P99_LIMIT_S = PERIOD / 2
#: ... and its worst lateness below this, s: the default max_state_age (80 ms) less two periods
MAX_LIMIT_S = 0.080 - 2 * PERIOD
#: the fewest wakes measured at each priority: a p99 of fewer is the worst of a handful (a
#: measurement of 1 ns had none and reported 0.0 us, "fit")
MIN_TICKS = 100
#: the shortest --seconds, s: MIN_TICKS periods at each of the two priorities
MIN_SECONDS = 2 * MIN_TICKS * PERIOD


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "doctor",
        help="check whether this host holds a 2 ms loop",
        description="Will a 2 ms control loop hold on this host, and what to change if not. "
        "Measures how late a loop wakes for 2 ms deadlines (p50, p99, p99.9, worst), at normal "
        "priority and with SCHED_FIFO when it can be had; with --port it also checks the serial "
        "adapter's USB latency timer. The verdict follows the timing policy: fit when p99 is at "
        "most 1 ms and the worst lateness stays below safety.max_state_age less two periods.",
    )
    p.add_argument("--port", type=given("--port", "a device path"),
                   help="also check this serial adapter's USB latency timer (default: none)")
    p.add_argument(
        "--seconds",
        type=float,
        default=10.0,
        help="measuring time, s, split between normal and real-time priority (default 10; "
        f"{MIN_SECONDS:g} <= S <= 3600: at least {MIN_TICKS} ticks at each priority)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def measure_lateness(seconds: float, period: float = PERIOD, spin_s: float = 200e-6) -> np.ndarray:
    """Lateness (s) of each wake of a loop sleeping to absolute deadlines t0 + k*period for
    ``seconds``; a wake a whole period late skips the passed deadlines, as the run's loop does."""
    from crane_hil.clock import MonotonicClock

    clock = MonotonicClock(spin_s=spin_s)
    t0 = clock.now()
    end = t0 + seconds
    late: list[float] = []
    k = 1
    while True:
        deadline = t0 + k * period
        if deadline > end:
            break
        clock.sleep_until(deadline)
        now = clock.now()
        late.append(now - deadline)
        k = max(k + 1, int((now - t0) / period) + 1)
    return np.asarray(late)


def lateness_us(late: np.ndarray) -> dict[str, float]:
    """p50/p99/p99.9/max of lateness in µs (one decimal)."""
    if late.size == 0:
        return {"p50": 0.0, "p99": 0.0, "p999": 0.0, "max": 0.0}
    p50, p99, p999 = np.percentile(late, [50, 99, 99.9]) * 1e6
    return {
        "p50": round(float(p50), 1),
        "p99": round(float(p99), 1),
        "p999": round(float(p999), 1),
        "max": round(float(late.max() * 1e6), 1),
    }


def _kernel() -> dict[str, object]:
    version = os.uname().version if hasattr(os, "uname") else ""
    try:
        realtime = Path("/sys/kernel/realtime").read_text().strip() == "1"
    except OSError:
        realtime = "PREEMPT_RT" in version
    try:
        isolated = Path("/sys/devices/system/cpu/isolated").read_text().strip()
    except OSError:
        isolated = ""
    # the CPU the run pins its loop to (runtime.realtime.pin_last_cpu): the last one it may use
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    loop_cpu = cpus[-1] if len(cpus) > 1 else None
    return {"preempt_rt": realtime, "isolated_cpus": isolated, "cpus": os.cpu_count(),
            "loop_cpu": loop_cpu, "loop_cpu_isolated": loop_cpu in cpu_list(isolated)}


def cpu_list(text: str) -> set[int]:
    """The CPUs of a kernel CPU list (``"2-3,5"``, as /sys/devices/system/cpu/isolated has it);
    empty for an empty or unreadable one."""
    out: set[int] = set()
    for part in text.split(","):
        first, _, last = part.strip().partition("-")
        if not first.isdigit() or (last and not last.isdigit()):
            continue
        out.update(range(int(first), int(last or first) + 1))
    return out


def verdict(
    normal: dict[str, float],
    fifo: dict[str, float] | None,
    fifo_note: str | None,
    kernel: dict[str, object],
    latency_timer_ms: int | None,
) -> tuple[bool, list[str], list[str]]:
    """(fit, reasons, advice) from the measured lateness (µs), the kernel facts and the USB
    latency timer (ms, None when not a USB serial port)."""
    best = fifo if fifo is not None else normal
    reasons, advice = [], []
    fit = True
    if best["p99"] > P99_LIMIT_S * 1e6:
        fit = False
        reasons.append(
            f"p99 lateness {best['p99'] / 1e3:.2f} ms > {P99_LIMIT_S * 1e3:.1f} ms: ticks are often late"
        )
    if best["max"] > MAX_LIMIT_S * 1e6:
        fit = False
        reasons.append(
            f"worst lateness {best['max'] / 1e3:.1f} ms > {MAX_LIMIT_S * 1e3:.0f} ms: a "
            "freeze that long stops a run (safety.max_state_age)"
        )
    if latency_timer_ms is not None and latency_timer_ms > 1:
        fit = False
        reasons.append(f"USB latency timer {latency_timer_ms} ms: every read waits for it")
    if fit:
        reasons.append(
            f"p99 {best['p99'] / 1e3:.2f} ms and worst {best['max'] / 1e3:.1f} ms late are "
            "inside the timing policy: a 2 ms loop holds, with skipped ticks counted"
        )
    if fifo is None:
        advice.append(
            f"SCHED_FIFO {fifo_note}: run as root, or grant it (setcap cap_sys_nice, or "
            "an rtprio limit: ulimit -r 40)"
        )
    if not kernel["preempt_rt"]:
        advice.append(
            "a PREEMPT_RT kernel (mainline since 6.12) cuts the worst case from ms to well under 1 ms"
        )
    if kernel.get("loop_cpu_isolated"):
        advice.append(
            f"CPU {kernel['loop_cpu']}, where the run pins its loop, is isolated: with a real "
            "adapter, --bus-wait spin takes each reply without the wake-up of a sleeping CPU "
            "(that core busy while it waits; not against crane-hil emulate on this host)"
        )
    elif not kernel["isolated_cpus"]:
        advice.append(
            "isolate a CPU for the loop (kernel options isolcpus=N nohz_full=N); the run "
            "pins itself to the last CPU"
        )
    if best["p999"] > PERIOD * 1e6:
        advice.append(
            "p99.9 beyond a period: expect a few skipped ticks per thousand (reported "
            "as missed_ticks); they do not stop a run"
        )
    if latency_timer_ms is not None and latency_timer_ms > 1:
        advice.append(
            "set the adapter's latency timer to 1 ms: echo 1 | sudo tee "
            "/sys/bus/usb-serial/devices/ttyUSBn/latency_timer"
        )
    return fit, reasons, advice


def _port_check(port: str) -> tuple[int | None, str]:
    from crane_hil.transport.dynamixel.bus import is_pseudo_terminal, usb_latency_timer_ms

    if not os.path.exists(port):  # a device error, exit 1
        raise PortError(f"--port {port}: no such device")
    if is_pseudo_terminal(port):
        return None, "a pseudo-terminal (an emulator): no USB latency timer"
    latency = usb_latency_timer_ms(port)
    if latency is None:
        return None, "not a USB serial adapter with a latency timer"
    return latency, f"USB latency timer {latency} ms" + (" (fine)" if latency <= 1 else " (set 1 ms)")


def run(args: argparse.Namespace) -> int:
    from crane_hil.runtime.realtime import set_fifo_priority, set_normal_priority

    if not (MIN_SECONDS <= args.seconds <= 3600):
        raise ConfigError(
            f"--seconds must be >= {MIN_SECONDS:g} and <= 3600 (at least {MIN_TICKS} ticks of "
            f"{PERIOD * 1e3:g} ms at each priority, which a p99 needs), got {args.seconds:g}"
        )
    latency_timer, port_text = (None, None)
    if args.port:
        latency_timer, port_text = _port_check(args.port)
    half = args.seconds / 2
    normal = lateness_us(measure_lateness(half))
    why = set_fifo_priority()
    fifo = None
    try:
        if why is None:
            fifo = lateness_us(measure_lateness(half, spin_s=0.0))  # no spin under SCHED_FIFO
    finally:
        if why is None:
            set_normal_priority()
    kernel = _kernel()
    fit, reasons, advice = verdict(normal, fifo, why, kernel, latency_timer)
    best = fifo if fifo is not None else normal
    result = {
        "verdict": "fit" if fit else "not fit",
        "period_ms": PERIOD * 1e3,
        "seconds": args.seconds,
        "lateness_us": best,
        "lateness_normal_us": normal,
        "lateness_fifo_us": fifo,
        "fifo": "obtained" if fifo is not None else why,
        "kernel": kernel,
        "port": {"path": args.port, "latency_timer_ms": latency_timer, "note": port_text}
        if args.port
        else None,
        "reasons": reasons,
        "advice": advice,
    }
    if args.json:
        print(json.dumps(result))
    else:

        def row(name: str, v: dict[str, float] | None) -> str:
            if v is None:
                return f"{name:<22} not measured (SCHED_FIFO {why})"
            return (
                f"{name:<22} p50 {v['p50']:8.1f}  p99 {v['p99']:8.1f}  p99.9 {v['p999']:8.1f}"
                f"  max {v['max']:9.1f} us"
            )

        print(
            f"lateness to {PERIOD * 1e3:g} ms deadlines, {args.seconds:g} s "
            f"({time.strftime('%Y-%m-%d %H:%M')}):"
        )
        print(row("normal priority", normal))
        print(row("SCHED_FIFO", fifo))
        if port_text:
            print(f"port {args.port}: {port_text}")
        print(f"verdict: {result['verdict']}: " + "; ".join(reasons))
        for line in advice:
            print(f"  advice: {line}")
    return 0 if fit else 1


__all__ = ["lateness_us", "measure_lateness", "verdict"]
