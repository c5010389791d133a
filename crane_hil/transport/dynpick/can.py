"""DynPick over CAN with python-can: the ``dynpick-can`` force-sensor backend.

No public WACOH CAN specification exists (facts/dynpick-force-sensor.md section 2): every
identifier, the payload layout, the byte order, the scaling and the bit rate come from the CAN
profile (``firmware_profiles/dynpick_can.toml``, a proposal shaped like the Robotous RFT layout).
Change the profile, not this code, to match a real device.

One ``read()`` sends the request frame and collects the response frames that make up one sample
(forces, then moments, 3 x int16 each in the shipped profile), with a deadline: set-up (the tare)
and ``crane-hil ft`` read that way. The loop does not wait (:meth:`DynPickCanSensor.read_newest`,
mode ``"pipelined"``, the default): one request is always outstanding, a tick takes the newest
sample whose frames have all arrived since the previous tick (or none) and sends the next request,
and a request unanswered for ``timeout`` is counted (``timeouts``) and sent again; the supervisor
bounds how old the newest sample may get (the timing policy). Mode ``"request"`` (the stepped runs
of ``run --lockstep``) waits for its own reply in every tick, as the serial driver's does. The user picks the
interface and channel as ``INTERFACE:CHANNEL`` (``socketcan:can0``, ``pcan:PCAN_USBBUS1``,
``virtual:crane-ft``, ...). The bus is created with explicit keyword arguments only
(``ignore_config=True``), so a user's ``~/can.conf`` cannot change it.
"""

from __future__ import annotations

import contextlib
import time

import can

from crane_hil.errors import ConfigError, PortError, SensorTimeoutError
from crane_hil.profiles.dynpick import DynPickProfile
from crane_hil.transport.base import WrenchSample
from crane_hil.transport.dynpick.base import DynPickSensor, load_profile
from crane_hil.transport.dynpick.protocol import decode_can_payload

SPEC_FORM = "INTERFACE:CHANNEL (e.g. socketcan:can0, pcan:PCAN_USBBUS1, virtual:crane-ft)"
MODES = ("pipelined", "request")


def parse_channel_spec(spec: str) -> tuple[str, str]:
    """Split ``INTERFACE:CHANNEL``; ConfigError with the allowed form and interfaces otherwise."""
    interface, sep, channel = str(spec).partition(":")
    if not sep or not interface or not channel:
        raise ConfigError(f"CAN channel {spec!r} must be {SPEC_FORM}")
    if interface not in can.VALID_INTERFACES:
        known = ", ".join(sorted(can.VALID_INTERFACES))
        raise ConfigError(f"CAN interface {interface!r} in {spec!r} is unknown; known: {known}")
    return interface, channel


