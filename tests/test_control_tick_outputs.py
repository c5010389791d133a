"""What one tick hands out: arrays that later ticks never change, and a reshaped rotation that is
exp(−[φ]×)·R_cmd on every tick, also where the pipeline reuses the previous tick's result."""

import numpy as np
import pinocchio as pin
import pytest

from crane_hil.config.schema import ControlConfig, NullspaceConfig, ReshapingConfig
from crane_hil.control.controller import MomentumController
from crane_hil.control.observer import MomentumObserver
from crane_hil.control.opspace import operational_space
from crane_hil.control.pipeline import SafetyController
from crane_hil.control.pose import rotate_by_vector
from crane_hil.control.reshaping import MotionReshaper, ReshapingStep
from crane_hil.control.smallops import all_true, any_true, constant
from crane_hil.control.trajectory import TaskCommand
from crane_hil.model.terms import RobotTerms

DT = 0.002
POSITION = np.array([0.3, 0.0, 0.15])
# an arm held still (dq = 0 every tick): the torque toward a tilted command is all external
# momentum to the observer, so L̂ passes the (small) rotational L_index and the command turns
TERMS = RobotTerms(
    POSITION,
    np.eye(3),
    np.hstack([np.eye(6), np.zeros((6, 1))]),
    np.diag([0.7] * 3 + [0.01] * 4),
    np.zeros((7, 7)),
    np.zeros(7),
)
L_INDEX = np.array([10.0, 10.0, 10.0, 0.05, 0.05, 0.05])


def _held_run(rotations, f_measured=None):
    controller = SafetyController(
        ControlConfig(pattern="III", l_index=L_INDEX), DT, ReshapingConfig(), NullspaceConfig()
    )
    controller.reset(TERMS, np.zeros(7))
    for rotation in rotations:
        command = TaskCommand(POSITION, rotation, np.zeros(6), np.zeros(6))
        yield command, controller.step(TERMS, np.zeros(7), command, f_measured=f_measured)


def _rotations(ticks):
    """One array per stretch of 40 ticks (a trajectory's hold), a new one with the same values
    at tick 120, and a different value from tick 200 on."""
    tilted = pin.exp3(np.array([0.0, 0.0, 0.05]))
    other = pin.exp3(np.array([0.0, 0.02, 0.05]))
    rotation = tilted
    for k in range(ticks):
        if k % 40 == 0:
            rotation = (other if k >= 200 else tilted).copy()
        if k == 120:
            rotation = tilted.copy()
        yield rotation


def test_reshaped_rotation_is_the_offset_applied_to_the_command_on_every_tick():
    turned = 0
    for command, out in _held_run(_rotations(400)):
        if np.any(out.offset[3:]):
            turned += 1
            expected = rotate_by_vector(-out.offset[3:], command.rotation)
            np.testing.assert_array_equal(out.rotation_rsp, expected)
        else:
            assert out.rotation_rsp is command.rotation
    assert turned > 200  # the command did turn, and kept turning after the tilt changed


@pytest.mark.parametrize("f_measured", [None, np.array([0.0, 0.0, -2.0])])
def test_arrays_handed_out_are_never_changed_by_later_ticks(f_measured):
    kept = []
    for _, out in _held_run(_rotations(300), f_measured):
        kept.append((out, [np.array(value, copy=True) for value in out]))
    for out, values in kept:
        for name, now, then in zip(out._fields, out, values, strict=True):
            np.testing.assert_array_equal(now, then, err_msg=name)


def test_small_reductions_and_constants_agree_with_numpy():
    for values in (
        np.array([False] * 6),
        np.array([False, True, False]),
        np.array([True] * 7),
        np.zeros(3),
        np.array([0.0, -0.0, 1e-300]),
        np.array([0.0, np.nan]),
        np.array([1.0, 2.0, 3.0]),
    ):
        assert any_true(values) == bool(values.any())
        assert all_true(values) == bool(values.all())
    half = constant(0.5)
    vector = np.array([1.0, -3.0, 7.0])
    np.testing.assert_array_equal(vector * half, vector * 0.5)
    assert half.ndim == 0 and not half.flags.writeable


