"""Bus-cycle benchmark on the emulator: the driver against bare dynamixel-sdk, and the loop rate
reached with wire-time emulation against the rate the wire allows.

Runs ``crane-hil emulate`` in a subprocess (so the emulator does not share the GIL with the SDK's
busy-wait) and prints one line per figure. Usage: ``python tools/bench_bus.py [--cycles N]``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import subprocess
import sys
import time

import dynamixel_sdk as sdk
import numpy as np

from crane_hil.transport.dynamixel.bus import DynamixelArmBus

IDS = (2, 3, 4, 5, 6, 7, 8)
BAUD = 3_000_000


@contextlib.contextmanager
def emulator(*options: str):
    proc = subprocess.Popen([sys.executable, "-m", "crane_hil", "emulate", "--no-ft", *options],
                            stdout=subprocess.PIPE, text=True)
    try:
        yield json.loads(proc.stdout.readline())["arm"]
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)


def driver_cycles(path: str, n: int, fast: bool) -> np.ndarray:
    bus = DynamixelArmBus(path, baud=BAUD, fast_sync_read=fast, timeout_margin_ms=30.0, period=0.1)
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
    port = sdk.PortHandler(path)
    port.openPort()
    port.setBaudRate(BAUD)
    ph = sdk.PacketHandler(2.0)
    write = sdk.GroupSyncWrite(port, ph, 102, 2)
    read = sdk.GroupSyncRead(port, ph, 126, 10)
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
            raise SystemExit(f"bare SDK read failed: {ph.getTxRxResult(comm)}")
    port.closePort()
    return out


def wire_cycle_s(fast: bool) -> float:
    """Sync Write (35 B) + Fast Sync Read (21 + 106 B) or Sync Read (21 + 7 x 21 B), 10 bit/B."""
    nbytes = 35 + 21 + (106 if fast else 147)
    return nbytes * 10 / BAUD


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=2000)
    args = parser.parse_args()
    n = args.cycles
    with emulator("--no-stuff") as path:   # the bare SDK's Fast Sync Read needs unstuffed replies
        for fast in (True, False):
            label = "fast sync read" if fast else "sync read"
            # interleave blocks so machine-load drift hits both sides alike
            block = max(n // 10, 1)
            drv_t, bare_t = [], []
            for _ in range(10):
                drv_t.append(driver_cycles(path, block, fast))
                bare_t.append(sdk_cycles(path, block, fast))
            drv, bare = np.median(np.concatenate(drv_t)), np.median(np.concatenate(bare_t))
            print(f"cycle ({label}): driver {drv * 1e6:.0f} us, bare dynamixel-sdk "
                  f"{bare * 1e6:.0f} us, ratio {drv / bare:.2f}")
    with emulator("--wire-time", "--baud", str(BAUD)) as path:
        for fast in (True, False):
            label = "fast sync read" if fast else "sync read"
            cycle = np.median(driver_cycles(path, n, fast))
            allowed = 1.0 / wire_cycle_s(fast)
            print(f"wire time at {BAUD} bps ({label}): loop {1 / cycle:.0f} Hz, wire allows "
                  f"{allowed:.0f} Hz, ratio {(1 / cycle) / allowed:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
