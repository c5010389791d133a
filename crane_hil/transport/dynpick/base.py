"""What the DynPick serial and CAN drivers share: the profile, the read deadline, the conversion to
a tared wrench in the base frame, the tare at rest and the sensor's own offset reset.

A backend supplies how one record's raw counts arrive (:meth:`DynPickSensor._next_counts`) and how
the offset-reset command is sent (:meth:`DynPickSensor._send_hardware_zero`).
"""

from __future__ import annotations

import abc
import time

import numpy as np

from crane_hil.errors import ConfigError
from crane_hil.profiles.dynpick import DynPickProfile, load_dynpick_profile
from crane_hil.transport.base import ForceSensor, WrenchSample
from crane_hil.transport.dynpick.protocol import WrenchConverter

#: per-record wait while taring at rest (not the loop's deadline), s: a loaded host can hold an
#: emulator's record back by 100 ms and more (seen in the suite with a core kept busy)
TARE_TIMEOUT_S = 0.5
#: the longest deadline of one read, s: a DynPick sends a record every millisecond or so; a longer
#: wait finds a dead sensor no better (and an infinite one cannot be waited for: OverflowError)
MAX_TIMEOUT_S = 10.0


def load_profile(profile: str | DynPickProfile) -> DynPickProfile:
    return profile if isinstance(profile, DynPickProfile) else load_dynpick_profile(profile)


class DynPickSensor(ForceSensor):
    """A DynPick on some transport. timeout: s, deadline of one ``read()``; mounting_rotation
    (3, 3) and mounting_offset (3,) m: sensor-to-base transform (see
    :class:`~crane_hil.transport.dynpick.protocol.WrenchConverter`)."""

    #: how long after a hardware zero arriving records are discarded, s
    hardware_zero_settle_s = 0.0

    def __init__(self, profile: DynPickProfile, timeout: float, mounting_rotation=None,
                 mounting_offset=(0.0, 0.0, 0.0)) -> None:
        if not 0 < timeout <= MAX_TIMEOUT_S:
            raise ConfigError(f"timeout must be a number > 0 and <= {MAX_TIMEOUT_S:g} s, got {timeout}")
        self.profile = profile
        self.timeout = float(timeout)
        self._rotation = np.eye(3) if mounting_rotation is None else mounting_rotation
        self._offset = mounting_offset
        self._converter = WrenchConverter(profile, rotation=self._rotation, offset=self._offset)
        self.sensitivity_source = "profile"
        self.timeouts = 0

    @abc.abstractmethod
    def _next_counts(self, timeout: float) -> tuple[float, tuple[int, ...]]:
        """(host monotonic timestamp s, the six raw counts) of the next record within ``timeout``
        s; SensorTimeoutError otherwise."""

    @abc.abstractmethod
    def _send_hardware_zero(self) -> None:
        """Send the sensor's offset-reset command once."""

    def _use_sensitivity(self, sensitivity: np.ndarray) -> None:
        """Convert with the sensor's own sensitivities (LSB/N x3, LSB/(N*m) x3) from now on."""
        self._converter = WrenchConverter(self.profile, sensitivity, self._rotation, self._offset)
        self.sensitivity_source = "sensor"

    def read(self) -> WrenchSample:
        """The next record, tared, in the base frame (SensorTimeoutError after ``timeout``)."""
        t, counts = self._next_counts(self.timeout)
        return self._converter.sample(t, counts)

    def read_counts(self, timeout: float | None = None) -> tuple[float, tuple[int, ...]]:
        """(host monotonic timestamp s, the six raw counts) of the next record, untared;
        ``timeout`` (s) defaults to the constructor's."""
        return self._next_counts(self.timeout if timeout is None else timeout)

    def _tare(self, samples: int) -> None:
        """Average ``samples`` records at rest: those counts read as zero from now on. At rest,
        before the loop, there is no deadline to keep, so a late record is waited for."""
        total = np.zeros(6)
        timeout = max(self.timeout, TARE_TIMEOUT_S)
        for _ in range(samples):
            total += self._next_counts(timeout)[1]
        self._converter.set_zero(total / samples)

    def hardware_zero(self) -> None:
        """The sensor's own offset reset, sent ``hardware_zero_repeats`` times with
        ``hardware_zero_pause`` s between (the WEF-6A specification asks for 3, 1 ms apart); the
        software zero returns to the nominal ``zero_count``."""
        self._require_open()
        for i in range(self.profile.hardware_zero_repeats):
            if i:
                time.sleep(self.profile.hardware_zero_pause)
            self._send_hardware_zero()
        self._after_hardware_zero()
        self._converter.set_zero(np.full(6, float(self.profile.zero_count)))

    def _after_hardware_zero(self) -> None:
        """What follows the reset before the zero is set (e.g. discarding records in flight)."""

    @property
    def sensitivity(self) -> np.ndarray:
        """(6,) LSB/N x3, LSB/(N*m) x3 in use; ``sensitivity_source`` says "sensor" or "profile"."""
        return self._converter.sensitivity

    @property
    def zero_counts(self) -> np.ndarray:
        """(6,) raw counts that read as zero (the tare), nominally the profile's zero_count."""
        return self._converter.zero
