"""WACOH DynPick (WEF-6A200) over serial: the ``dynpick-serial`` force-sensor backend.

Protocol: facts/dynpick-force-sensor.md section 1. The port is opened raw with
``serial.serial_for_url``, so a device path, ``COM3``, ``socket://host:port`` or ``spy://...`` all
work. A reader thread parses every byte that arrives into records (resynchronising on CR LF,
counting and skipping malformed ones) and stamps each with ``time.monotonic()`` when it is taken
off the port. Two modes:

* ``"pipelined"`` (default, the vendor sample's pattern): one ``R`` is always outstanding; each
  ``read()`` takes the reply to the previous request and sends the next ``R``;
* ``"stream"``: ``S`` starts continuous output at open, ``read()`` returns the newest record,
  ``E`` stops it at close;
* ``"request"``: each ``read()`` sends ``R`` and waits for its own reply (one record old by the
  round trip, never by a period). The stepped mode (``crane-hil run --lockstep``) uses it: the record
  then belongs to the plant state of the tick that asked for it, whatever the host's scheduling.

Unlike every public driver, a read that gets no new complete record within ``timeout`` raises
:class:`~crane_hil.errors.SensorTimeoutError` naming the port instead of spinning forever.

The loop does not wait for a record (:meth:`DynPickSerialSensor.read_newest`): a tick takes the
newest record that arrived since the previous tick, or none; the sensor keeps its own rate and the
supervisor bounds how old the newest record may get (the timing policy). Waiting up to two periods
for a record that is not due yet made every such tick miss its deadline at 1 kHz. In pipelined mode
a request that has gone unanswered for ``timeout`` is counted (``timeouts``) and sent again. Only
the request mode (stepped runs) waits for its own reply, which belongs to the tick that asked.
"""

from __future__ import annotations

import contextlib
import threading
import time

import serial

from crane_hil.errors import ConfigError, PortError, SensorTimeoutError
from crane_hil.profiles.dynpick import DynPickProfile
from crane_hil.transport.base import WrenchSample
from crane_hil.transport.dynpick.base import MAX_TIMEOUT_S, DynPickSensor, load_profile
from crane_hil.transport.dynpick.protocol import RecordParser, parse_sensitivity_reply

MODES = ("pipelined", "stream", "request")
_QUIET = 0.02  # s without a byte that ends a free-text reply (V)
_READER_POLL = 0.05  # s: the reader thread's read timeout (bounds how long close() waits)


