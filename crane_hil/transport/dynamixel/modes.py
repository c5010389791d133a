"""Operating-mode switches of the Dynamixel driver: the hand-over to the servos' own position
control at the end of a run, and back to current control at the start of the next.

Operating Mode (11) is an EEPROM item, so it can change only with torque off, and the change
resets Profile Velocity/Acceleration, the gains and Goal Current/PWM (facts: stops-and-timing
sec. 1). Each switch is therefore one burst of Sync Writes (broadcast, no status packets, about
0.1 ms of wire each at 3 Mbps): torque off -> mode -> what the change reset -> goals -> torque on.
The torque-off window is the burst's duration (``last_switch_s``, a few ms from Python), too short
for the arm to fall measurably (from rest it drops g t^2 / 2: 0.1 mm of tool travel in 5 ms).
Register addresses come from the motor profiles; every motor of the arm must agree on them.

Why current-based position control (mode 5) and not position control (mode 3): Goal Current bounds
the current the position loop may use, i.e. the torque each joint can put on a person pushing the
arm away (Kt x Goal Current), independent of the supply voltage; in mode 3 only Goal PWM bounds
it, as a duty whose torque scales with the supply. Mode 5 also keeps Present Position multi-turn
(mode 3 folds it into one turn and limits goals to the position limits).
"""

from __future__ import annotations

import time

import numpy as np

from crane_hil.errors import TransportError
from crane_hil.profiles.motors import watchdog_counts
from crane_hil.profiles.registers import Register
from crane_hil.sim.servo import CURRENT_BASED_POSITION_MODE, CURRENT_MODE, POSITION_MODES
from crane_hil.transport.base import MotorStatus, PositionHold

HOLD_MODE = CURRENT_BASED_POSITION_MODE
#: largest step between the present posture and a hold's goal without a profile velocity, rad
#: (droop compensation adds up to a few degrees)
MAX_STEP_RAD = np.deg2rad(10.0)
#: attempts of a set-up Sync Read (mode, torque, goals) before it fails
READ_ATTEMPTS = 3
#: how many times each Sync Write of a hold goes out when some motor does not answer (its
#: ``unconfirmed`` joints): nothing can be read back from it, and on a line that loses packets a
#: half-done switch is the danger (the torque off lost, the rest taken: it stays in current
#: mode and drives the hold's Goal Current as its command). Each write is idempotent, so a
#: repeat costs only wire time (0.1 ms a packet at 3 Mbps); a loss rate p becomes p**3
UNCONFIRMED_SENDS = 3
#: bursts a hold sends at most to a motor that answers but reads back not holding (see hold())
HOLD_ATTEMPTS = 3


