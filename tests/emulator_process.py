"""The Dynamixel bus emulator served by a process of its own, for tests whose client is another
process (``crane-hil park`` in a subprocess) and that read the emulator's registers as the truth.

Served from a thread of the test process, the emulator answered a loaded host's driver late
(slowest reply 160 ms with a core kept busy and other work running) and its physics fell behind
the wall clock, so a park that polls every 20 ms with set-up margins of 50 ms failed now and then.
Here it runs as ``crane-hil emulate`` does: in its own process, at SCHED_FIFO just below the
driver's priority on the first CPU (best-effort, as there), so it answers whatever else the host
does, like real motors. The test asks it for a :func:`snapshot` of what the motors and the plant
hold, through a pipe.
"""

from __future__ import annotations

import gc
import multiprocessing
import os
from collections.abc import Callable
from typing import Any

#: how long the test waits for the emulator process to start, answer or stop, s
START_TIMEOUT_S = 60.0


def snapshot(emu) -> dict[str, Any]:
    """What the emulated motors and the plant hold now (plain Python values)."""
    motors = [emu.motors[i] for i in sorted(emu.motors)]
    with emu.plant.lock:
        q = emu.plant.joint_positions().tolist()
    return {
        "q": q,
        "torque_on": [m.torque_on for m in motors],
        "operating_mode": [m.operating_mode for m in motors],
        "profile_velocity": [m.value("profile_velocity") for m in motors],
        "hardware_error": [m.hardware_error for m in motors],
        # what the host wrote, in order: (ID, address, data); a reboot is (ID, -1, b"reboot")
        "write_log": [(dxl_id, address, data) for _, dxl_id, address, data in list(emu.write_log)],
        "events": [(t, kind, message) for t, kind, message, _ in list(emu.events)],
        "plant_time": emu.plant.time,
        "run_time": emu.run_time(),
        "reply_latency_us": emu.reply_latency(),
        "error": None if emu.error is None else repr(emu.error),
    }


def _serve(conn, setup: Callable | None) -> None:
    from crane_hil.emulator.dxl_bus import DynamixelBusEmulator
    from crane_hil.runtime.realtime import FIFO_PRIORITY, set_fifo_priority
    from crane_hil.sim.plant import MujocoClampPlant

    emu = DynamixelBusEmulator(MujocoClampPlant())  # at the start posture until torque comes on
    if setup is not None:
        setup(emu, started=False)
    if set_fifo_priority(FIFO_PRIORITY - 5) is None:  # the serving thread inherits it
        cpus = sorted(os.sched_getaffinity(0))
        if len(cpus) > 1:
            os.sched_setaffinity(0, {cpus[0]})
    conn.send(emu.start())
    if setup is not None:
        setup(emu, started=True)
    gc.collect()
    gc.freeze()
    try:
        while conn.recv() != "stop":
            conn.send(snapshot(emu))
    finally:
        emu.stop()
        conn.send(snapshot(emu))


class EmulatorProcess:
    """``with EmulatorProcess(setup) as emu:`` serves the seven motors on ``emu.path``.

    ``setup(emulator, started)``: a module-level function (it is sent to the child by name),
    called with the emulator before ``start()`` (``started=False``) and after it (``True``).
    ``snapshot()`` asks for :func:`snapshot`; ``stop()`` ends the process and returns the last one.
    """

    def __init__(self, setup: Callable | None = None) -> None:
        context = multiprocessing.get_context("spawn")  # no fork of a process with threads
        self._conn, child = context.Pipe()
        self._process = context.Process(target=_serve, args=(child, setup), daemon=True)
        self._process.start()
        child.close()
        self.path: str = self._receive()
        self.final: dict[str, Any] | None = None

    def _receive(self):
        if not self._conn.poll(START_TIMEOUT_S):
            raise TimeoutError(f"the emulator process did not answer within {START_TIMEOUT_S} s")
        return self._conn.recv()

    def snapshot(self) -> dict[str, Any]:
        self._conn.send("snapshot")
        return self._receive()

    def stop(self) -> dict[str, Any]:
        if self.final is None:
            self._conn.send("stop")
            self.final = self._receive()
            self._process.join(START_TIMEOUT_S)
        return self.final

    def __enter__(self) -> EmulatorProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