class DynPickSerialSensor(DynPickSensor):
    """DynPick six-axis sensor on a serial port.

    port: device path or pyserial URL. baud: None for the profile's (921600); otherwise one of the
    profile's ``other_bauds``. mode: "pipelined" or "stream". timeout: s, deadline of one ``read()``
    (default 10 ms: two periods of a 200 Hz loop; pass 2 x your loop period). setup_timeout: s,
    deadline of the replies read at open (``V``, ``p``, ``0F``).
    mounting_rotation (3, 3) and mounting_offset (3,) m: sensor-to-base transform, see
    :class:`~crane_hil.transport.dynpick.protocol.WrenchConverter`. use_sensor_sensitivities: read
    them with ``p`` (falls back to the profile's where the model has no ``p``). filter_points: set
    the built-in moving average (1, 2, 4, 8) at open; None leaves the sensor's setting.
    """

    name = "dynpick-serial"
    hardware_zero_settle_s = 0.01

    def __init__(
        self,
        port: str,
        baud: int | None = None,
        profile: str | DynPickProfile = "dynpick_wef6a200",
        mode: str = "pipelined",
        timeout: float = 0.010,
        mounting_rotation=None,
        mounting_offset=(0.0, 0.0, 0.0),
        use_sensor_sensitivities: bool = True,
        filter_points: int | None = None,
        setup_timeout: float = 0.2,
    ) -> None:
        profile = load_profile(profile)
        if profile.transport != "serial":
            raise ConfigError(
                f"profile {profile.name!r} is a {profile.transport} profile; "
                "the serial driver needs a serial one (e.g. dynpick_wef6a200)"
            )
        self.profile = profile
        if mode not in MODES:
            raise ConfigError(f"DynPick mode {mode!r}; allowed: {', '.join(MODES)}")
        self.baud = self.profile.baud if baud is None else int(baud)
        if self.baud not in self.profile.other_bauds:
            allowed = ", ".join(map(str, self.profile.other_bauds))
            raise ConfigError(f"DynPick baud {self.baud}; allowed: {allowed}")
        if not 0 < setup_timeout <= MAX_TIMEOUT_S:  # (the base checks timeout)
            raise ConfigError(
                f"setup_timeout must be a number > 0 and <= {MAX_TIMEOUT_S:g} s, got {setup_timeout}"
            )
        if filter_points is not None and filter_points not in self.profile.filter_points:
            allowed = ", ".join(map(str, self.profile.filter_points))
            raise ConfigError(f"DynPick filter_points {filter_points}; allowed: {allowed}")
        super().__init__(profile, timeout, mounting_rotation, mounting_offset)
        self.port = port
        self.mode = mode
        self.setup_timeout = float(setup_timeout)
        self.use_sensor_sensitivities = use_sensor_sensitivities
        self.requested_filter_points = filter_points
        self._serial: serial.SerialBase | None = None
        self._parser = RecordParser(max_count=self.profile.max_count)
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._newest: tuple[float, tuple[int, ...]] | None = None
        self._seq = 0
        self._consumed = 0
        self._discard_before = 0.0
        self._request_lost = False
        self._requested_at = 0.0  # time.monotonic() of the last R sent (pipelined mode)
        self._error: BaseException | None = None
        self.version = ""
        self.filter_points: int | None = None
        self.skipped_records = 0

    # --- lifecycle ---
    @property
    def is_open(self) -> bool:
        return self._serial is not None

    @property
    def where(self) -> str:
        return f"DynPick port {self.port}"

    def _connect(self) -> None:
        """Open the port, stop a stream left running, read ``V`` and ``p``, start sampling."""
        try:
            self._serial = serial.serial_for_url(
                self.port,
                baudrate=self.baud,
                bytesize=8,
                parity="N",
                stopbits=1,
                timeout=self.setup_timeout,
                write_timeout=self.setup_timeout,
            )
        except (serial.SerialException, ValueError, OSError) as exc:
            raise PortError(f"cannot open DynPick port {self.port}: {exc}") from None
        try:
            self._setup()
        except BaseException:
            self.close()
            raise

    def _setup(self) -> None:
        port = self._serial
        with contextlib.suppress(AttributeError, ValueError, OSError, NotImplementedError):
            port.set_low_latency_mode(True)  # FTDI/CP210x buffering; a pty refuses it
        self._write(b"E")  # a sensor left streaming must not corrupt the first reply
        self._read_until_quiet(self.setup_timeout)
        port.reset_input_buffer()
        self._write(b"V")
        self.version = self._read_until_quiet(self.setup_timeout).decode("ascii", "replace").strip()
        if self.use_sensor_sensitivities:
            self._write(b"p")
            sensitivity = parse_sensitivity_reply(port.read_until(b"\n"))
            self._flush_stray()
            if sensitivity is not None:
                self._use_sensitivity(sensitivity)
        if self.requested_filter_points is not None:
            self._write(f"{self.requested_filter_points}F".encode("ascii"))
            self._flush_stray()
        self._write(b"0F")
        reply = port.read(3)
        self._flush_stray()
        if reply[:1].isdigit() and int(reply[:1]) in self.profile.filter_points:
            self.filter_points = int(reply[:1])
        port.timeout = _READER_POLL
        self._stop.clear()
        self._thread = threading.Thread(target=self._reader, name=f"dynpick-reader {self.port}", daemon=True)
        self._thread.start()
        if self.mode == "stream":
            self._write(b"S")
        elif self.mode == "pipelined":
            self._request()

    def _disconnect(self) -> None:
        """Stop the reader, send ``E`` in stream mode, release the port. Never raises for a port
        that is gone."""
        port, self._serial = self._serial, None
        self._stop.set()
        with contextlib.suppress(Exception):
            port.cancel_read()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        with contextlib.suppress(Exception):
            if self.mode == "stream":
                port.write(b"E")
                port.flush()
        with contextlib.suppress(Exception):
            port.close()

    # --- samples (read, read_counts, tare, sensitivity: DynPickSensor) ---
    def _send_hardware_zero(self) -> None:
        self._write(b"O")

    def _after_hardware_zero(self) -> None:
        """Records that arrive within ``hardware_zero_settle_s`` after the reset are discarded."""
        time.sleep(self.hardware_zero_settle_s)
        with self._cond:
            self._discard_before = time.monotonic()

    @property
    def malformed_records(self) -> int:
        return self._parser.malformed

    @property
    def records_received(self) -> int:
        return self._parser.records

    # --- internals ---
    def _next_counts(self, timeout: float) -> tuple[float, tuple[int, ...]]:
        self._require_open()
        deadline = time.monotonic() + timeout
        if self.mode == "request":
            with self._cond:
                self._consumed = self._seq  # a late reply to an earlier request is not this one's
            self._request()
        with self._cond:
            while True:
                arrived = self._take_arrived()
                if arrived is not None:
                    break
                if self._request_lost and self.mode == "pipelined":
                    self._request_lost = False
                    self._request()
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    self.timeouts += 1
                    self._request_lost = True
                    raise SensorTimeoutError(
                        f"DynPick on {self.port}: no complete record within "
                        f"{timeout * 1e3:.1f} ms ({self.mode} mode)"
                    )
                self._cond.wait(remaining)
        if self.mode == "pipelined":
            self._request()  # keep one request outstanding
        return arrived

    def _take_arrived(self) -> tuple[float, tuple[int, ...]] | None:
        """With ``_cond`` held: the newest record that arrived since the last one taken, or None
        (none, or it predates a hardware zero: then a new request is due). Raises the reader's
        port failure."""
        if self._error is not None:
            raise PortError(f"DynPick port {self.port} failed: {self._error}")
        if self._seq <= self._consumed:
            return None
        t, counts = self._newest  # type: ignore[misc]
        self.skipped_records += self._seq - self._consumed - 1
        self._consumed = self._seq
        if t >= self._discard_before:
            return t, counts
        self._request_lost = True  # predates a hardware zero: ask again
        return None

    def read_newest(self) -> WrenchSample | None:
        """The newest record that arrived since the previous read, tared, in the base frame, or
        None if none has yet; never waits (see the module docstring). The request mode waits for
        its own reply, as :meth:`read` does."""
        if self.mode == "request":
            return self.read()
        self._require_open()
        with self._cond:
            fresh = self._take_arrived()
        if self.mode == "pipelined":
            overdue = time.monotonic() - self._requested_at > self.timeout
            if fresh is not None or self._request_lost or overdue:
                if fresh is None and overdue:
                    self.timeouts += 1  # the outstanding request went unanswered: ask again
                self._request_lost = False
                self._request()
        return None if fresh is None else self._converter.sample(*fresh)

    def _request(self) -> None:
        """Send ``R`` (pipelined and request modes) and note when."""
        self._requested_at = time.monotonic()
        self._write(b"R")

    def _reader(self) -> None:
        port = self._serial
        while not self._stop.is_set():
            try:
                data = port.read(max(1, port.in_waiting))
            except Exception as exc:  # noqa: BLE001 - any failure of the port ends the reader
                if not self._stop.is_set():
                    with self._cond:
                        self._error = exc
                        self._cond.notify_all()
                return
            if not data:
                continue
            t = time.monotonic()
            records = self._parser.feed(data)
            if records:
                with self._cond:
                    self._newest = (t, records[-1].counts)
                    self._seq += len(records)
                    self._cond.notify_all()

    def _write(self, data: bytes) -> None:
        port = self._serial
        if port is None:
            raise PortError(f"DynPick port {self.port} is not open")
        try:
            port.write(data)
        except (serial.SerialException, OSError) as exc:
            raise PortError(f"DynPick port {self.port}: write failed: {exc}") from None

    def _read_until_quiet(self, limit: float) -> bytes:
        """Bytes until the line has been quiet for 20 ms (or ``limit`` s have passed)."""
        port = self._serial
        out = bytearray()
        end = time.monotonic() + limit
        port.timeout = _QUIET
        try:
            while time.monotonic() < end:
                chunk = port.read(max(1, port.in_waiting))
                if not chunk:
                    break
                out += chunk
        finally:
            port.timeout = self.setup_timeout
        return bytes(out)

    def _flush_stray(self) -> None:
        """Discard stray bytes some models send after configuration commands (S1 0.2.0)."""
        time.sleep(0.002)
        self._read_until_quiet(_QUIET)
        self._serial.reset_input_buffer()