class ModeSwitcher:
    """The mode bursts of one :class:`~crane_hil.transport.dynamixel.bus.DynamixelArmBus`."""

    def __init__(self, bus) -> None:
        self.bus = bus
        self.arm = bus.arm
        #: duration of the last torque-off window, s (None before the first switch)
        self.last_switch_s: float | None = None
        #: the IDs whose Bus Watchdog the last hand-over found tripped in current control (the
        #: arm was limp until then), [] if none
        self.tripped_at_hand_over: list[int] = []
        #: the joints (indices, J1 = 0) the last hand-over left out: their motors report a
        #: hardware error (torque off until a reboot), and their Hardware Error Status values
        self.left_out: list[int] = []
        self.left_out_errors: list[int] = []

    # -- registers ---------------------------------------------------------------------------
    def register(self, name: str) -> Register:
        """The register ``name``; all motors of the arm must place it at the same address."""
        regs = [j.motor.registers[name] for j in self.arm.joints]
        if len({(r.address, r.size) for r in regs}) != 1:
            raise TransportError(f"register {name!r} differs between the arm's motors")
        return regs[0]

    def sync_write(self, name: str, values, ids: list[int] | None = None) -> None:
        """One Sync Write of ``values`` (raw, one per ID of ``ids``, default every motor of the
        arm) to register ``name``."""
        import dynamixel_sdk as sdk

        bus = self.bus
        reg = self.register(name)
        param: list[int] = []
        for dxl_id, value in zip(bus._ids if ids is None else ids, values, strict=True):
            param.append(dxl_id)
            param += reg.to_unsigned(int(value)).to_bytes(reg.size, "little")
        comm = bus._guard(bus._ph.syncWriteTxOnly, reg.address, reg.size, param, len(param))
        if comm != sdk.COMM_SUCCESS:
            raise bus._comm_failure(f"sync write of {name}", comm)

    def write_joints(self, name: str, values, joints: list[int], sends: int = 1) -> None:
        """Register ``name`` = ``values[i]`` (raw, one per joint of the arm) on the motor of each
        joint of ``joints`` (indices), in one Sync Write sent ``sends`` times (each is
        idempotent: a repeat is for a line that may lose one)."""
        ids = [self.bus._ids[i] for i in joints]
        for _ in range(sends):
            self.sync_write(name, [values[i] for i in joints], ids)

    def sync_read(self, name: str, ids: list[int] | None = None) -> list[int]:
        """Register ``name`` of the motors ``ids`` (default every motor of the arm), signed where
        the register is, in the order of ``ids``."""
        import dynamixel_sdk as sdk

        bus = self.bus
        reg = self.register(name)
        for _ in range(READ_ATTEMPTS):  # set-up reads: a late reply is worth one more try
            bus._settle()  # in a stop on a late bus: the late replies out of the way first
            comm, rows = bus._sync_read(reg.address, reg.size, fast=False, ids=ids)
            bus._in_flight = comm != sdk.COMM_SUCCESS
            if comm == sdk.COMM_SUCCESS:
                break
        if comm != sdk.COMM_SUCCESS:
            raise bus._comm_failure(f"sync read of {name}", comm)
        return [reg.to_signed(int.from_bytes(bytes(data), "little")) for data, _ in rows]

    def answering(self) -> tuple[list[int], list[int]]:
        """(joint indices, IDs) of the motors that answer: all but the bus's ``silent_joints``."""
        silent = self.bus.silent_joints
        joints = [i for i in range(len(self.bus._ids)) if i not in silent]
        return joints, [self.bus._ids[i] for i in joints]

    def status(self) -> list[MotorStatus]:
        """One row per motor that answers (the bus's ``silent_joints`` are left out)."""
        joints, ids = self.answering()
        modes = self.sync_read("operating_mode", ids)
        torque = self.sync_read("torque_enable", ids)
        watchdog = self.sync_read("bus_watchdog", ids)
        errors = self.sync_read("hardware_error_status", ids)
        counts = self.sync_read("present_position", ids)
        arm = self.arm
        rows = []
        for k, i in enumerate(joints):
            j = arm.joints[i]
            q = arm.directions[i] * (counts[k] - arm.zero_counts[i]) * arm.position_units[i]
            rows.append(MotorStatus(joint=j.name, dxl_id=j.dxl_id, operating_mode=modes[k],
                                    torque_enabled=bool(torque[k]), q=float(q), watchdog=watchdog[k],
                                    hardware_error=errors[k]))
        return rows

    def is_held(self) -> bool:
        """Every motor that answers torque-on in a position mode: a previous stop left the arm
        held."""
        _, ids = self.answering()
        modes = self.sync_read("operating_mode", ids)
        torque = self.sync_read("torque_enable", ids)
        return all(torque) and all(m in POSITION_MODES for m in modes)

    def clear_watchdog(self, ids: list[int] | None = None) -> None:
        """Bus Watchdog 0 on the motors ``ids`` (default every one): clears a trip (goals
        writable again) and disarms it."""
        ids = self.bus._ids if ids is None else ids
        self.sync_write("bus_watchdog", [0] * len(ids), ids)

    def arm_watchdog(self, ids: list[int] | None = None) -> None:
        ids = self.bus._ids if ids is None else ids
        if self.bus.watchdog_ms:
            self.sync_write("bus_watchdog", [watchdog_counts(self.bus.watchdog_ms)] * len(ids), ids)

    # -- the switches ------------------------------------------------------------------------
    def hold(self, hold: PositionHold) -> None:
        """Hand the arm to mode 5 holding ``hold.q`` (see the module docstring); an arm already
        held in mode 5 only gets its new goal, limits and gains, with no torque-off window.

        Motors that do not answer (``hold.unconfirmed``) are in the same Sync Writes (no status
        packet to lose) and left out of every read: their goal cannot be checked against their
        posture, nor their hold read back. Those of ``hold.left_alone`` are in no packet at all.
        """
        arm, bus = self.arm, self.bus
        sent = [i for i in range(len(bus._ids)) if i not in hold.left_alone]  # joints written
        read = [i for i in sent if i not in hold.unconfirmed]  # joints read (they answer)
        read_ids = [bus._ids[i] for i in read]
        goal = arm.directions * np.asarray(hold.q) / arm.position_units + arm.zero_counts
        if hold.torque is not None and hold.p_gain > 0:
            stiffness = np.array(
                [j.motor.position_stiffness(hold.p_gain, j.torque_constant) for j in arm.joints]
            )
            goal = goal + arm.directions * np.asarray(hold.torque) / stiffness / arm.position_units
        goal_counts = np.rint(goal).astype(np.int64)
        limit = np.minimum(
            np.rint(np.asarray(hold.current_limit) / arm.current_units), arm.current_limit_counts
        ).astype(np.int64)
        speed_limit = [j.motor.defaults.get("velocity_limit", 1023) for j in arm.joints]
        speed = [
            min(int(round(hold.profile_velocity / u)), lim)
            for u, lim in zip(arm.velocity_units, speed_limit, strict=True)
        ]
        present_counts = np.asarray(self.sync_read("present_position", read_ids), dtype=float)
        jump = np.max(np.abs(goal[read] - present_counts)) * float(np.max(arm.position_units))
        if hold.profile_velocity <= 0 and jump > MAX_STEP_RAD:
            raise TransportError(
                f"{bus.port_name}: refusing a hold {np.rad2deg(jump):.1f} "
                f"deg from the present posture without a profile velocity"
            )
        already = bus.held and all(m == HOLD_MODE for m in self.sync_read("operating_mode", read_ids))
        watchdog = self.sync_read("bus_watchdog", read_ids)
        self.tripped_at_hand_over = (
            [] if already else [i for i, v in zip(read_ids, watchdog, strict=True) if v < 0]
        )

        def burst(joints: list[int], switch: bool, sends: int) -> None:
            """The hold's Sync Writes to the motors of ``joints`` (indices), each ``sends``
            times; ``switch``: with the mode change around them (torque off ... torque on)."""
            def write(name: str, values) -> None:
                self.write_joints(name, values, joints, sends)

            start = time.perf_counter()
            if switch:
                # torque off before the watchdog is cleared: a tripped motor in current control
                # may still hold its last Goal Current, which must not act again once cleared
                write("torque_enable", [0] * n)
            write("bus_watchdog", [0] * n)  # clear_watchdog: a tripped watchdog refuses goals
            if switch:
                write("operating_mode", [HOLD_MODE] * n)
            # what the mode change reset, then the goals
            write("position_p_gain", [hold.p_gain] * n)
            write("position_i_gain", [hold.i_gain] * n)
            write("position_d_gain", [hold.d_gain] * n)
            write("profile_acceleration", [0] * n)
            write("profile_velocity", speed)
            write("goal_current", limit)
            write("goal_position", goal_counts)
            if switch:
                write("torque_enable", [1] * n)
                if joints is sent:
                    self.last_switch_s = time.perf_counter() - start
            if bus.watchdog_ms:  # arm_watchdog
                write("bus_watchdog", [watchdog_counts(bus.watchdog_ms)] * n)

        n = len(bus._ids)
        burst(sent, switch=not already, sends=UNCONFIRMED_SENDS if hold.unconfirmed else 1)
        # a motor that answers but took only part of the burst (a write lost on the way: the read
        # back says so) gets the burst again, alone, each write UNCONFIRMED_SENDS times, up to
        # HOLD_ATTEMPTS bursts in all: a lost packet must not make the stop cut the power of an arm
        # the servos can hold
        for attempt in range(HOLD_ATTEMPTS):
            modes = self.sync_read("operating_mode", read_ids)
            torque = self.sync_read("torque_enable", read_ids)
            goals = self.sync_read("goal_position", read_ids)
            errors = self.sync_read("hardware_error_status", read_ids)
            took = [m == HOLD_MODE and bool(t) and g == goal_counts[i]
                    for i, m, t, g in zip(read, modes, torque, goals, strict=True)]
            # a motor in shutdown (Hardware Error Status set) refuses torque until it is rebooted:
            # it is left out of the check and stays as its servo put it; any other one must take
            wrong = [i for i, ok, e in zip(read, took, errors, strict=True) if not ok and not e]
            if not wrong or attempt == HOLD_ATTEMPTS - 1:
                break
            bus.stats["hold_resends"] += 1
            # the mode change again only where it is missing: a held motor that lost only its
            # new goal keeps holding while it gets it
            state = {i: (m, t) for i, m, t in zip(read, modes, torque, strict=True)}
            switch = not already or any(state[i] != (HOLD_MODE, 1) for i in wrong)
            burst(wrong, switch=switch, sends=UNCONFIRMED_SENDS)
        if wrong:
            raise TransportError(
                f"{bus.port_name}: hand-over to position control did not take on "
                f"{', '.join(arm.joints[i].name for i in wrong)} after {HOLD_ATTEMPTS} bursts "
                "(mode, torque or goal read back wrong)"
            )
        if not any(took):
            raise TransportError(f"{bus.port_name}: hand-over to position control: every "
                                 "motor that answers reports a hardware error (torque off until "
                                 "a reboot: crane-hil park reboot)")
        faulted = [(i, e) for i, ok, e in zip(read, took, errors, strict=True) if not ok and e]
        self.left_out = [i for i, _ in faulted]
        self.left_out_errors = [e for _, e in faulted]

    def to_current(self, current: np.ndarray) -> None:
        """Take a held arm back to current control with ``current`` (A, (7,)) as the first goal:
        torque off -> mode 0 -> Goal Current (the change reset it to Current Limit) -> torque
        on. A motor that reads back otherwise (mode, torque or that goal: a write lost on the way)
        gets the switch again, alone, each write UNCONFIRMED_SENDS times, up to HOLD_ATTEMPTS
        switches in all."""
        arm, bus, n = self.arm, self.bus, len(self.bus._ids)
        counts = arm.current_to_counts(current)

        def switch(joints: list[int], sends: int) -> None:
            def write(name: str, values) -> None:
                self.write_joints(name, values, joints, sends)

            start = time.perf_counter()
            write("torque_enable", [0] * n)
            write("bus_watchdog", [0] * n)  # clear_watchdog, after torque off as in hold()
            write("operating_mode", [CURRENT_MODE] * n)
            write("goal_current", counts)
            write("torque_enable", [1] * n)
            if len(joints) == n:
                self.last_switch_s = time.perf_counter() - start
            if bus.watchdog_ms:  # arm_watchdog
                write("bus_watchdog", [watchdog_counts(bus.watchdog_ms)] * n)

        switch(list(range(n)), 1)
        for attempt in range(HOLD_ATTEMPTS):
            modes, torque = self.sync_read("operating_mode"), self.sync_read("torque_enable")
            # and the goal: the mode change set it to Current Limit, full current as a command
            goals = self.sync_read("goal_current")
            wrong = [i for i, (m, t, g) in enumerate(zip(modes, torque, goals, strict=True))
                     if m != CURRENT_MODE or not t or g != counts[i]]
            if not wrong or attempt == HOLD_ATTEMPTS - 1:
                break
            bus.stats["hold_resends"] += 1
            switch(wrong, UNCONFIRMED_SENDS)
        if wrong:
            raise TransportError(
                f"{bus.port_name}: switch to current control did not take on "
                f"{', '.join(arm.joints[i].name for i in wrong)} after {HOLD_ATTEMPTS} switches"
            )
