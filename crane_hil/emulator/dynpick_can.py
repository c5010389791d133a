"""A DynPick on a python-can bus (``virtual`` by default, in-process), answering sample requests.

The frame layout is the CAN profile's (``dynpick_can.toml``), which is a proposal: no public WACOH
CAN specification exists. On the request ID, payload ``request_data`` answers one sample as the
profile's response frames; ``zero_data`` resets the offset. Counts come from the same sensing
element as the serial emulator (offset, noise, quantisation, faults).
"""

from __future__ import annotations

import contextlib

import can

from crane_hil.emulator.dynpick_serial import DynPickSensingElement, WrenchSource
from crane_hil.emulator.server import EmulatorServer
from crane_hil.profiles.dynpick import DynPickProfile, load_dynpick_profile
from crane_hil.transport.dynpick.protocol import encode_can_payloads


class DynPickCanEmulator(EmulatorServer):
    """DynPick CAN device. ``start()`` opens its own bus and returns the ``INTERFACE:CHANNEL`` spec
    a driver connects to; ``stop()`` ends it. Give each test its own channel name: python-can's
    virtual channels are global to the process.

    plant: a Plant or a callable giving the sensor-frame wrench (6,). noise_counts, offset_counts,
    seed, sensitivity: see :class:`DynPickSensingElement`. ``requests`` / ``zero_requests`` count
    what the emulator was asked.
    """

    thread_name = "dynpick-can-emulator"

    def __init__(
        self,
        plant: WrenchSource,
        channel: str = "crane-ft",
        interface: str = "virtual",
        profile: str | DynPickProfile = "dynpick_can",
        noise_counts: float = 1.0,
        offset_counts=None,
        seed: int = 0,
        sensitivity=None,
    ) -> None:
        super().__init__()
        self.profile = (
            profile if isinstance(profile, DynPickProfile) else load_dynpick_profile(profile)
        )
        if self.profile.can is None:
            raise ValueError(f"profile {self.profile.name!r} has no [can] layout")
        self.layout = self.profile.can
        self.element = DynPickSensingElement(
            plant, self.profile, noise_counts, offset_counts, seed, sensitivity
        )
        self.channel = channel
        self.interface = interface
        self.requests = 0
        self.zero_requests = 0
        self._last_frames: list[can.Message] | None = None
        self._bus: can.BusABC | None = None

    @property
    def channel_spec(self) -> str:
        return f"{self.interface}:{self.channel}"

    @property
    def endpoint(self) -> str:
        return self.channel_spec

    def _open_endpoint(self) -> None:
        mask = 0x1FFFFFFF if self.layout.is_extended_id else 0x7FF
        self._bus = can.Bus(
            interface=self.interface,
            channel=self.channel,
            ignore_config=True,
            receive_own_messages=False,
            can_filters=[
                {
                    "can_id": self.layout.request_id,
                    "can_mask": mask,
                    "extended": self.layout.is_extended_id,
                }
            ],
        )

    def _close_endpoint(self) -> None:
        """Shut the bus down (the base stops the thread first: no recv on a closed bus)."""
        if self._bus is not None:
            with contextlib.suppress(Exception):
                self._bus.shutdown()
            self._bus = None

    def inject(self, kind: str, **options) -> None:
        """Fault hook: "silent", "freeze", "saturate" (axis, level), "garble" (count): a garbled
        reply has a forces frame one byte short."""
        self.element.inject(kind, **options)

    def clear_faults(self, kind: str | None = None) -> None:
        self.element.clear_faults(kind)

    def _serve(self) -> None:
        while not self._stop.is_set():
            msg = self._bus.recv(timeout=0.02)
            if msg is None or msg.arbitration_id != self.layout.request_id:
                continue
            data = bytes(msg.data)
            if data == self.layout.zero_data:
                self.zero_requests += 1
                if not self.element.fault("silent"):
                    self.element.hardware_zero()
            elif data == self.layout.request_data:
                self.requests += 1
                self._answer()

    def _answer(self) -> None:
        if self.element.fault("silent"):
            return
        if self.element.fault("freeze") and self._last_frames is not None:
            frames = self._last_frames
        else:
            frames = [
                can.Message(
                    arbitration_id=can_id, data=payload, is_extended_id=self.layout.is_extended_id
                )
                for can_id, payload in encode_can_payloads(self.element.counts(), self.layout)
            ]
            self._last_frames = frames
        if self.element.take_garble():
            first = frames[0]
            frames = [
                can.Message(
                    arbitration_id=first.arbitration_id,
                    data=bytes(first.data)[:-1],
                    is_extended_id=first.is_extended_id,
                ),
                *frames[1:],
            ]
        for frame in frames:
            with contextlib.suppress(can.CanError):
                self._bus.send(frame, timeout=0.1)
