"""``crane-hil emulate``: the CRANE-X7's seven Dynamixel motors (and the DynPick) on ptys.

One process owns the MuJoCo plant (arm + impactor + dummy). It prints one JSON line on stdout,
``{"arm": "/dev/pts/N", "ft": "/dev/pts/M"}``, then serves until SIGINT (exit 130) or SIGTERM
(exit 143), as ``crane-hil run`` does; when it stops it prints a second JSON line with its reply
latency, ``{"stopped": true, "replies": N, "reply_latency_us": {"p50": .., "p99": .., "max": ..}}``.
The arm rests at the start posture until the first torque enable; that moment is t = 0 of the run
clock, which ``--fault ... at=T`` and the ground-truth log (``--log PATH``) use.
Faults: ``--fault SPEC`` (repeatable), forms: drop:id=3,at=2.5,count=5 | corrupt:id=4,at=1.0 |
delay:ms=10,at=3 | hwerror:id=5,bits=0x20,at=4[,persist=1] | voltage:v=9.0,at=T | disconnect:at=T |
ft-silent:at=T | ft-freeze:at=T | ft-saturate:axis=2,at=T | ft-garble:at=T,count=N
(at = s since the first torque enable, tick = N Goal Current Sync Writes).
"""

from __future__ import annotations

import argparse
import gc
import json
import signal
import sys
import threading

from crane_hil.cli.help import Formatter, exit_codes
from crane_hil.cli.paths import file_name
from crane_hil.config.checks import Invalid
from crane_hil.config.schema import PlantConfig, checks
from crane_hil.emulator.faults import MAX_DELAY_MS
from crane_hil.errors import ConfigError

#: GIL switch interval of the emulator process, s: a thread woken by a request gets the
#: interpreter within this (Python's default, 5 ms, would let the log writer delay a reply by
#: more than a 2 ms control period)
SWITCH_INTERVAL = 2e-4

