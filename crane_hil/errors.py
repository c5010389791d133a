"""Every error crane-hil raises on purpose derives from :class:`CraneHilError`.

The CLI turns a ``CraneHilError`` into one line on stderr and a non-zero exit code; anything else is a
bug and keeps its traceback.
"""


class CraneHilError(Exception):
    """Base of all crane-hil errors."""

    exit_code = 1


class ConfigError(CraneHilError):
    """A configuration file, profile or command-line value is invalid (exit code 2)."""

    exit_code = 2


class ProfileError(ConfigError):
    """A firmware profile (motor, arm or sensor) is missing, unknown or malformed."""


class TransportError(CraneHilError):
    """A device transport failed (bus, port, sensor)."""


class PortError(TransportError):
    """A serial/CAN port cannot be opened, or went away while in use."""


class BusTimeoutError(TransportError):
    """A bus transaction got no (complete) answer within its deadline."""


class BusCorruptError(TransportError):
    """A bus answer arrived but failed its checks (CRC, framing, unexpected ID)."""


class BusLateError(TransportError):
    """A bus answer arrived, but too late to act on, or it answers an earlier request (a reply
    that came after its own request had timed out): the bus answers, slowly. ``stale_s``: how
    long before its request the data of such an answer was taken, s (None: not known)."""

    def __init__(self, message: str, stale_s: float | None = None) -> None:
        super().__init__(message)
        self.stale_s = stale_s


class MotorModelMismatchError(TransportError):
    """A motor answered a ping with another model number than the arm profile expects."""


class MotorHardwareError(TransportError):
    """A motor reports a hardware error (Alert bit / Hardware Error Status register)."""


class WatchdogTrippedError(TransportError):
    """A motor's Bus Watchdog tripped (the host was silent longer than its time): the motor went
    limp in current control and ignores goal writes until the watchdog is cleared. The bus itself
    still answers."""


class StaleStateError(TransportError):
    """write_currents was called after a failed read_state (the command would be stale)."""


class SensorTimeoutError(TransportError):
    """The force sensor did not deliver a complete record within its deadline."""


class SimulationDivergedError(CraneHilError):
    """The simulated plant's state became non-finite or huge (MuJoCo reset it): the simulation
    cannot go on."""


class SafetyFault(CraneHilError):
    """The safety supervisor stopped the run."""
