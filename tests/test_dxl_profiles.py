"""Motor and arm profiles: values from the facts, conversions, validation errors."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

from crane_hil.errors import ProfileError
from crane_hil.profiles import motors
from crane_hil.profiles.motors import load_arm_profile, load_motor_profile


def test_motor_constants():
    xm430, xm540 = load_motor_profile("xm430_w350"), load_motor_profile("xm540_w270")
    assert (xm430.model_number, xm540.model_number) == (1020, 1120)
    assert xm430.current_limit_a == pytest.approx(3.21, abs=0.005)
    assert xm540.current_limit_a == pytest.approx(5.51, abs=0.005)
    assert xm430.current_unit_a == 0.00269
    assert xm430.velocity_unit_rad_s == pytest.approx(0.229 * 2 * math.pi / 60)
    assert xm430.position_unit_rad == pytest.approx(2 * math.pi / 4096)
    assert (xm430.torque_constant, xm540.torque_constant) == (1.783, 2.409)
    assert xm430.torque_constant_spread["ros2"] == 2.20
    assert xm540.torque_constant_spread["ros1"] == 2.79


def test_registers_the_driver_uses():
    regs = load_motor_profile("xm430_w350").registers
    expect = {"goal_current": (102, 2, True, "RW", False),
              "present_current": (126, 2, True, "R", False),
              "present_velocity": (128, 4, True, "R", False),
              "present_position": (132, 4, True, "R", False),
              "operating_mode": (11, 1, False, "RW", True),
              "bus_watchdog": (98, 1, True, "RW", False),
              "hardware_error_status": (70, 1, False, "R", False),
              "current_limit": (38, 2, False, "RW", True)}
    for name, (address, size, signed, access, eeprom) in expect.items():
        r = regs[name]
        assert (r.address, r.size, r.signed, r.access, r.eeprom) == (address, size, signed, access,
                                                                      eeprom), name
    assert regs["goal_current"].to_signed(0xFFFF) == -1
    assert regs["goal_current"].to_unsigned(-1) == 0xFFFF


def test_unknown_register_lists_the_known_ones():
    with pytest.raises(ProfileError, match="no register 'goal_torque'.*goal_current"):
        load_motor_profile("xm430_w350").registers["goal_torque"]


def test_arm_layout():
    arm = load_arm_profile("crane_x7")
    assert arm.ids == (2, 3, 4, 5, 6, 7, 8)
    assert [j.name for j in arm.joints] == [f"J{i}" for i in range(1, 8)]
    assert [j.motor.model_number for j in arm.joints] == [1020, 1120, 1020, 1020, 1020, 1020, 1020]
    assert all(j.zero_count == 2048 and j.direction == 1 for j in arm.joints)
    assert (arm.baud, arm.watchdog_ms, arm.return_delay_time, arm.watchdog_counts) == (
        3_000_000, 100, 0, 5)
    for array in (arm.torque_constants, arm.current_limits):
        with pytest.raises(ValueError):
            array[0] = 1.0


def test_conversions_round_trip_and_clamp():
    arm = load_arm_profile("crane_x7")
    q = np.radians([0, -20, 0, -90, 0, -70, 0])
    counts = arm.q_to_counts(q)
    assert counts[3] == 2048 - 1024
    assert np.abs(arm.counts_to_q(counts) - q).max() <= arm.joints[0].motor.position_unit_rad / 2
    assert arm.counts_to_dq(arm.dq_to_counts(np.full(7, 1.0))) == pytest.approx(1.0, abs=0.012)
    assert arm.current_to_counts(np.full(7, 0.00269 * 100)).tolist() == [100] * 7
    big = arm.current_to_counts(np.full(7, 100.0))
    assert big.tolist() == [1193, 2047, 1193, 1193, 1193, 1193, 1193]
    assert arm.counts_to_current(big) == pytest.approx(arm.current_limits)


def test_torque_to_current_is_tau_over_kt_clamped():
    arm = load_arm_profile("crane_x7")
    tau = np.array([1.0, 20.0, -1.0, 0.0, 6.0, -6.0, 0.5])
    amps, sat = arm.torque_to_current(tau)
    assert amps[0] == pytest.approx(1.0 / 1.783)
    assert amps[1] == pytest.approx(arm.current_limits[1])          # 20 / 2.409 > 5.51 A
    assert amps[4] == pytest.approx(arm.current_limits[4]) and amps[5] == -amps[4]
    assert sat.tolist() == [False, True, False, False, True, True, False]
    assert arm.current_to_torque(amps)[0] == pytest.approx(1.0)


def _copy_profiles(tmp_path, monkeypatch):
    from crane_hil.resources import data_dir

    for folder in ("sim", "config", "firmware_profiles"):
        src = data_dir(folder)
        shutil.copytree(src, tmp_path / folder)
    monkeypatch.setenv("CRANE_HIL_DATA_DIR", str(tmp_path))
    motors.load_arm_profile.cache_clear()
    motors.load_motor_profile.cache_clear()
    return tmp_path / "firmware_profiles"


def test_unknown_model_and_missing_register_are_profile_errors(tmp_path, monkeypatch):
    folder = _copy_profiles(tmp_path, monkeypatch)
    try:
        arm = (folder / "crane_x7.toml").read_text()
        (folder / "bad_arm.toml").write_text(arm.replace('"xm540_w270"', '"xm999_w1"'))
        with pytest.raises(ProfileError, match="unknown motor profile 'xm999_w1'.*xm430_w350"):
            load_arm_profile("bad_arm")
        text = (folder / "xm430_w350.toml").read_text()
        start = text.index('name = "goal_current"')
        (folder / "xm_broken.toml").write_text(text[:start] + 'name = "goal_kurrent"'
                                               + text[start + len('name = "goal_current"'):])
        with pytest.raises(ProfileError,
                           match="missing register.*goal_current.*defined:.*goal_kurrent"):
            load_motor_profile("xm_broken")
    finally:
        motors.load_arm_profile.cache_clear()
        motors.load_motor_profile.cache_clear()


def test_quantise_joints_is_quantise_q_and_quantise_dq_bit_for_bit():
    """The sim bus's one-array form gives exactly the two-call form, signed zeros, half counts and
    NaN included (its five operations replace eleven by sign symmetry of IEEE rounding)."""
    arm = load_arm_profile("crane_x7")
    rng = np.random.default_rng(3)
    for k in range(300):
        scale = 10.0 ** rng.uniform(-9, 2)
        joints = rng.normal(0.0, scale, (2, 7))
        joints[0, k % 7] = 0.0
        joints[1, (k + 1) % 7] = -0.0
        joints[1, (k + 2) % 7] = 0.0
        joints[0, 3] = (np.rint(joints[0, 3] / arm.position_units[3]) + 0.5) * arm.position_units[3]
        joints[1, 4] = (np.rint(joints[1, 4] / arm.velocity_units[4]) + 0.5) * arm.velocity_units[4]
        if k % 10 == 0:
            joints[0, 1], joints[1, 6] = np.nan, np.inf
        both = arm.quantise_joints(joints)
        for row, expected in ((both[0], arm.quantise_q(joints[0])), (both[1], arm.quantise_dq(joints[1]))):
            assert np.array_equal(np.isnan(row), np.isnan(expected))
            finite = ~np.isnan(row)
            assert np.array_equal(row[finite].view(np.int64), expected[finite].view(np.int64))


def test_quantise_current_is_current_to_counts_and_back_bit_for_bit():
    arm = load_arm_profile("crane_x7")
    rng = np.random.default_rng(4)
    for k in range(300):
        amps = rng.normal(0.0, 10.0 ** rng.uniform(-4, 1.5), 7)  # beyond the limits too
        amps[k % 7] = (np.rint(amps[k % 7] / arm.current_units[k % 7]) + 0.5) * arm.current_units[k % 7]
        amps[(k + 1) % 7] = -0.0
        counts, goal = arm.quantise_current(amps)
        assert counts.dtype == np.int64 and np.array_equal(counts, arm.current_to_counts(amps))
        assert np.array_equal(goal.view(np.int64), arm.counts_to_current(counts).view(np.int64))
