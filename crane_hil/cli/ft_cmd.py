"""``crane-hil ft read`` and ``crane-hil ft info``: talk to a DynPick force sensor directly.

``ft read`` prints tared samples, one line each: t [s] since the first sample, Fx Fy Fz [N],
Mx My Mz [N*m], and the saturated axes (``-`` if none). ``ft info`` prints the version text, the
sensitivities and where they came from, the filter setting, and the raw zero (mean raw counts at
rest). The sensor is on ``--port PATH`` (serial) or ``--can INTERFACE:CHANNEL``.
"""

from __future__ import annotations

import argparse
import sys

from crane_hil.cli.values import given, positive
from crane_hil.errors import ConfigError
from crane_hil.profiles.dynpick import AXES, DEFAULT_CAN_PROFILE, DEFAULT_SERIAL_PROFILE
from crane_hil.transport.dynpick.base import MAX_TIMEOUT_S


def register(subparsers: argparse._SubParsersAction) -> None:
    ft = subparsers.add_parser(
        "ft",
        help="read a DynPick force sensor (serial or CAN)",
        description="Talk to a WACOH DynPick force sensor directly, on a serial port (--port) "
        "or CAN (--can). 'ft read' prints tared samples, one line each: t (s) since the first "
        "sample, Fx Fy Fz (N), Mx My Mz (N*m) and the saturated axes ('-' if none). 'ft info' "
        "prints the version text, the sensitivities and where they came from, the filter setting "
        "and the raw zero (mean raw counts at rest).",
    )
    commands = ft.add_subparsers(dest="ft_command", metavar="{read,info}", parser_class=type(ft))
    read = commands.add_parser(
        "read", help="print tared samples in N and N*m",
        description="Print tared samples of a DynPick, one line each: t (s) since the first "
        "sample, Fx Fy Fz (N), Mx My Mz (N*m), and the saturated axes ('-' if none).")
    _sensor_arguments(read)
    read.add_argument("--n", type=int, default=10, help="samples to print (default 10)")
    read.add_argument(
        "--tare",
        type=int,
        default=100,
        metavar="N",
        help="average N samples at rest first (default 100; 0: nominal zero only)",
    )
    read.set_defaults(func=_read)
    info = commands.add_parser(
        "info", help="version, sensitivities and raw zero",
        description="Print a DynPick's version text, its sensitivities and where they came from "
        "(the sensor's own, or the profile's placeholders), the filter setting and the raw zero "
        "(mean raw counts at rest) against the nominal one.")
    _sensor_arguments(info)
    info.add_argument(
        "--samples", type=int, default=100, help="samples averaged for the raw zero (default 100)"
    )
    info.set_defaults(func=_info)
    ft.set_defaults(func=lambda args: _usage(ft))


def _sensor_arguments(parser: argparse.ArgumentParser) -> None:
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--port", type=given("--port", "a device path or URL"),
                       help="serial device or pyserial URL (e.g. /dev/ttyUSB0); "
                       "one of --port and --can is needed")
    where.add_argument(
        "--can", type=given("--can", "INTERFACE:CHANNEL"), metavar="INTERFACE:CHANNEL",
        help="CAN bus, e.g. socketcan:can0, pcan:PCAN_USBBUS1; one of --port and --can is needed"
    )
    parser.add_argument(
        "--baud", type=int, help="serial baud rate (default: the profile's, 921600)"
    )
    parser.add_argument(
        "--profile",
        type=given("--profile", "a profile name"),
        help=f"sensor profile (default {DEFAULT_SERIAL_PROFILE}, "
        f"or {DEFAULT_CAN_PROFILE} with --can)",
    )
    parser.add_argument(
        "--mode",
        choices=("pipelined", "stream"),
        default="pipelined",
        help="serial sampling: one request outstanding (default) or S/E streaming",
    )
    parser.add_argument(
        "--timeout", type=positive("--timeout", MAX_TIMEOUT_S, "s"), default=0.05,
        help=f"deadline of one sample, s, at most {MAX_TIMEOUT_S:g} (default 0.05)",
    )


