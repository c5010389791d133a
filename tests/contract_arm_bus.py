"""The ArmBus contract: one set of tests every arm backend must pass (python-can back2back style).

Use it by subclassing :class:`ArmBusContract` in a test module and providing a ``backend``
fixture that yields a :class:`BackendHandle` (the bus, not opened, plus hooks into the device)::

    class TestMyBackend(ArmBusContract):
        @pytest.fixture
        def backend(self):
            yield BackendHandle(bus=..., drop_next_reads=..., period=..., ...)

Hooks give the ground truth from the device side (emulator or simulation), so the tests check what
the device saw, not what the bus claims.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest

from crane_hil.errors import BusTimeoutError, MotorHardwareError, TransportError
from crane_hil.transport.base import ArmBus, ArmState, PositionHold


@dataclass
class BackendHandle:
    """bus: the backend under test (closed); period: its loop period, s;
    drop_next_reads(n): make the device ignore the next n state reads (each attempt counts);
    torque_on(): per joint, True where the device has torque on;
    goal_currents(): per joint, the goal current the device holds, A;
    q_true(): the device's joint angles, rad (7,);
    hardware_error(joint, bits): the motor of joint index ``joint`` (J1 = 0) latches Hardware Error
    Status ``bits`` from the next transaction on (its servo cuts its torque)."""

    bus: ArmBus
    period: float
    drop_next_reads: Callable[[int], None]
    torque_on: Callable[[], list[bool]]
    goal_currents: Callable[[], np.ndarray]
    q_true: Callable[[], np.ndarray]
    hardware_error: Callable[[int, int], None]


class ArmBusContract:
    """Behaviour every ArmBus backend shares (see crane_hil.transport.base)."""

    def test_open_is_safe_and_read_returns_si_state(self, backend: BackendHandle):
        bus = backend.bus
        assert not bus.is_open
        bus.open()
        try:
            assert bus.is_open
            assert not any(backend.torque_on())
            assert np.all(backend.goal_currents() == 0.0)
            state = bus.read_state()
            assert isinstance(state, ArmState)
            assert state.q.shape == state.dq.shape == state.current.shape == (7,)
            assert np.abs(state.q - backend.q_true()).max() < 0.01
            assert state.hardware_error == (0,) * 7
            for values in (state.q, state.dq, state.current, state.input_voltage):
                with pytest.raises(ValueError):  # a state is a snapshot: nobody writes into it
                    values[0] = 1.0
        finally:
            bus.close()

    def test_a_motor_read_alone_is_where_the_group_read_puts_it(self, backend: BackendHandle):
        """read_motor (a stop's read where the group read fails) gives each joint in the same
        SI units as read_state, and refuses a closed bus."""
        bus = backend.bus
        with bus:
            state = bus.read_state()
            readings = [bus.read_motor(i) for i in range(7)]
        assert np.abs([r.q for r in readings] - state.q).max() < 0.01
        assert np.abs([r.dq for r in readings] - state.dq).max() < 0.05
        assert [r.hardware_error for r in readings] == [0] * 7
        with pytest.raises(TransportError):
            bus.read_motor(0)

    def test_torque_on_off_and_write(self, backend: BackendHandle):
        bus = backend.bus
        with bus:
            bus.read_state()
            bus.enable_torque()
            assert all(backend.torque_on())
            amps = np.array([0.1, -0.2, 0.3, -0.1, 0.05, 0.0, 0.02])
            bus.write_currents(amps)
            bus.read_state()
            assert backend.goal_currents() == pytest.approx(amps, abs=0.00269)
            assert bus.torque_enabled == (True,) * 7  # one type on every backend
            bus.disable_torque()
            assert not any(backend.torque_on())
            assert bus.torque_enabled == (False,) * 7

    def test_write_is_clamped_at_the_current_limit(self, backend: BackendHandle):
        bus = backend.bus
        with bus:
            bus.read_state()
            bus.write_currents(np.full(7, 50.0))
            bus.read_state()
            goals = backend.goal_currents()
            assert goals[1] == pytest.approx(5.51, abs=0.01)      # XM540-W270
            assert goals[0] == pytest.approx(3.21, abs=0.01)      # XM430-W350

    def test_close_twice_and_close_leaves_it_safe(self, backend: BackendHandle):
        bus = backend.bus
        bus.open()
        bus.read_state()
        bus.enable_torque()
        bus.write_currents(np.full(7, 0.2))
        bus.close()
        bus.close()
        assert not bus.is_open
        assert not any(backend.torque_on())
        assert np.all(backend.goal_currents() == 0.0)

    def test_close_on_exception_leaves_it_safe(self, backend: BackendHandle):
        bus = backend.bus
        with pytest.raises(RuntimeError, match="boom"), bus:
            bus.read_state()
            bus.enable_torque()
            bus.write_currents(np.full(7, 0.3))
            raise RuntimeError("boom")
        assert not any(backend.torque_on())
        assert np.all(backend.goal_currents() == 0.0)

    def test_timeout_is_bounded_and_write_after_failed_read_is_refused(self, backend):
        bus = backend.bus
        with bus:
            bus.read_state()
            bus.write_currents(np.zeros(7))
            backend.drop_next_reads(2)
            t = time.perf_counter()
            with pytest.raises(BusTimeoutError):
                bus.read_state()
            assert time.perf_counter() - t <= backend.period + 0.01
            with pytest.raises(TransportError):
                bus.write_currents(np.full(7, 0.1))
            bus.read_state()                         # recovers once the device answers
            bus.write_currents(np.zeros(7))

    def test_single_lost_reply_within_budget_is_retried(self, backend):
        bus = backend.bus
        with bus:
            bus.read_state()
            backend.drop_next_reads(1)
            bus.read_state()
            bus.write_currents(np.zeros(7))

    def test_a_held_arm_stays_held_through_close_and_open(self, backend: BackendHandle):
        bus = backend.bus
        bus.open()
        try:
            q = bus.read_state().q
            bus.hold_position(PositionHold(q=q, current_limit=np.full(7, 1.0), p_gain=800,
                                           i_gain=0, d_gain=0))
            assert bus.held and all(backend.torque_on())
            with pytest.raises(TransportError):
                bus.write_currents(np.zeros(7))  # held: the servos command, not the host
            bus.close()
            assert all(backend.torque_on())  # close() leaves a held arm held
            bus.open()
            assert bus.held and all(backend.torque_on())
            assert [s.operating_mode for s in bus.status()] == [5] * 7
            bus.start_current_control(np.zeros(7))
            assert not bus.held and all(backend.torque_on())
            assert [s.operating_mode for s in bus.status()] == [0] * 7
        finally:
            bus.close()
        assert not any(backend.torque_on())

    def test_a_motor_in_hardware_error_refuses_torque_and_the_others_come_on_and_hold(self, backend):
        """Torque on with J4 in hardware error: MotorHardwareError names it, and the six healthy
        motors are on, carrying the arm (the bus says so: a stop must hold them); the hold that
        follows holds them and leaves J4 out, named in ``limp_joints``."""
        bus = backend.bus
        healthy = [True, True, True, False, True, True, True]
        with bus:
            backend.hardware_error(3, 0x20)
            bus.read_state()
            with pytest.raises(MotorHardwareError, match="J4"):
                bus.enable_torque()
            assert backend.torque_on() == healthy
            assert all(on for on, ok in zip(bus.torque_enabled, healthy, strict=True) if ok)
            q = bus.read_state().q
            bus.hold_position(PositionHold(q=q, current_limit=np.full(7, 1.0), p_gain=800,
                                           i_gain=0, d_gain=0))
            assert bus.limp_joints == (3,) and backend.torque_on() == healthy