class DynPickCanSensor(DynPickSensor):
    """DynPick six-axis sensor on a CAN bus (layout from the profile; hypothetical, see module doc).

    channel_spec: ``INTERFACE:CHANNEL``. timeout: s, deadline of one ``read()`` (default 10 ms, two
    periods of a 200 Hz loop). mode: "pipelined" or "request" (see the module docstring).
    mounting_rotation (3, 3), mounting_offset (3,) m: sensor-to-base
    transform (see :class:`~crane_hil.transport.dynpick.protocol.WrenchConverter`). bus: an already
    created ``can.BusABC`` to use instead of creating one (it is shut down by ``close()``).
    """

    name = "dynpick-can"

    def __init__(
        self,
        channel_spec: str = "virtual:crane-ft",
        profile: str | DynPickProfile = "dynpick_can",
        timeout: float = 0.010,
        mounting_rotation=None,
        mounting_offset=(0.0, 0.0, 0.0),
        bus: can.BusABC | None = None,
        mode: str = "pipelined",
    ) -> None:
        if mode not in MODES:
            raise ConfigError(f"DynPick CAN mode {mode!r} is unknown; allowed: {', '.join(MODES)}")
        profile = load_profile(profile)
        if profile.can is None:
            raise ConfigError(
                f"profile {profile.name!r} has no [can] layout; "
                "the CAN driver needs a CAN profile (e.g. dynpick_can)"
            )
        super().__init__(profile, timeout, mounting_rotation, mounting_offset)
        self.interface, self.channel = parse_channel_spec(channel_spec)
        self.channel_spec = channel_spec
        self.layout = profile.can
        self._given_bus = bus
        self._bus: can.BusABC | None = None
        self.mode = mode
        self.malformed_frames = 0
        self.stale_frames = 0
        self._parts: list[tuple[int, ...]] = []  # the response frames of the sample in assembly
        self._outstanding = False  # a request of read_newest awaits its reply
        self._requested_at = 0.0  # time.monotonic() when it was sent
        self._drain = False  # frames on the bus predate a hardware zero: drop them at the next ask

    @property
    def is_open(self) -> bool:
        return self._bus is not None

    @property
    def can_filters(self) -> list[dict]:
        """Acceptance filters: exactly the response IDs of the profile."""
        mask = 0x1FFFFFFF if self.layout.is_extended_id else 0x7FF
        return [
            {"can_id": i, "can_mask": mask, "extended": self.layout.is_extended_id}
            for i in self.layout.response_ids
        ]

    @property
    def where(self) -> str:
        return f"CAN {self.channel_spec}"

    def _connect(self) -> None:
        self._parts, self._outstanding, self._drain = [], False, False
        if self._given_bus is not None:
            self._bus = self._given_bus
            self._bus.set_filters(self.can_filters)
            return
        try:
            self._bus = can.Bus(
                interface=self.interface,
                channel=self.channel,
                bitrate=self.layout.bitrate,
                can_filters=self.can_filters,
                receive_own_messages=False,
                ignore_config=True,
            )
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise PortError(f"cannot open CAN {self.channel_spec}: {exc}") from None

    def _disconnect(self) -> None:
        """Shut the bus down; never raises."""
        bus, self._bus = self._bus, None
        if bus is not None:
            with contextlib.suppress(Exception):
                bus.shutdown()

    def _next_counts(self, timeout: float) -> tuple[float, tuple[int, ...]]:
        """One requested sample: the request frame, then the response frames that make it up
        (SensorTimeoutError if they are not all in within ``timeout``)."""
        bus = self._can_bus()
        deadline = time.monotonic() + timeout
        self._ask(bus, drain=True)  # frames left from an earlier request are not this reply
        self._outstanding = False  # this call waits for the reply itself
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self.timeouts += 1
                raise SensorTimeoutError(
                    f"DynPick on CAN {self.channel_spec}: {len(self._parts)} of "
                    f"{len(self.layout.response_ids)} response frames within {timeout * 1e3:.1f} ms"
                )
            counts = self._take_frame(self._recv(bus, remaining))
            if counts is not None:
                return time.monotonic(), counts

    def read_newest(self) -> WrenchSample | None:
        """The newest sample whose frames all arrived since the previous call, tared, in the
        base frame, or None if none has; never waits (module docstring). The request mode waits
        for its own reply, as :meth:`read` does."""
        if self.mode == "request":
            return self.read()
        self._require_open()
        bus = self._can_bus()
        fresh = None
        while (msg := self._recv(bus, 0.0)) is not None:
            counts = self._take_frame(msg)
            if counts is not None:  # the newest complete sample wins
                fresh = (time.monotonic(), counts)
                self._outstanding = False
        if not self._outstanding:
            self._ask(bus, drain=self._drain)
        elif time.monotonic() - self._requested_at > self.timeout:
            self.timeouts += 1  # the outstanding request went unanswered: ask again
            self._ask(bus)
        return None if fresh is None else self._converter.sample(*fresh)

    def _ask(self, bus: can.BusABC, drain: bool = False) -> None:
        """Send the sample request (first dropping the frames that arrived unasked for, if
        ``drain``); a sample half assembled is given up."""
        if drain:
            while self._recv(bus, 0.0) is not None:
                self.stale_frames += 1
            self._drain = False
        self._parts = []
        self._send(self.layout.request_data)
        self._requested_at = time.monotonic()
        self._outstanding = True

    def _recv(self, bus: can.BusABC, timeout: float) -> can.Message | None:
        try:
            return bus.recv(timeout)
        except can.CanError as exc:
            raise PortError(f"CAN {self.channel_spec}: receive failed: {exc}") from None

    def _take_frame(self, msg: can.Message | None) -> tuple[int, ...] | None:
        """Add one received frame to the sample in assembly; its six counts once the last
        response frame is in. Frames of other IDs, error frames and an empty receive give None;
        a malformed or out-of-order frame is counted and the sample restarts."""
        if msg is None or msg.is_error_frame or msg.is_extended_id != self.layout.is_extended_id:
            return None
        ids = self.layout.response_ids
        if msg.arbitration_id not in ids:
            return None
        values = decode_can_payload(bytes(msg.data), self.layout)
        index = ids.index(msg.arbitration_id)
        parts = self._parts
        if values is None or index != len(parts):
            # wrong length, or out of order: this sample is lost, start again at frame 0
            self.malformed_frames += 1
            self._parts = [values] if values is not None and index == 0 else []
            return None
        parts.append(values)
        if len(parts) < len(ids):
            return None
        self._parts = []
        return tuple(c for part in parts for c in part)

    def _send_hardware_zero(self) -> None:
        self._send(self.layout.zero_data)

    def _after_hardware_zero(self) -> None:
        """A reply that arrived before the zero is not a zeroed sample: the next request (of
        either read) first drops what is on the bus."""
        self._outstanding = False
        self._drain = True

    def _send(self, data: bytes) -> None:
        msg = can.Message(
            arbitration_id=self.layout.request_id,
            data=data,
            is_extended_id=self.layout.is_extended_id,
            check=True,
        )
        try:
            self._can_bus().send(msg, timeout=self.timeout)
        except can.CanError as exc:
            raise PortError(f"CAN {self.channel_spec}: send failed: {exc}") from None

    def _can_bus(self) -> can.BusABC:
        bus = self._bus
        if bus is None:
            raise PortError(f"{self.where} is not open")
        return bus
