"""Bus-cycle benchmark on the emulator: the driver against bare dynamixel-sdk, the loop rate
reached with wire-time emulation against the rate the wire allows, and a 1 kHz run.

Runs ``crane-hil emulate`` in a subprocess (so the emulator does not share the GIL with the SDK's
busy-wait), on the first CPU as it places itself, and then pins its own process to the last CPU,
where ``crane-hil run`` puts the loop: both the driver and the bare SDK are timed where the loop
runs. It prints one line per figure:

* the driver's bus cycle (Sync Write + Fast Sync Read, and + Sync Read) against the bare
  dynamixel-sdk doing the same packets to the same motors, alternating cycle by cycle
  (target <= 1.15x); the Fast Sync Read twice, the driver waiting for each reply as it does by
  default (blocking in select) and as the SDK does (spinning: ``loop.bus_wait = "spin"``);
* the loop rate with the emulator's wire-time emulation at 3 Mbps against what the wire allows;
* ``crane-hil run --port ... --period 0.001`` (pattern III, 8 s, with the emulated DynPick),
  as it runs by default and with ``--bus-wait spin``:
  whether it completed, the missed ticks at 1 kHz on the emulator (skipped deadlines), the ticks
  without state or without a new force record, the tick compute, and the emulator's ground truth
  (peak contact impulse, force over 6-8 s) and reply latency.

Usage: ``python tools/bench_bus.py [--cycles N] [--no-khz]``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import dynamixel_sdk as sdk
import numpy as np

from crane_hil.profiles.motors import load_arm_profile
from crane_hil.recording.log import read_log
from crane_hil.runtime.realtime import pin_last_cpu
from crane_hil.transport.dynamixel.bus import DynamixelArmBus

ARM = load_arm_profile("crane_x7")
IDS = tuple(ARM.ids)
BAUD = 3_000_000


@contextlib.contextmanager
def emulator(*options: str, ft: bool = False):
    args = [sys.executable, "-m", "crane_hil", "emulate", *([] if ft else ["--no-ft"]), *options]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, text=True)
    try:
        paths = json.loads(proc.stdout.readline())
        yield paths if ft else paths["arm"]
    finally:
        stop_emulator(proc)


@contextlib.contextmanager
def pinned_where_the_loop_runs():
    """This process on the last CPU (after the emulator placed itself on the first), as
    ``crane-hil run`` pins its loop, and back on all of them after (the processes the bench
    starts later place themselves); one line says where."""
    cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    print(f"bench_bus: {pin_last_cpu()}", flush=True)
    try:
        yield
    finally:
        if cpus is not None:
            os.sched_setaffinity(0, cpus)


def stop_emulator(proc: subprocess.Popen, grace_s: float = 20.0) -> str:
    """SIGINT, then SIGKILL if it is still there after ``grace_s``: a benchmark never leaves an
    emulator behind at real-time priority. Returns what the emulator printed on stdout since."""
    proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        print(f"bench_bus: the emulator did not stop within {grace_s:g} s of SIGINT; killed",
              file=sys.stderr)
    return out or ""


def khz_run(*options: str) -> str:
    """One pattern-III run at 1 kHz against ``crane-hil emulate`` (arm and DynPick, wall clock),
    ``crane-hil run`` given ``options`` too: a one-line verdict with the missed ticks, the ticks
    without state, and the emulator's own figures: its ground truth (peak contact impulse, force
    over 6-8 s) and its reply latency."""
    with tempfile.TemporaryDirectory() as tmp:
        truth_path = Path(tmp) / "truth.mcap"
        log, summary_path = Path(tmp) / "khz.mcap", Path(tmp) / "khz.json"
        emu = subprocess.Popen(
            [sys.executable, "-m", "crane_hil", "emulate", "--log", str(truth_path)],
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            paths = json.loads(emu.stdout.readline())
            proc = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "crane_hil",
                    "run",
                    "--port",
                    paths["arm"],
                    "--ft-port",
                    paths["ft"],
                    "--pattern",
                    "III",
                    "--period",
                    "0.001",
                    "--log",
                    str(log),
                    "--summary",
                    str(summary_path),
                    *options,
                ],
                capture_output=True,
                text=True,
                timeout=300,
            )
        finally:
            out = stop_emulator(emu, grace_s=30.0)
        if not summary_path.exists():
            return f"did not run (exit {proc.returncode}): {proc.stderr.strip()[-300:]}"
        summary = json.loads(summary_path.read_text())
        last = out.strip().splitlines()[-1:] or ["{}"]
        latency = json.loads(last[0]).get("reply_latency_us")  # None: the emulator was killed
        truth = read_log(truth_path).messages("/sensor")
    t = np.array([m["t"] for m in truth])
    impulse = np.array([m["L"] for m in truth])[:, 2]
    force = np.linalg.norm(np.array([m["F"] for m in truth]), axis=1)
    in_run = t <= summary["ended_at_t"] + 0.01
    late = in_run & (t >= 6.0)
    loop = summary["loop"]
    deadlines = summary["ticks"] + loop["missed_ticks"]
    ended = "completed" if proc.returncode == 0 else f"stopped (exit {proc.returncode}): {summary['faults']}"
    return (
        f"{ended}; missed ticks at 1 kHz on the emulator {loop['missed_ticks']} of {deadlines} "
        f"deadlines ({100.0 * loop['missed_ticks'] / max(deadlines, 1):.1f} %, longest skip "
        f"{loop['longest_miss']}), ticks without state {loop['stale_ticks']}, without a new force "
        f"record {loop['stale_sensor_ticks']}; tick compute median "
        f"{summary['compute_median'] * 1e3:.2f} ms p99 {summary['compute_p99'] * 1e3:.2f} ms; "
        f"ground truth: max |L_z| {np.max(np.abs(impulse[in_run])):.2f} N*s, max |F| over 6-8 s "
        + (f"{np.max(force[late]):.2f} N" if late.any() else "- (ended before 6 s)")
        + (
            f"; emulator reply p50 {latency['p50']:.0f} us p99 {latency['p99']:.0f} us max "
            f"{latency['max'] / 1e3:.1f} ms"
            if latency
            else "; emulator reply latency unknown (it had to be killed)"
        )
    )


@contextlib.contextmanager
def armed_driver(path: str, fast: bool, **options):
    """The driver open on ``path``, one state read and torque on, as a loop has it; closed after."""
    bus = DynamixelArmBus(path, baud=BAUD, watchdog_ms=ARM.watchdog_ms, fast_sync_read=fast,
                          timeout_margin_ms=30.0, period=0.1, **options)
    with bus:
        bus.read_state()
        bus.enable_torque()
        yield bus


def driver_cycles(path: str, n: int, fast: bool) -> np.ndarray:
    """``n`` cycles of the driver alone (the wire-time figure)."""
    out = np.empty(n)
    with armed_driver(path, fast) as bus:
        zero = np.zeros(7)
        for k in range(n):
            t = time.perf_counter()
            bus.write_currents(zero)
            bus.read_state()
            out[k] = time.perf_counter() - t
    return out


class BareSdk:
    """The same cycle with bare dynamixel-sdk: a GroupSyncWrite of Goal Current and a
    GroupSyncRead of the driver's block (Realtime Tick .. Present Position, 16 bytes: the same
    bytes on the wire, so the ratio compares code, not packets), on a PortHandler of its own on the same port
    (the driver's lock is advisory; the SDK takes none), so it talks to the motors the driver
    has just set up (current mode, Bus Watchdog armed, torque on) and the emulator does the same
    work per packet for both."""

    def __init__(self, path: str, fast: bool) -> None:
        regs = ARM.registers
        self.port = sdk.PortHandler(path)
        self.port.openPort()
        self.port.setBaudRate(BAUD)
        ph = sdk.PacketHandler(2.0)
        self.write = sdk.GroupSyncWrite(self.port, ph, regs.goal_current.address,
                                        regs.goal_current.size)
        self.read = sdk.GroupSyncRead(self.port, ph, regs.timed_state.address,
                                      regs.timed_state.length)
        for i in IDS:
            self.write.addParam(i, [0, 0])
            self.read.addParam(i)
        self.fast = fast
        self.failures = 0

    def cycle(self) -> float:
        """One timed cycle, s; NaN for a reply the SDK's own timeout gave up on (a preempted
        emulator on a loaded host): not a cycle of the packets compared, so left out, counted."""
        t = time.perf_counter()
        self.write.txPacket()
        comm = self.read.fastSyncRead() if self.fast else self.read.txRxPacket()
        elapsed = time.perf_counter() - t
        if comm != sdk.COMM_SUCCESS:
            self.failures += 1
            self.port.clearPort()
            return float("nan")
        return elapsed

    def close(self) -> None:
        self.port.closePort()


def interleaved_cycles(path: str, n: int, fast: bool,
                       wait: str = "block") -> tuple[np.ndarray, np.ndarray, int]:
    """``n`` driver cycles (waiting for replies as ``wait`` says: loop.bus_wait) and ``n``
    bare-SDK cycles, alternating cycle by cycle (and which of the two goes first), so that the
    host's changes of speed, which here come within fractions of a second, hit both alike.
    Returns (driver s, bare s, bare cycles that timed out)."""
    drv, bare = np.empty(n), np.empty(n)
    with armed_driver(path, fast, wait=wait) as bus:
        other = BareSdk(path, fast)
        try:
            zero = np.zeros(7)
            for k in range(n):
                if k % 2:
                    bare[k] = other.cycle()
                t = time.perf_counter()
                bus.write_currents(zero)
                bus.read_state()
                drv[k] = time.perf_counter() - t
                if not k % 2:
                    bare[k] = other.cycle()
        finally:
            other.close()
    return drv, bare, other.failures


class CannedReplies:
    """Stands in for a port's reads and writes: every write queues ``reply``, reads take it.
    Both sides then run only their own code (framing, CRC, conversion), no waiting."""

    def __init__(self, reply: bytes) -> None:
        self.reply, self.pending = reply, b""

    def readPort(self, length):  # noqa: N802 - SDK API
        data, self.pending = self.pending[:length], self.pending[length:]
        return data

    def writePort(self, packet):  # noqa: N802 - SDK API
        self.pending = self.reply
        return len(packet)

    def serve(self, port) -> None:
        port.readPort, port.writePort = self.readPort, self.writePort


class _FrozenMonotonic:
    """The ``time`` module with ``monotonic`` standing still at ``at``."""

    def __init__(self, real, at: float) -> None:
        self._real, self._at = real, at

    def monotonic(self) -> float:
        return self._at

    def __getattr__(self, name):
        return getattr(self._real, name)


def code_cost(path: str, n: int) -> tuple[float, float]:
    """CPU of one Sync Write + Fast Sync Read of the driver and of the bare SDK, s, with the
    port's reads answered at once from a reply the emulator gave (:class:`CannedReplies`): what
    each side's own code costs, apart from how it waits."""
    with armed_driver(path, True, error_poll_period=1e9) as bus:  # no polls: the same packets
        zero = np.zeros(7)
        bus.write_currents(zero)
        reply = []
        read = bus._port.readPort
        bus._port.readPort = lambda length: reply.append(read(length)) or reply[-1]
        bus.read_state()
        canned = CannedReplies(b"".join(reply))
        # the canned reply's Realtime Tick stands still: on the host's clock it grows old and
        # the driver would rightly refuse it. Its check still runs, on a clock that stands still
        # too (the same arithmetic, the same cost)
        bus_module = sys.modules[DynamixelArmBus.__module__]
        frozen = time.monotonic()
        real_time = bus_module.time
        bus_module.time = _FrozenMonotonic(real_time, frozen)
        other = BareSdk(path, True)
        try:
            canned.serve(bus._port)
            canned.serve(other.port)
            costs = []
            for side in ("driver", "bare") * 5:  # interleaved blocks, the best of five each
                t = time.thread_time()
                for _ in range(n // 10):
                    if side == "driver":
                        bus.write_currents(zero)
                        bus.read_state()
                    else:
                        other.cycle()
                costs.append((side, (time.thread_time() - t) / (n // 10)))
        finally:
            bus_module.time = real_time
            other.close()
            del bus._port.readPort, bus._port.writePort  # the class's own again, for close()
    if other.failures:
        raise RuntimeError("bench_bus: the bare SDK did not take the canned reply")
    return (min(c for s, c in costs if s == "driver"), min(c for s, c in costs if s == "bare"))


def wire_cycle_s(fast: bool) -> float:
    """Sync Write (35 B) + Fast Sync Read (21 + 148 B) or Sync Read (21 + 7 x 27 B), 10 bit/B
    (16 bytes per motor: Realtime Tick .. Present Position)."""
    nbytes = 35 + 21 + (148 if fast else 189)
    return nbytes * 10 / BAUD


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=2000, help="cycles per figure (>= 10)")
    parser.add_argument("--no-khz", action="store_true", help="skip the 1 kHz run")
    args = parser.parse_args()
    if args.cycles < 10:
        parser.error(f"--cycles {args.cycles}: must be an integer >= 10")
    n = args.cycles
    # the bare SDK's Fast Sync Read needs unstuffed replies
    with emulator("--no-stuff") as path, pinned_where_the_loop_runs():
        for fast, wait in ((True, "block"), (True, "spin"), (False, "block")):
            label = ("fast sync read" if fast else "sync read") + (
                "; the driver spins as the SDK does, loop.bus_wait = spin" if wait == "spin" else
                "; the driver blocks, the default" if fast else "")
            drv_t, bare_t, failures = interleaved_cycles(path, n, fast, wait)
            drv, bare = np.median(drv_t), np.nanmedian(bare_t)
            target = "   target <= 1.15" if fast else ""
            print(
                f"cycle ({label}): driver {drv * 1e6:.0f} us, bare dynamixel-sdk "
                f"{bare * 1e6:.0f} us, ratio {drv / bare:.2f}{target}"
                + (f" ({failures} bare-SDK cycles timed out, left out)" if failures else "")
            )
        drv, bare = code_cost(path, n)
        print(f"own code per cycle (fast sync read, replies at once): driver {drv * 1e6:.1f} us "
              f"CPU, bare dynamixel-sdk {bare * 1e6:.1f} us, ratio {drv / bare:.2f}")
    with emulator("--wire-time", "--baud", str(BAUD)) as path, pinned_where_the_loop_runs():
        for fast in (True, False):
            label = "fast sync read" if fast else "sync read"
            cycle = np.median(driver_cycles(path, n, fast))
            allowed = 1.0 / wire_cycle_s(fast)
            print(
                f"wire time at {BAUD} bps ({label}): loop {1 / cycle:.0f} Hz, wire allows "
                f"{allowed:.0f} Hz, ratio {(1 / cycle) / allowed:.2f}"
            )
    if not args.no_khz:
        print(f"1 kHz pattern III on the emulator: {khz_run()}", flush=True)
        print(f"1 kHz pattern III on the emulator, --bus-wait spin: {khz_run('--bus-wait', 'spin')}",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