def _usage(parser: argparse.ArgumentParser) -> int:
    parser.print_usage(sys.stderr)
    return 2


def _open_sensor(args: argparse.Namespace):
    if args.can is not None:
        if args.baud is not None:
            raise ConfigError("--baud applies to --port only (the CAN bit rate is in the profile)")
        from crane_hil.transport.dynpick.can import DynPickCanSensor

        sensor = DynPickCanSensor(
            args.can, profile=args.profile or DEFAULT_CAN_PROFILE, timeout=args.timeout
        )
    else:
        from crane_hil.transport.dynpick.serial import DynPickSerialSensor

        sensor = DynPickSerialSensor(
            args.port,
            baud=args.baud,
            profile=args.profile or DEFAULT_SERIAL_PROFILE,
            mode=args.mode,
            timeout=args.timeout,
        )
    sensor.open()
    return sensor


def _read(args: argparse.Namespace) -> int:
    if args.n < 1:
        raise ConfigError(f"--n must be at least 1, got {args.n}")
    if args.tare < 0:
        raise ConfigError(f"--tare must be 0 or more samples, got {args.tare}")
    sensor = _open_sensor(args)
    try:
        if args.tare:
            sensor.tare(args.tare)
        print("# t[s]     Fx[N]     Fy[N]     Fz[N]    Mx[Nm]    My[Nm]    Mz[Nm]  saturated")
        t0 = None
        for _ in range(args.n):
            sample = sensor.read()
            t0 = sample.t if t0 is None else t0
            values = " ".join(f"{v:+9.3f}" for v in (*sample.force, *sample.torque))
            saturated = ",".join(a for a, s in zip(AXES, sample.saturated, strict=True) if s)
            print(f"{sample.t - t0:8.4f} {values}  {saturated or '-'}", flush=True)
    finally:
        sensor.close()
    return 0


def _info(args: argparse.Namespace) -> int:
    if args.samples < 1:
        raise ConfigError(f"--samples must be at least 1, got {args.samples}")
    sensor = _open_sensor(args)
    try:
        profile = sensor.profile
        if args.can is not None:
            print(f"bus: {args.can} (profile {profile.name}, {profile.can.bitrate} bit/s)")
            print("version: (no version query in the CAN layout)")
        else:
            print(f"port: {args.port} ({sensor.baud} baud, profile {profile.name})")
            print("version: " + (" | ".join(sensor.version.splitlines()) or "(no reply to V)"))
        sens = sensor.sensitivity
        if sensor.sensitivity_source == "sensor":
            source = "sensor (p command)"
        else:
            source = f"profile {profile.name}: {profile.sensitivity_origin}"
            if profile.sensitivity_placeholder:
                source += "; PLACEHOLDER figures, replace with the calibration sheet"
        print(
            "sensitivity: "
            + " ".join(f"{a} {s:.3f}" for a, s in zip(AXES[:3], sens[:3], strict=True))
            + " LSB/N; "
            + " ".join(f"{a} {s:.3f}" for a, s in zip(AXES[3:], sens[3:], strict=True))
            + " LSB/Nm"
        )
        print(f"sensitivity source: {source}")
        points = getattr(sensor, "filter_points", None)
        print(f"filter points: {points if points is not None else '(not reported)'}")
        sensor.tare(args.samples)
        zero = sensor.zero_counts
        print(
            f"raw zero (mean of {args.samples} samples): "
            + " ".join(f"{a} {z:.1f}" for a, z in zip(AXES, zero, strict=True))
        )
        print(
            "raw zero - nominal: "
            + " ".join(
                f"{a} {z - profile.zero_count:+.1f}" for a, z in zip(AXES, zero, strict=True)
            )
            + f" counts (datasheet band +-{profile.zero_tolerance})"
        )
    finally:
        sensor.close()
    return 0
