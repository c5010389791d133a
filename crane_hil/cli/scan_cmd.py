"""``crane-hil scan``: ping the Dynamixel IDs on a port and print one row per motor found.

Columns: ID, model (number and name), firmware, operating mode, torque, temperature [degC], input
voltage [V], Hardware Error Status (hex, 0x00 = fine).
"""

from __future__ import annotations

import argparse

from crane_hil.cli.help import exit_codes
from crane_hil.errors import ConfigError
from crane_hil.profiles.registers import operating_mode_name


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "scan",
        help="list the Dynamixel motors on a port",
        description="Ping the Dynamixel IDs on a port (Protocol 2.0) and print one row per motor "
        "that answers: ID, model number and name, firmware, operating mode, torque, temperature "
        "(degC), input voltage (V) and the Hardware Error Status (hex; 0x00 = no error). Nothing "
        "is written to the motors.",
        epilog=exit_codes("1    no motor answered, or the port cannot be opened"),
    )
    parser.add_argument("--port", required=True, help="serial device, e.g. /dev/ttyUSB0")
    parser.add_argument("--baud", type=int, default=3_000_000, help="bps (default 3000000)")
    parser.add_argument("--ids", default="0-252", help="IDs to ping: '2-8', '2,3,9' or '0-252' (default)")
    parser.set_defaults(func=run)


def parse_ids(text: str) -> list[int]:
    """'2-8' / '2,3,9' / '0-4,9' -> sorted IDs in 0..252; ConfigError otherwise."""
    ids: set[int] = set()
    try:
        for part in filter(None, (p.strip() for p in text.split(","))):
            lo, _, hi = part.partition("-")
            a, b = int(lo), int(hi) if hi else int(lo)
            if not 0 <= a <= b <= 252:
                raise ValueError
            ids.update(range(a, b + 1))
    except ValueError:
        raise ConfigError(f"--ids {text!r}: expected IDs in 0..252 like '2-8' or '2,3,9'") from None
    if not ids:
        raise ConfigError(f"--ids {text!r}: no IDs given")
    return sorted(ids)


def run(args: argparse.Namespace) -> int:
    from crane_hil.transport.dynamixel.scan import scan

    motors = scan(args.port, args.baud, parse_ids(args.ids))
    if not motors:
        print(f"no Dynamixel motor answered on {args.port} at {args.baud} bps")
        return 1
    header = (
        f"{'ID':>3}  {'model':<18} {'fw':>3}  {'mode':<12} {'torque':<6} {'temp':>5} {'volt':>5}  hw_error"
    )
    print(header)
    for m in motors:
        model = f"{m.model_number} {m.model_name}"
        mode = operating_mode_name(m.operating_mode)
        print(
            f"{m.dxl_id:>3}  {model:<18} {m.firmware:>3}  {mode:<12} "
            f"{'on' if m.torque_enabled else 'off':<6} {m.temperature_c:>5.0f} "
            f"{m.input_voltage_v:>5.1f}  0x{m.hardware_error:02X}"
        )
    return 0