DESCRIPTION = """\
Emulate the CRANE-X7's seven Dynamixel motors (Protocol 2.0) and its DynPick force sensor on
pseudo-terminals, backed by one MuJoCo plant of the arm, the impactor and the dummy.

Once both are listening it prints one JSON line on stdout:

  {"arm": "/dev/pts/N", "ft": "/dev/pts/M"}

(no "ft" with --no-ft). Give those paths to the driver: crane-hil run --port /dev/pts/N --ft-port
/dev/pts/M. It then serves until you stop it: Ctrl-C (exit 130) or SIGTERM (exit 143). When it
stops it prints one more line, its replies and their latency:

  {"stopped": true, "replies": N, "reply_latency_us": {"p50": .., "p99": .., "max": ..}}

Nothing else goes to stdout (messages go to stderr).

The arm rests at the start posture until the first torque enable; that moment is t = 0 of the
run clock that --fault at=T and the ground-truth log (--log) use.

Fault forms for --fault (at = s since the first torque enable, tick = N Goal Current Sync
Writes):

  drop:id=3,at=2.5,count=5     corrupt:id=4,at=1.0        delay:ms=10,at=3
  hwerror:id=5,bits=0x20,at=4  voltage:v=9.0,at=T         deaf:id=4,every=2,at=T
  disconnect:at=T              ft-silent:at=T             ft-freeze:at=T
  ft-saturate:axis=2,at=T      ft-garble:at=T,count=N

Each kind takes only the keys of its form, each once, and at or tick (neither: at once,
before the first torque enable too); id is one of the arm's Dynamixel IDs (without it: any reply,
or for voltage every motor); count defaults to 1 (count=all: every reply from then on); ms is
at most """ + f"{MAX_DELAY_MS:g}." + """ A hwerror is cleared by a reboot of its motor unless it has
persist=1 (the cause stays, e.g. still too hot: the reboot latches the bits again). A deaf motor
misses every every-th register write meant for it from then on (every=1: all of them) and still
answers reads: a line that loses packets (with drop, both ways)."""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "emulate", help="emulate the arm bus (and force sensor) on ptys", description=DESCRIPTION,
        formatter_class=Formatter, epilog=exit_codes(
            "1    the bus emulator stopped on an error, or the ground-truth log failed",
            "143  terminated (SIGTERM)",
        ))
    parser.add_argument("--baud", type=int, default=3_000_000,
                        help="bps used for --wire-time (default 3000000)")
    parser.add_argument("--lockstep", action="store_true",
                        help="advance the physics by --period per Goal Current Sync Write")
    parser.add_argument("--wire-time", action="store_true",
                        help="delay replies by their wire time at --baud plus Return Delay Time")
    parser.add_argument("--no-stuff", action="store_true",
                        help="do not byte-stuff status packets")
    parser.add_argument("--period", type=float, default=0.002,
                        help="lock-step period and ground-truth sampling period, s "
                             "(default 0.002)")
    parser.add_argument("--dummy-stiffness", type=float, default=0.7, metavar="N/mm",
                        help="dummy stiffness, N/mm (default 0.7; 75 = ISO/TS 15066 hand)")
    parser.add_argument("--fault", action="append", default=[], metavar="SPEC",
                        help="inject a fault (repeatable), e.g. drop:id=3,at=2.5,count=5; "
                             "at = s since the first torque enable (default: none)")
    parser.add_argument("--no-ft", action="store_true", help="do not start the force sensor")
    parser.add_argument("--no-rt", action="store_true", dest="no_rt",
                        help="serve at normal priority (default: SCHED_FIFO below the driver's, on "
                             "the first CPU, when it can be had)")
    parser.add_argument("--log", metavar="PATH",
                        help="record the ground truth (plant and motors) to this MCAP file "
                             "(default: not recorded)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from crane_hil.emulator.dxl_bus import DynamixelBusEmulator, parse_fault
    from crane_hil.emulator.faults import SENSOR_KINDS, register_max_volts
    from crane_hil.profiles.motors import load_arm_profile
    from crane_hil.transport.dynamixel.bus import SDK_BAUDS

    if args.baud not in SDK_BAUDS:  # the driver talks only at these (and --wire-time divides)
        raise ConfigError(f"--baud {args.baud} is not a rate dynamixel-sdk accepts; allowed: "
                          f"{', '.join(map(str, SDK_BAUDS))}")
    arm_profile = load_arm_profile("crane_x7")  # the emulated arm's (DynamixelBusEmulator's default)
    max_volts = register_max_volts(arm_profile.registers.present_input_voltage)
    faults = tuple(parse_fault(spec, arm_profile.ids, max_volts) for spec in args.fault)
    # bounded as the run's keys are (one definition: the schema)
    for option, value, section, key in (
        ("--period", args.period, "loop", "period"),
        ("--dummy-stiffness", args.dummy_stiffness, "plant", "dummy_stiffness"),
    ):
        try:
            checks(section)[key](value)
        except Invalid as exc:
            raise ConfigError(f"{option} {value:g}: {exc} (as {section}.{key})") from None
    timestep = PlantConfig().timestep  # the emulated plant's step, as a run's default
    if args.period < timestep:  # as the run's loop.period >= plant.timestep
        raise ConfigError(
            f"--period {args.period:g}: must be >= plant.timestep = {timestep:g} s (as loop.period)"
        )
    file_name("--log", args.log)
    if args.no_ft and any(f.kind in SENSOR_KINDS for f in faults):
        raise ConfigError("ft-* faults need the force sensor; drop --no-ft")
    from crane_hil.sim.plant import MujocoClampPlant

    sys.setswitchinterval(SWITCH_INTERVAL)
    plant = MujocoClampPlant(dummy_stiffness=args.dummy_stiffness * 1000.0, timestep=timestep)
    truth = None
    if args.log:
        from crane_hil.emulator.truth import TruthLog

        truth = TruthLog(args.log, args.period, config={
            "dummy_stiffness": args.dummy_stiffness, "lockstep": args.lockstep,
            "wire_time": args.wire_time, "baud": args.baud,
            "faults": [f.describe() for f in faults], "time_base": "s since the first torque "
            "enable"})
    ft = None
    arm = DynamixelBusEmulator(plant, stuff_replies=not args.no_stuff, wire_time=args.wire_time,
                               baud=args.baud, lockstep=args.lockstep, period=args.period,
                               faults=faults, truth=truth,
                               sensor_faults=lambda fault: _sensor_fault(ft, fault))
    stop = threading.Event()
    stopped_by: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: (stopped_by.append(signum), stop.set()))
    if not (args.no_rt or args.lockstep):
        _serve_at_device_priority()
    paths = {"arm": arm.start()}
    try:
        if not args.no_ft:
            from crane_hil.emulator.dynpick_serial import DynPickSerialEmulator

            ft = DynPickSerialEmulator(plant)
            paths["ft"] = ft.start()
        # everything built so far lives as long as the process: keep it out of the collector's
        # full passes, which otherwise stop every thread for 10-30 ms now and then (a reply that
        # late makes the driver's read time out)
        gc.collect()
        gc.freeze()
        print(json.dumps(paths), flush=True)
        while not stop.wait(0.2):
            if arm.error is not None:
                print(f"crane-hil emulate: error: the bus emulator stopped: {arm.error}",
                      file=sys.stderr)
                return 1
    finally:
        arm.stop()
        latency = arm.reply_latency()
        print(json.dumps({"stopped": True, "replies": latency.pop("n"), "reply_latency_us": latency}),
              flush=True)
        if ft is not None:
            ft.stop()
        if truth is not None:
            truth.close()
            if truth.error is not None:
                print(f"crane-hil emulate: error: ground-truth log {args.log}: {truth.error}",
                      file=sys.stderr)
    if truth is not None and truth.error is not None:
        return 1
    # stopped by a signal, as the shell reports it: 128 + the signal's number
    return 128 + stopped_by[0] if stopped_by else 0


def _serve_at_device_priority() -> None:
    """Real motors answer whatever the host does; an emulator sharing a loaded host with other
    processes should not be the first to stall. Its serving threads (started after this) inherit
    SCHED_FIFO just below the driver's and run on the first CPU, away from the driver's (the
    last). They block in select between packets; nothing in them spins. Best-effort: one line on
    stderr says what was obtained."""
    import os

    from crane_hil.runtime.realtime import FIFO_PRIORITY, set_fifo_priority

    why = set_fifo_priority(FIFO_PRIORITY - 5)
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if why is None and len(cpus) > 1:
        os.sched_setaffinity(0, {cpus[0]})
    got = f"SCHED_FIFO {FIFO_PRIORITY - 5} on CPU {cpus[0]}" if why is None and cpus else f"normal ({why})"
    print(f"crane-hil emulate: serving at {got}", file=sys.stderr)


def _sensor_fault(ft, fault) -> None:
    """Start an ``ft-*`` fault on the DynPick emulator (called from the bus thread)."""
    if ft is None:
        return
    kind = fault.kind.removeprefix("ft-")
    if kind == "saturate":
        ft.inject(kind, axis=fault.axis, level=fault.level)
    elif kind == "garble":
        ft.inject(kind, count=fault.count)  # math.inf for count=all
    else:
        ft.inject(kind)