def test_the_tangential_hold_reads_the_reshaping_filter_as_if_it_filtered_itself():
    """Pattern III with a sensor: the hold takes the gate's filtered force (same input, same
    weight) instead of filtering again; a run that filters twice gives the same numbers, also
    across skipped ticks (there each filter runs on its own)."""
    runs = []
    for shared in (True, False):
        controller = SafetyController(ControlConfig(pattern="III"), DT, ReshapingConfig(), NullspaceConfig())
        assert controller._shared_force_filter
        controller._shared_force_filter = shared
        controller.reset(TERMS, np.zeros(7))
        command = TaskCommand(POSITION - [0.0, 0.0, 0.01], np.eye(3), np.zeros(6), np.zeros(6))
        outputs = []
        for k in range(400):
            force = np.array([0.3, -0.2, -8.0 * min(k, 150) / 150.0])
            dt = 3 * DT if k % 37 == 0 else None
            outputs.append(controller.step(TERMS, np.zeros(7), command, f_measured=force, dt=dt))
        assert controller.tangential_hold.in_contact
        runs.append(outputs)
    for ours, theirs in zip(*runs, strict=True):
        for name, a, b in zip(ours._fields, ours, theirs, strict=True):
            np.testing.assert_array_equal(a, b, err_msg=name)


def test_a_rotation_changed_in_place_is_not_taken_from_the_last_tick():
    """A command source that writes one writable rotation array each tick: the reshaped rotation
    follows the new values (only read-only arrays are trusted to be as they were)."""
    rotation = pin.exp3(np.array([0.0, 0.0, 0.05]))
    checked = 0
    for k, (command, out) in enumerate(_held_run(rotation for _ in range(400))):
        if np.any(out.offset[3:]):
            expected = rotate_by_vector(-out.offset[3:], command.rotation)
            np.testing.assert_array_equal(out.rotation_rsp, expected)
            checked += 1
        rotation[:] = pin.exp3(np.array([0.0, 0.001 * (k % 7), 0.05]))  # the next tick's, in place
    assert checked > 200


def test_every_record_a_block_hands_out_has_all_its_fields():
    """The blocks build their NamedTuples with tuple.__new__ (new_tuple), which does not count
    the values: each return path must give every field, no more."""
    records = [out for _, out in _held_run(_rotations(300))]  # pattern III, budget law
    observer = MomentumObserver(49.0, 14.0, DT)
    records.append(observer.step(np.ones(6)))
    ops = operational_space(TERMS.jacobian, TERMS.mass, 0.01)
    records.append(ops)
    controller = MomentumController(np.full(6, 100.0), np.full(6, 20.0), DT)
    records.append(
        controller.step(
            np.ones(6),
            np.zeros(6),
            np.zeros(6),
            ops,
            TERMS.jacobian,
            TERMS.coriolis,
            TERMS.gravity,
            np.zeros(7),
            np.ones(6),
        )
    )
    pressing, pushing = np.array([0, 0, -11.0, 0, 0, 0]), np.array([0, 0, -4.0, 0, 0, 0])
    for law in ("article", "budget"):
        reshaper = MotionReshaper(10.0, DT, max_speed=0.25, max_angular_speed=1.0, law=law)
        records.append(reshaper.step(np.zeros(6), np.zeros(6), ops.inverse))  # nothing to do
        records += [reshaper.step(pressing, pushing, ops.inverse) for _ in range(60)]  # active
        records.append(reshaper.step(np.zeros(6), np.zeros(6), ops.inverse))  # after it acted
    assert any(record.any_active for record in records if isinstance(record, ReshapingStep))
    for record in records:
        assert len(record) == len(type(record)._fields), type(record).__name__
