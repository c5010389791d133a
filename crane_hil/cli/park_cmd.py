"""``crane-hil park status|rest|off|reboot --port P``: what the arm's motors do now, and how to leave
it.

* ``status``: one row per motor: joint, ID, operating mode, torque, position (deg), Bus Watchdog
  (off, armed ms, TRIPPED), hardware error, and what the joint does: held, braking (a tripped
  watchdog in position control), limp (torque off, a hardware error, or a tripped watchdog in
  current control: Torque Enable still reads 1 there), or in current control. Changes nothing.
  A motor that does not answer while the others do (a cut cable or supply, a damaged line, a
  wrong ID) gets a row saying so, and one line on stderr names it and what to check (exit 1).
  ``rest`` and ``reboot`` refuse then, changing nothing (the arm's state is not known in full);
  ``off`` sends torque off to every motor, the silent one too, and says it is not confirmed.
* ``rest``: the servos' own position control carries the arm to ``stop.rest_posture_deg`` at
  ``stop.rest_speed_deg_s`` (Profile Velocity) and holds it there, torque on (IEC 60204-1 stop
  category 2; the rt-net ROS 2 driver also leaves its servos on). It does not switch torque off:
  the upright rest posture is a balance point, not a support. Its gravity torque is small but not
  zero (0.055 N m on J2 in the model), and it grows as the arm tips. The emulated arm, its gears'
  friction as modelled, creeps off it within seconds of a torque off and falls to 90 deg; a real
  one may stand until it is bumped. Cutting the power is a person's decision: support the arm,
  then ``park off --yes``, or switch the servos' supply off.
  It refuses, changing nothing, while a motor reports a hardware error (its joint has no torque
  until a reboot: ``park reboot``, or a power cycle of the servos).
  While it waits for the arm, park polls it with the run's real-time hygiene (``--no-rt`` skips
  it): the Bus Watchdog stays armed, and a host silent for longer stops the move halfway.
* ``off``: torque off now (category 0). The CRANE-X7's gears are back-drivable: unless the arm rests
  on something, **it falls**. Needs ``--yes``.
* ``reboot``: REBOOT (instruction 0x08) of each motor that reports a hardware error, one at a
  time, and of no other: such a motor's torque is off already (its own shutdown), while a
  healthy motor would drop the joint it holds. Each is pinged until it answers again
  (:data:`~crane_hil.transport.dynamixel.reboot.ANSWER_WITHIN_S`), then its error and torque
  are read back. The rebooted joint is limp (torque off), its RAM (Bus Watchdog included) at
  power-on values; ``park rest`` or ``run`` takes it from there. Exit 1 if one does not answer
  or reports its error again (the cause persists). No motor in error: nothing is sent.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from crane_hil.cli.help import exit_codes
from crane_hil.errors import ConfigError, MotorHardwareError, TransportError
from crane_hil.profiles.registers import operating_mode_name


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "park",
        help="show or end the arm's state after a run",
        description="Show what the arm's motors do now, and leave the arm safely. 'status' prints "
        "one row per motor (joint, ID, operating mode, torque, position in degrees, Bus Watchdog, "
        "hardware error) and changes nothing; a motor that does not answer while the others do "
        "gets a row saying so and one error line naming it (exit 1); 'rest' and 'reboot' refuse "
        "then, and 'off' sends torque off to it too, unconfirmed. 'rest' lets the servos' own "
        "position control carry "
        "the arm slowly to the rest posture (stop.rest_posture_deg at stop.rest_speed_deg_s) "
        "and holds it there, torque on (stop category 2: upright is a balance point, and with "
        "torque off the arm tips and falls; support it, then 'park off --yes'); it refuses while a motor "
        "reports a hardware error (that joint has no torque until the motor is rebooted: "
        "'park reboot', or a power cycle of the servos). 'off' switches torque off now "
        "(category 0): the CRANE-X7's gears are back-drivable, so unless the arm rests on "
        "something it falls; it needs --yes. 'reboot' reboots each motor that reports a "
        "hardware error (and no other: rebooting a healthy motor would drop the joint it holds), "
        "one at a time, waits until it answers again and reports its error before and after; "
        "the rebooted joint is then torque off (limp) and its RAM settings (Bus Watchdog "
        "included) are back at power-on values: 'park rest' takes the arm to rest, or 'run' "
        "starts the next run. With no motor in error it sends nothing.",
        epilog=exit_codes().replace(
            "a device, port or file error (one line on stderr says which)",
            "a device or port error, or (reboot) a rebooted motor that does not answer or\n"
            "       reports its hardware error again (the cause persists); one line on stderr",
        ),
    )
    parser.add_argument(
        "action",
        choices=("status", "rest", "off", "reboot"),
        help="status: read only; rest: move slowly to the rest posture and hold it there "
        "(torque on); off: torque off now (the arm falls; needs --yes); reboot: reboot the "
        "motors in hardware error (only those)",
    )
    parser.add_argument("--port", required=True, help="serial device, e.g. /dev/ttyUSB0")
    parser.add_argument("--baud", type=int, default=3_000_000, help="bps (default 3000000)")
    parser.add_argument("--yes", action="store_true", help="off: confirm that the arm may fall")
    parser.add_argument(
        "--config", type=Path, help="TOML file with a [stop] section (default: config/default.toml)"
    )
    parser.add_argument(
        "--no-rt",
        action="store_true",
        dest="no_rt",
        help="rest: poll the arm at normal priority (no SCHED_FIFO, CPU pin or memory lock)",
    )
    parser.set_defaults(func=run)


def _attach(port: str, baud: int):
    """The driver attached to ``port`` without changing the motors; one-line errors for no arm,
    wrong IDs and a busy port."""
    from crane_hil.profiles.motors import load_arm_profile
    from crane_hil.transport.dynamixel.bus import DynamixelArmBus
    from crane_hil.transport.dynamixel.scan import scan

    arm = load_arm_profile("crane_x7")
    bus = DynamixelArmBus(port, baud=baud, profile=arm)
    try:
        bus.attach()  # a motor that does not answer while others do: bus.silent_joints
    except TransportError as exc:
        if "busy" in str(exc) or "cannot open" in str(exc):
            raise
        found = {m.dxl_id: m.model_name for m in scan(port, baud, arm.ids)}
        expected = ", ".join(f"{j.name}={j.dxl_id}" for j in arm.joints)
        if not found:
            raise TransportError(
                f"no arm on {port}: none of the IDs {expected} answers at {baud} "
                f"bps (is the arm powered, the baud right?)"
            ) from None
        answering = ", ".join(f"{i} ({name})" for i, name in sorted(found.items()))
        raise TransportError(
            f"wrong motors on {port}: expected IDs {expected}; answering: {answering}; {exc}"
        ) from None
    return bus


def _watchdog(value: int) -> str:
    if value < 0:
        return "TRIPPED"
    return "off" if value == 0 else f"{value * 20} ms"


#: Operating Modes in which a stopped servo brakes (position control) rather than going free
_POSITION_MODES = (3, 4, 5)


def _joint_state(r) -> str:
    """What the joint does, from its registers: whether it carries its link or lets it fall.
    Torque Enable alone does not say it: after a Bus Watchdog trip it still reads 1, and in
    current control the stopped servo is then free (facts: a trip stops the servo; stopped, it
    goes limp in current control and brakes in position control)."""
    if r.hardware_error:
        return "limp (hardware error)"
    if not r.torque_enabled:
        return "limp (torque off)"
    if r.operating_mode in _POSITION_MODES:
        return "braking (watchdog)" if r.watchdog < 0 else "held"
    if r.watchdog < 0:
        return "limp (watchdog)"
    return "current control"


def _print_status(rows, silent=()) -> None:
    """The status table: ``rows`` (MotorStatus of the motors that answer) and a row for each
    joint of the arm profile ``silent`` (joint profiles) whose motor does not."""
    print(f"{'joint':<5} {'ID':>3}  {'mode':<12} {'torque':<6} {'pos deg':>8}  {'watchdog':<8} "
          f"{'hw_error':<8}  state")
    lines = {}
    for r in rows:
        lines[r.joint] = (
            f"{r.joint:<5} {r.dxl_id:>3}  {operating_mode_name(r.operating_mode):<12} "
            f"{'on' if r.torque_enabled else 'off':<6} {np.rad2deg(r.q):>8.1f}  "
            f"{_watchdog(r.watchdog):<8} 0x{r.hardware_error:02X}      {_joint_state(r)}"
        )
    for j in silent:
        lines[j.name] = (f"{j.name:<5} {j.dxl_id:>3}  {'?':<12} {'?':<6} {'?':>8}  {'?':<8} "
                         f"{'?':<8}  no answer (state unknown)")
    for name in sorted(lines, key=lambda name: int(name.lstrip("J"))):
        print(lines[name])


def _silent_error(bus, action: str) -> TransportError:
    """The one-line error for a motor that does not answer (``bus.silent_joints``)."""
    joints = [bus.arm.joints[i] for i in bus.silent_joints]
    named = ", ".join(f"{j.name} (ID {j.dxl_id})" for j in joints)
    expected = ", ".join(f"{j.name}={j.dxl_id}" for j in bus.arm.joints)
    done = {
        "status": "its state is unknown (the others' rows above)",
        "off": "torque off was sent to it too but could not be confirmed; the others are torque "
               "off (rows above)",
    }.get(action, f"park {action} refuses while the arm's state is not known in full; nothing "
                  "was changed")
    return TransportError(
        f"{named} {'does' if len(joints) == 1 else 'do'} not answer on {bus.port_name} while the "
        f"other motors do: {done}. Support the arm, check that motor's cable and power (or its "
        f"ID: expected IDs {expected}; crane-hil scan --port P lists those that answer)")


def _refuse_rest_with_hardware_errors(rows) -> None:
    """A motor in hardware error has no torque until a reboot: its joint cannot be carried to the
    rest posture, whose torque-off then no longer rests on zero gravity torque."""
    faulted = ", ".join(f"{r.joint} (ID {r.dxl_id}): 0x{r.hardware_error:02X}" for r in rows
                        if r.hardware_error)
    if faulted:
        raise MotorHardwareError(
            f"park rest: hardware error on {faulted}: that joint has no torque until the motor is "
            "rebooted, so the arm cannot be carried to the rest posture; nothing was changed. "
            "Support the arm, then crane-hil park reboot --port P (or power-cycle the servos, "
            "or park off --yes)")


def _reboot_faulted(bus, rows) -> int:
    """Reboot each motor of ``rows`` that reports a hardware error, one at a time; report each
    on stdout; MotorHardwareError (exit 1) naming those that did not come back clean."""
    faulted = [r for r in rows if r.hardware_error]
    if not faulted:
        print("crane-hil park: no motor reports a hardware error: nothing to reboot, nothing sent")
        return 0
    failed, answered = [], False
    for r in faulted:
        name = f"{r.joint} (ID {r.dxl_id})"
        outcome = bus.reboot(r.dxl_id)
        if not outcome.answered:
            print(f"{name}: rebooted, hardware error 0x{r.hardware_error:02X} before; no answer "
                  f"within {outcome.waited_s:.1f} s")
            failed.append(f"{name} does not answer {outcome.waited_s:.1f} s after its reboot")
            continue
        answered = True
        torque = "on" if outcome.torque_enabled else "off (limp)"
        print(f"{name}: rebooted, hardware error 0x{r.hardware_error:02X} before, "
              f"0x{outcome.hardware_error:02X} after; torque {torque}")
        if outcome.hardware_error:
            failed.append(f"{name} reports hardware error 0x{outcome.hardware_error:02X} again "
                          "after its reboot (the cause persists, e.g. still too hot or overloaded)")
    if answered:
        print("crane-hil park: a rebooted joint is torque off (limp) and its RAM settings (Bus "
              "Watchdog included) are back at power-on values"
              + ("" if failed else "; next: crane-hil park rest --port P takes the arm to rest, or "
                 "crane-hil run starts the next run"))
    if failed:
        raise MotorHardwareError(f"park reboot: {'; '.join(failed)}; support the arm (park status "
                                 "--port P shows it)")
    return 0


def run(args: argparse.Namespace) -> int:
    from crane_hil.config import load_config

    if args.action == "off" and not args.yes:
        raise ConfigError(
            "park off switches the torque off at once: the arm falls unless it "
            "rests on something; add --yes to confirm (or use park rest)"
        )
    cfg = load_config(args.config)
    bus = _attach(args.port, args.baud)
    try:
        if args.action == "status":
            _print_status(bus.status(), [bus.arm.joints[i] for i in bus.silent_joints])
            if bus.silent_joints:
                raise _silent_error(bus, "status")
            return 0
        if args.action == "off":  # needs no state: every motor gets it, a silent one too
            print("crane-hil park: torque off: the arm falls unless it rests on something", file=sys.stderr)
            silent = bus.silent_joints
            try:
                bus.disable_torque()
            except TransportError:
                if not silent:
                    raise
            _print_status(bus.status(), [bus.arm.joints[i] for i in silent])
            if silent:
                raise _silent_error(bus, "off")
            return 0
        if bus.silent_joints:
            raise _silent_error(bus, args.action)
        if args.action == "reboot":
            return _reboot_faulted(bus, bus.status())
        _refuse_rest_with_hardware_errors(bus.status())
        from crane_hil.model.robot import RobotModel
        from crane_hil.runtime.realtime import enter_realtime, leave_realtime, loop_clock
        from crane_hil.runtime.stopping import move_held

        q_rest = np.deg2rad(np.asarray(cfg.stop.rest_posture_deg, dtype=float))
        model = RobotModel.from_mjcf(mass_scale=cfg.model.mass_scale)
        print(
            f"crane-hil park: moving to the rest posture "
            f"({', '.join(f'{v:g}' for v in cfg.stop.rest_posture_deg)}) deg at "
            f"{cfg.stop.rest_speed_deg_s:g} deg/s",
            file=sys.stderr,
        )
        # the servos move on the wall clock and their Bus Watchdog stops them if this process is
        # silent for longer than it: poll as the run's loop does (README "Timing policy")
        rt = enter_realtime(enabled=not args.no_rt)
        print(f"crane-hil park: {rt.line()}", file=sys.stderr)
        try:
            move_held(
                bus, model, bus.arm, loop_clock(rt), cfg.stop, q_rest, np.deg2rad(cfg.stop.rest_speed_deg_s)
            )
        finally:
            leave_realtime(rt)
        # held, not switched off: see the module docstring (rest is a balance point)
        _print_status(bus.status())
        print("crane-hil park: the arm rests at the rest posture, held by the servos' position "
              "control (torque on). With torque off it would tip and fall: support it, then "
              "'crane-hil park off --yes' or switch the servos' supply off.", file=sys.stderr)
        return 0
    finally:
        bus.close()
