"""REBOOT (instruction 0x08) of one Dynamixel motor of the arm, for ``crane-hil park reboot``.

Besides a power cycle, a reboot is the only thing that ends a hardware-error shutdown (facts sec.
0 item 9, 2.8). The motor answers the instruction, restarts and comes back with its RAM at
power-on values: Torque Enable 0 (the joint is limp), Bus Watchdog 0, Goal Current / PWM at
their limits, Hardware Error Status 0 unless the cause is still there (a motor still too hot
latches Overheating again). The EEPROM (ID, baud, Operating Mode, limits) is kept.

It goes to one ID, never to the broadcast ID: a healthy motor that is rebooted drops the joint
it holds. How long a real X-series motor takes to restart is not in the facts (UNVERIFIED): the
motor is pinged every :data:`PING_INTERVAL_S` until it answers, for at most ``answer_within_s``,
and an error it then reports is read again until that time is up (only an error still there at
the end counts as persisting).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import dynamixel_sdk as sdk

#: how long a rebooted motor may take to answer a ping again, s (default)
ANSWER_WITHIN_S = 2.5
#: pause before the first ping and between pings of a restarting motor, s
PING_INTERVAL_S = 0.05


@dataclass(frozen=True)
class RebootOutcome:
    """One motor after its reboot: whether it answered a ping within the wait (``waited_s``),
    and then its Hardware Error Status and Torque Enable (None if it did not answer)."""

    dxl_id: int
    answered: bool
    waited_s: float
    hardware_error: int | None = None
    torque_enabled: bool | None = None


def reboot_motor(bus, dxl_id: int, answer_within_s: float = ANSWER_WITHIN_S,
                 clock: Callable[[], float] = time.monotonic) -> RebootOutcome:
    """Reboot motor ``dxl_id`` on ``bus`` (a :class:`~crane_hil.transport.dynamixel.bus.
    DynamixelArmBus`, open), wait until it answers a ping, read its error and torque back.

    A missing status packet to the REBOOT itself is a TransportError: whether the motor got it
    is then unknown (``park status`` tells)."""
    comm, error = bus._guard(bus._ph.reboot, dxl_id)
    if comm != sdk.COMM_SUCCESS:
        raise bus._comm_failure(f"reboot of ID {dxl_id}", comm)
    bus._check_error(dxl_id, "reboot", error)  # the Alert bit is expected: that is why
    start = clock()
    deadline = start + answer_within_s
    while True:
        time.sleep(max(0.0, min(PING_INTERVAL_S, deadline - clock())))
        _, comm, _ = bus._guard(bus._ph.ping, dxl_id)
        if comm == sdk.COMM_SUCCESS:
            break
        if clock() >= deadline:
            return RebootOutcome(dxl_id, answered=False, waited_s=clock() - start)
    regs = bus.arm.registers
    # an error read back is read again until the wait is over: a motor that answered before its
    # restart took effect (its timing is not known) still shows the old bits; a cause that
    # persists shows them to the end
    hardware_error = bus._read(dxl_id, regs.hardware_error_status)
    while hardware_error and clock() < deadline:
        time.sleep(max(0.0, min(PING_INTERVAL_S, deadline - clock())))
        hardware_error = bus._read(dxl_id, regs.hardware_error_status)
    return RebootOutcome(
        dxl_id, answered=True, waited_s=clock() - start,
        hardware_error=hardware_error,
        torque_enabled=bool(bus._read(dxl_id, regs.torque_enable)),
    )
