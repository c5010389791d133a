"""``crane-hil emulate``: the CRANE-X7's seven Dynamixel motors (and the DynPick) on ptys.

One process owns the MuJoCo plant (arm + impactor + dummy). It prints exactly one JSON line on
stdout, ``{"arm": "/dev/pts/N", "ft": "/dev/pts/M"}``, then serves until SIGINT or SIGTERM (exit 0).
Faults: ``--fault SPEC`` (repeatable), forms: drop:id=3,at=2.5,count=5 | corrupt:id=4,at=1.0 |
delay:ms=10,at=3 | hwerror:id=5,bits=0x20,at=4 (at = s since start, or tick=N Goal Current writes).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

from crane_hil.errors import ConfigError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("emulate", help="emulate the arm bus (and force sensor) on ptys",
                                   description=__doc__.splitlines()[0])
    parser.add_argument("--baud", type=int, default=3_000_000,
                        help="bps used for --wire-time (default 3000000)")
    parser.add_argument("--lockstep", action="store_true",
                        help="advance the physics by --period per Goal Current Sync Write")
    parser.add_argument("--wire-time", action="store_true",
                        help="delay replies by their wire time at --baud plus Return Delay Time")
    parser.add_argument("--no-stuff", action="store_true",
                        help="do not byte-stuff status packets")
    parser.add_argument("--period", type=float, default=0.002, help="lock-step period, s")
    parser.add_argument("--dummy-stiffness", type=float, default=0.7, metavar="N/mm",
                        help="dummy stiffness, N/mm (default 0.7; 75 = ISO/TS 15066 hand)")
    parser.add_argument("--fault", action="append", default=[], metavar="SPEC",
                        help="inject a fault (repeatable), e.g. drop:id=3,at=2.5,count=5")
    parser.add_argument("--no-ft", action="store_true", help="do not start the force sensor")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from crane_hil.emulator.dxl_bus import DynamixelBusEmulator, parse_fault

    faults = tuple(parse_fault(spec) for spec in args.fault)
    if not args.period > 0:
        raise ConfigError(f"--period must be > 0 s, got {args.period}")
    if not args.dummy_stiffness > 0:
        raise ConfigError(f"--dummy-stiffness must be > 0 N/mm, got {args.dummy_stiffness}")
    from crane_hil.sim.plant import MujocoClampPlant

    plant = MujocoClampPlant(dummy_stiffness=args.dummy_stiffness * 1000.0)
    arm = DynamixelBusEmulator(plant, stuff_replies=not args.no_stuff, wire_time=args.wire_time,
                               baud=args.baud, lockstep=args.lockstep, period=args.period,
                               faults=faults)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    ft = None
    paths = {"arm": arm.start()}
    try:
        if not args.no_ft:
            try:
                from crane_hil.emulator.dynpick_serial import DynPickSerialEmulator
            except ModuleNotFoundError:
                DynPickSerialEmulator = None  # noqa: N806
            if DynPickSerialEmulator is not None:
                ft = DynPickSerialEmulator(plant)
                paths["ft"] = ft.start()
        print(json.dumps(paths), flush=True)
        while not stop.wait(0.2):
            if arm.error is not None:
                print(f"crane-hil emulate: error: the bus emulator stopped: {arm.error}",
                      file=sys.stderr)
                return 1
    finally:
        arm.stop()
        if ft is not None:
            ft.stop()
    return 0
