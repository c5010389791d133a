"""Typed register handles: resolved once from the profiles, blocks decode what the e-Manual lays out."""

import struct
from dataclasses import replace

import pytest

from crane_hil.errors import ProfileError
from crane_hil.profiles.motors import load_arm_profile, load_motor_profile
from crane_hil.profiles.registers import ArmRegisters, RegisterBlock, RegisterTable


def test_the_arm_resolves_one_register_set_for_both_motor_models():
    regs = load_arm_profile().registers
    # the X-series control table (e-Manual): the per-tick state read and the goal
    assert (regs.state.address, regs.state.length, regs.state.format) == (126, 10, "hii")
    assert (regs.goal_current.address, regs.goal_current.size) == (102, 2)
    assert (regs.status.address, regs.status.length) == (64, 7)
    assert (regs.supply.address, regs.supply.length) == (144, 3)
    assert regs.watchdog.registers[0].signed


def test_blocks_decode_signed_values_and_skip_gaps():
    regs = load_arm_profile().registers
    state = struct.pack("<hii", -5, -300, 4095)
    assert regs.state.decode(state) == (-5, -300, 4095)
    status = bytes([1, 0, 0, 0, 0, 0, 0x24])  # torque on ... hardware error status 0x24
    assert regs.status.decode(status) == (1, 0x24)
    assert regs.supply.decode(bytes([120, 0, 41])) == (120, 41)
    assert regs.watchdog.decode(bytes([0xFF])) == (-1,)
    identity = regs.identity
    data = bytearray(identity.length)
    data[identity.offset(regs.present_temperature)] = 37
    data[identity.offset(regs.firmware_version)] = 48
    assert identity.decode(data)[0] == 48 and identity.decode(data)[-1] == 37


def test_motors_that_disagree_on_a_register_are_refused():
    motor = load_motor_profile("xm430_w350")
    moved = {name: motor.registers[name] for name in motor.registers}
    moved["goal_current"] = replace(moved["goal_current"], address=104)
    with pytest.raises(ProfileError, match="goal_current.*differs"):
        ArmRegisters.resolve([motor.registers, RegisterTable("moved", moved)])
    with pytest.raises(ProfileError, match="address order"):
        RegisterBlock(motor.registers["present_position"], motor.registers["present_current"])
