"""Bus-cycle benchmark on the emulator: the driver against bare dynamixel-sdk, the loop rate
reached with wire-time emulation against the rate the wire allows, and a 1 kHz run.

Runs ``crane-hil emulate`` in a subprocess (so the emulator does not share the GIL with the SDK's
busy-wait) and prints one line per figure:

* the driver's bus cycle (Sync Write + Fast Sync Read, and + Sync Read) against the bare
  dynamixel-sdk doing the same packets in the same run, interleaved in blocks (target <= 1.15x);
* the loop rate with the emulator's wire-time emulation at 3 Mbps against what the wire allows;
* ``crane-hil run --port ... --period 0.001`` (pattern III, 8 s, with the emulated DynPick):
  whether it completed, the missed ticks at 1 kHz on the emulator (skipped deadlines), the ticks
  without state or without a new force record, the tick compute, and the emulator's ground truth
  (peak contact impulse, force over 6-8 s) and reply latency.

Usage: ``python tools/bench_bus.py [--cycles N] [--no-khz]``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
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


def khz_run() -> str:
    """One pattern-III run at 1 kHz against ``crane-hil emulate`` (arm and DynPick, wall clock):
    a one-line verdict with the missed ticks, the ticks without state, and the emulator's own
    figures: its ground truth (peak contact impulse, force over 6-8 s) and its reply latency."""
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


def driver_cycles(path: str, n: int, fast: bool) -> np.ndarray:
    bus = DynamixelArmBus(path, baud=BAUD, watchdog_ms=ARM.watchdog_ms, fast_sync_read=fast,
                          timeout_margin_ms=30.0, period=0.1)
    out = np.empty(n)
    with bus:
        bus.read_state()
        bus.enable_torque()
        zero = np.zeros(7)
        for k in range(n):
            t = time.perf_counter()
            bus.write_currents(zero)
            bus.read_state()
            out[k] = time.perf_counter() - t
    return out


def sdk_cycles(path: str, n: int, fast: bool) -> np.ndarray:
    """The same cycle with bare dynamixel-sdk: a GroupSyncWrite of Goal Current and a
    GroupSyncRead of current/velocity/position, against the motors in the state the driver's
    cycles see (current mode, Bus Watchdog armed, torque on), so the emulator does the same work
    per packet for both (torque on and an armed watchdog cost it about 15 us per cycle here)."""
    regs = ARM.registers
    port = sdk.PortHandler(path)
    port.openPort()
    port.setBaudRate(BAUD)
    ph = sdk.PacketHandler(2.0)
    for i in IDS:  # what DynamixelArmBus.open() + enable_torque() leave
        ph.write1ByteTxRx(port, i, regs.operating_mode.address, 0)
        ph.write1ByteTxRx(port, i, regs.bus_watchdog.address, ARM.watchdog_counts)
        ph.write1ByteTxRx(port, i, regs.torque_enable.address, 1)
    write = sdk.GroupSyncWrite(port, ph, regs.goal_current.address, regs.goal_current.size)
    read = sdk.GroupSyncRead(port, ph, regs.state.address, regs.state.length)
    for i in IDS:
        write.addParam(i, [0, 0])
        read.addParam(i)
    out = np.empty(n)
    for k in range(n):
        t = time.perf_counter()
        write.txPacket()
        comm = read.fastSyncRead() if fast else read.txRxPacket()
        out[k] = time.perf_counter() - t
        if comm != sdk.COMM_SUCCESS:
            # a reply the SDK's own timeout gave up on (a preempted emulator on a loaded host):
            # the cycle is not a cycle of the packets compared, so it is left out and counted
            out[k] = np.nan
            BARE_FAILURES[0] += 1
            port.clearPort()
    for i in IDS:  # what DynamixelArmBus.close() leaves
        ph.write1ByteTxRx(port, i, regs.torque_enable.address, 0)
        ph.write1ByteTxRx(port, i, regs.bus_watchdog.address, 0)
    port.closePort()
    return out


#: bare-SDK cycles that failed (left out of its median, reported)
BARE_FAILURES = [0]


def wire_cycle_s(fast: bool) -> float:
    """Sync Write (35 B) + Fast Sync Read (21 + 106 B) or Sync Read (21 + 7 x 21 B), 10 bit/B."""
    nbytes = 35 + 21 + (106 if fast else 147)
    return nbytes * 10 / BAUD


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=2000)
    parser.add_argument("--no-khz", action="store_true", help="skip the 1 kHz run")
    args = parser.parse_args()
    n = args.cycles
    with emulator("--no-stuff") as path:  # the bare SDK's Fast Sync Read needs unstuffed replies
        for fast in (True, False):
            label = "fast sync read" if fast else "sync read"
            # interleave blocks so machine-load drift hits both sides alike
            block = max(n // 10, 1)
            drv_t, bare_t = [], []
            BARE_FAILURES[0] = 0
            for _ in range(10):
                drv_t.append(driver_cycles(path, block, fast))
                bare_t.append(sdk_cycles(path, block, fast))
            drv, bare = np.median(np.concatenate(drv_t)), np.nanmedian(np.concatenate(bare_t))
            target = "   target <= 1.15" if fast else ""
            print(
                f"cycle ({label}): driver {drv * 1e6:.0f} us, bare dynamixel-sdk "
                f"{bare * 1e6:.0f} us, ratio {drv / bare:.2f}{target}"
                + (f" ({BARE_FAILURES[0]} bare-SDK cycles timed out, left out)" if BARE_FAILURES[0] else "")
            )
    with emulator("--wire-time", "--baud", str(BAUD)) as path:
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
