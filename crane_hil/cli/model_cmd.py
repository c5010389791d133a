"""``crane-hil model``: forward kinematics and mass figures of the arm model (sim/crane_x7.xml).

crane-hil model fk --deg Q1 ... Q7 [--json]
crane-hil model info [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from crane_hil.errors import ConfigError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "model",
        help="forward kinematics and masses of the arm model",
        description="Forward kinematics and mass figures of the arm model the controller uses "
        "(Pinocchio, built from sim/crane_x7.xml, the same file the MuJoCo plant loads).",
    )
    commands = parser.add_subparsers(dest="model_command", metavar="SUBCOMMAND")
    parser.set_defaults(func=_missing_subcommand, parser=parser)

    fk = commands.add_parser(
        "fk",
        help="TCP (impactor tip) pose for seven joint angles",
        description="Print the TCP (impactor tip) position (mm) and rotation in the base frame "
        "for seven joint angles in degrees, e.g. the start posture: --deg 0 -20 0 -90 0 -70 0.",
    )
    fk.add_argument(
        "--deg",
        nargs="*",
        metavar="Q",
        required=True,
        help="joint angles J1..J7 in degrees (seven numbers)",
    )
    fk.add_argument("--json", action="store_true", help="print one JSON object only")
    fk.set_defaults(func=_fk)

    info = commands.add_parser(
        "info",
        help="link masses and the TCP's operational mass along z",
        description="Print every link's mass, the mass the arm moves, and the TCP's "
        "operational-space mass along z at the start posture.",
    )
    info.add_argument("--json", action="store_true", help="print one JSON object only")
    info.set_defaults(func=_info)


def _missing_subcommand(args: argparse.Namespace) -> int:
    raise ConfigError("choose a sub-command: fk or info (see crane-hil model --help)")


def _parse_degrees(values: list[str]) -> np.ndarray:
    if len(values) != 7:
        raise ConfigError(f"--deg needs 7 joint angles in degrees (J1..J7), got {len(values)}")
    angles = []
    for index, text in enumerate(values, start=1):
        try:
            angle = float(text)
        except ValueError:
            angle = math.nan
        if not math.isfinite(angle):
            raise ConfigError(f"--deg: J{index} = {text!r} is not a finite number of degrees")
        angles.append(angle)
    return np.deg2rad(angles)


def _fk(args: argparse.Namespace) -> int:
    from crane_hil.model.robot import RobotModel

    q = _parse_degrees(args.deg)
    robot = RobotModel.from_mjcf()
    for i in range(7):
        if not robot.q_lower[i] <= q[i] <= robot.q_upper[i]:
            print(
                f"crane-hil model fk: warning: J{i + 1} = {np.rad2deg(q[i]):.3f} deg is outside its"
                f" limits [{np.rad2deg(robot.q_lower[i]):.3f}, {np.rad2deg(robot.q_upper[i]):.3f}]"
                " deg (computed anyway)",
                file=sys.stderr,
            )
    position, rotation = robot.fk(q)
    position_mm = position * 1000.0
    if args.json:
        print(json.dumps({"position_mm": position_mm.tolist(), "rotation": rotation.tolist()}))
        return 0
    print("TCP (impactor tip), base frame")
    print("position [mm]: " + "  ".join(f"{v:10.3f}" for v in position_mm))
    print("rotation (columns = tool x, y, z):")
    for row in rotation:
        print("  " + "  ".join(f"{v:+.6f}" for v in row))
    return 0


def _info(args: argparse.Namespace) -> int:
    from crane_hil.model.robot import START_POSTURE, RobotModel

    robot = RobotModel.from_mjcf()
    masses = robot.link_masses()
    operational = robot.operational_mass_z(START_POSTURE)
    start_deg = np.rad2deg(START_POSTURE).round(3).tolist()
    if args.json:
        print(
            json.dumps(
                {
                    "link_masses_kg": masses,
                    "total_moving_mass_kg": robot.total_moving_mass,
                    "start_posture_deg": start_deg,
                    "operational_mass_z_kg": {
                        "point_mass": operational.point_mass,
                        "task_mass": operational.task_mass,
                    },
                }
            )
        )
        return 0
    print(f"model: {robot.mjcf_path}")
    print("link masses [kg]:")
    for name, mass in masses.items():
        print(f"  {name:<18s} {mass:8.4f}")
    print(f"total moving mass (J1 onward) [kg]: {robot.total_moving_mass:.4f}")
    print(f"TCP operational mass along z at the start posture {start_deg} deg:")
    print(f"  1 / (J M^-1 J^T)[z,z]   = {operational.point_mass:.4f} kg  (point force along z)")
    print(f"  ((J M^-1 J^T)^-1)[z,z]  = {operational.task_mass:.4f} kg  (other task axes held)")
    return 0
