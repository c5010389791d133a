"""reboot_motor's waits (crane_hil/transport/dynamixel/reboot.py), on a scripted bus: a motor
that still shows its old error bits just after its restart is read again until the wait is over,
so only an error still there at the end counts as persisting."""

from __future__ import annotations

import dynamixel_sdk as sdk
import pytest

from crane_hil.profiles.motors import load_arm_profile
from crane_hil.transport.dynamixel import reboot as reboot_module
from crane_hil.transport.dynamixel.reboot import reboot_motor

ARM = load_arm_profile("crane_x7")


class ScriptedBus:
    """The four things reboot_motor uses of DynamixelArmBus, with Hardware Error Status reads
    answered from ``errors`` (the last value repeats) and pings failing ``silent_pings`` times."""

    arm = ARM

    def __init__(self, errors: list[int], silent_pings: int = 0) -> None:
        self.errors = list(errors)
        self.silent_pings = silent_pings
        self.reads: list[str] = []
        self._ph = self

    def reboot(self, dxl_id):
        return sdk.COMM_SUCCESS, 0x80  # the Alert bit: it was in error

    def ping(self, dxl_id):
        if self.silent_pings:
            self.silent_pings -= 1
            return 0, sdk.COMM_RX_TIMEOUT, 0
        return 1200, sdk.COMM_SUCCESS, 0

    def _guard(self, call, *args):
        return call(*args)

    def _check_error(self, dxl_id, what, error):
        pass

    def _read(self, dxl_id, reg):
        self.reads.append(reg.name)
        if reg.name == "hardware_error_status":
            return self.errors.pop(0) if len(self.errors) > 1 else self.errors[0]
        return 0


@pytest.fixture
def fake_time(monkeypatch):
    """time.sleep advances a clock of its own: the waits take no wall time and are exact."""
    now = [0.0]
    monkeypatch.setattr(reboot_module.time, "sleep", lambda s: now.__setitem__(0, now[0] + s))
    return lambda: now[0]


def test_old_error_bits_that_clear_within_the_wait_are_no_persisting_error(fake_time):
    bus = ScriptedBus(errors=[0x20, 0x20, 0x00], silent_pings=3)
    outcome = reboot_motor(bus, 6, answer_within_s=2.5, clock=fake_time)
    assert outcome.answered and outcome.hardware_error == 0 and outcome.torque_enabled is False
    assert bus.reads.count("hardware_error_status") == 3
    assert outcome.waited_s < 0.5  # it stops reading once the bits are gone


def test_an_error_still_there_at_the_end_of_the_wait_persists(fake_time):
    bus = ScriptedBus(errors=[0x04])
    outcome = reboot_motor(bus, 6, answer_within_s=2.5, clock=fake_time)
    assert outcome.answered and outcome.hardware_error == 0x04
    assert outcome.waited_s == pytest.approx(2.5)


def test_a_motor_that_never_answers_is_reported_so(fake_time):
    bus = ScriptedBus(errors=[0x00], silent_pings=10**6)
    outcome = reboot_motor(bus, 6, answer_within_s=1.0, clock=fake_time)
    assert not outcome.answered and outcome.hardware_error is None
    assert outcome.waited_s == pytest.approx(1.0)
    assert bus.reads == []
