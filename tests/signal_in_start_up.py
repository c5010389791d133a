"""``crane-hil run`` that sends itself a signal at one exact point of its start-up, so a test can
put a signal there without a race on timing (the start-up's torque-on takes about a millisecond).

    python signal_in_start_up.py SIGNAL WHEN run-arguments...

SIGNAL: INT, TERM or HUP. WHEN:

* ``before-torque``: as the start-up hands the bus its first goal currents, before anything
  that can switch torque on is sent (the arm is as the run found it);
* ``torque-sent``: right after the start-up's first Torque Enable = 1 went out (the Sync Write to
  every motor, before its read back; a driver that writes motor by motor: after the first one),
  so some motor may carry the arm while none is confirmed.

The signal is raised in the main thread at once (the command's own handlers: Ctrl-C,
SIGTERM/SIGHUP), as a real one arriving there would be.
"""

from __future__ import annotations

import os
import signal
import sys

from crane_hil.cli import main
from crane_hil.transport.dynamixel.bus import DynamixelArmBus
from crane_hil.transport.dynamixel.modes import ModeSwitcher


def _arm(signum: int, when: str) -> None:
    if when not in ("before-torque", "torque-sent"):
        raise SystemExit(f"unknown WHEN {when!r}: before-torque or torque-sent")
    start, sync_write, write = (DynamixelArmBus.start_current_control, ModeSwitcher.sync_write,
                                DynamixelArmBus._write)
    starting, sent = [], []

    def signalled_start(self, current):
        if when == "before-torque":
            os.kill(os.getpid(), signum)
        starting.append(True)
        try:
            return start(self, current)
        finally:
            starting.clear()

    def torque_sent(register: str, value: int) -> None:
        # the first Torque Enable = 1 of the start-up (one motor's write or the Sync Write to
        # all), once: not the end-of-run stop's
        if when == "torque-sent" and starting and register == "torque_enable" and value and not sent:
            sent.append(True)
            os.kill(os.getpid(), signum)

    def signalled_sync_write(self, name, values, *args, **kwargs):
        sync_write(self, name, values, *args, **kwargs)
        torque_sent(name, all(values))

    def signalled_write(self, dxl_id, reg, value, *args, **kwargs):
        write(self, dxl_id, reg, value, *args, **kwargs)
        torque_sent(reg.name, value)

    DynamixelArmBus.start_current_control = signalled_start
    ModeSwitcher.sync_write = signalled_sync_write
    DynamixelArmBus._write = signalled_write


if __name__ == "__main__":
    _arm(getattr(signal, f"SIG{sys.argv[1]}"), sys.argv[2])
    sys.exit(main(["run", *sys.argv[3:]]))
