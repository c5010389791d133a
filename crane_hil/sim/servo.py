"""What a Dynamixel X servo's own controller does in its position modes, for the plant-backed
devices (the byte-level emulator and the simulated bus share it).

Modes (Operating Mode, register 11):

* 0, current: the host's Goal Current acts through an ideal current loop (not this module);
* 3, position: the PID output is a PWM duty (885 = 100 %), limited by Goal PWM (100); the motor is
  a DC motor on the supply, so its torque is ``tau_stall * duty - (tau_stall / w_no_load) * w``
  (the back-EMF gives the damping a voltage-driven servo has);
* 5, current-based position: the PID output is a current in Goal Current units (2.69 mA), limited by
  Goal Current (102), through an ideal current loop: ``tau = Kt * I``. Goal Current therefore
  bounds the torque the joint can put on whatever holds it.

The law (ROBOTIS e-Manual, "Position PID Gain"): ``u = KPP e + KPI sum(e) + KPD (e - e_prev)`` with
``KPP = P / 128``, ``KPI = I / 65536``, ``KPD = D / 16`` and ``e`` in pulses between the profile's
position trajectory and Present Position, once per control period; the sampling time is inside
the constants (the older e-Manual says so). Choices where nothing is published (UNVERIFIED):

* the control period is :data:`SERVO_PERIOD_S` (1 ms);
* in mode 5 the PID output is read in Goal Current LSB (2.69 mA);
* the profile moves the trajectory toward Goal Position at Profile Velocity (0.229 rpm per LSB;
  0 = a step); Profile Acceleration is not modelled;
* the integral stops growing while the output is limited (anti-windup; ROBOTIS names an anti-windup
  gain without giving it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: the servo's internal control period, s (not published; 1 ms taken)
SERVO_PERIOD_S = 0.001
#: PWM counts for 100 % duty (PWM Limit's range)
FULL_PWM = 885
CURRENT_MODE, VELOCITY_MODE, POSITION_MODE, EXTENDED_POSITION_MODE = 0, 1, 3, 4
CURRENT_BASED_POSITION_MODE, PWM_MODE = 5, 16
#: the modes whose own position control holds the arm
POSITION_MODES = (POSITION_MODE, EXTENDED_POSITION_MODE, CURRENT_BASED_POSITION_MODE)


@dataclass(frozen=True)
class Drive:
    """One motor's electrical side, at the output shaft, in the motor's own sense.

    kt: N*m/A; current_unit_a: A per Goal Current LSB; stall_torque_nm and no_load_speed_rad_s at
    the nominal supply (12 V); velocity_unit_rad_s: rad/s per Profile Velocity LSB.
    """

    kt: float
    current_unit_a: float
    stall_torque_nm: float
    no_load_speed_rad_s: float
    velocity_unit_rad_s: float
    counts_per_rad: float

    @classmethod
    def of(cls, motor, torque_constant: float | None = None) -> Drive:
        """The drive of a motor profile (:class:`crane_hil.profiles.motors.MotorProfile`: its
        units and its [drive] section); the torque constant is the joint's, if given. Raises
        ValueError for a profile without [drive]."""
        if not (math.isfinite(motor.stall_torque_nm) and math.isfinite(motor.no_load_speed_rad_s)):
            raise ValueError(f"{motor.key}: no [drive] section (stall torque, no-load speed)")
        return cls(
            kt=motor.torque_constant if torque_constant is None else torque_constant,
            current_unit_a=motor.current_unit_a,
            stall_torque_nm=motor.stall_torque_nm,
            no_load_speed_rad_s=motor.no_load_speed_rad_s,
            velocity_unit_rad_s=motor.velocity_unit_rad_s,
            counts_per_rad=1.0 / motor.position_unit_rad,
        )


@dataclass(frozen=True)
class PositionRegisters:
    """The registers the position law reads, raw counts (what the control table holds)."""

    mode: int
    goal_position: float
    p_gain: int
    i_gain: int
    d_gain: int
    goal_current: int
    goal_pwm: int
    profile_velocity: int


class PositionServo:
    """The position loop of one motor; call :meth:`start` when torque comes on."""

    def __init__(self, drive: Drive) -> None:
        self.drive = drive
        self.trajectory: float | None = None
        self._integral = 0.0
        self._previous_error: float | None = None
        #: the last output as a current, A (Present Current reads it)
        self.current_a = 0.0

    def start(self, present_counts: float) -> None:
        """Torque on (or a new mode): the trajectory starts at the present position."""
        self.trajectory = float(present_counts)
        self._integral = 0.0
        self._previous_error = None
        self.current_a = 0.0

    def torque(
        self, regs: PositionRegisters, present_counts: float, speed_rad_s: float, dt: float = SERVO_PERIOD_S
    ) -> float:
        """Motor torque, N*m (motor sense), for one control period of length ``dt``, s."""
        drive = self.drive
        if self.trajectory is None:
            self.start(present_counts)
        if regs.profile_velocity <= 0:
            self.trajectory = regs.goal_position
        elif self.trajectory != regs.goal_position:
            step = regs.profile_velocity * drive.velocity_unit_rad_s * drive.counts_per_rad * dt
            remaining = regs.goal_position - self.trajectory
            if abs(remaining) <= step:
                self.trajectory = regs.goal_position
            else:
                self.trajectory += step if remaining > 0 else -step
        error = self.trajectory - present_counts
        previous = error if self._previous_error is None else self._previous_error
        self._previous_error = error
        kpp, kpi, kpd = regs.p_gain / 128.0, regs.i_gain / 65536.0, regs.d_gain / 16.0
        output = kpp * error + kpi * (self._integral + error) + kpd * (error - previous)
        if regs.mode == CURRENT_BASED_POSITION_MODE:
            limit = abs(regs.goal_current)
            limited = -limit if output < -limit else limit if output > limit else output
            tau = drive.kt * limited * drive.current_unit_a
        else:
            limit = abs(regs.goal_pwm)
            limited = -limit if output < -limit else limit if output > limit else output
            tau = drive.stall_torque_nm * (limited / FULL_PWM - speed_rad_s / drive.no_load_speed_rad_s)
        if limited == output:  # anti-windup: no integration while the output is limited
            self._integral += error
        self.current_a = tau / drive.kt
        return tau
