"""Faults the emulators inject, and the text form ``crane-hil emulate --fault SPEC`` takes.

Every fault fires at a time ``at`` (seconds on the *run clock*: since the first Torque Enable = 1
the Dynamixel emulator accepts, i.e. since the driver started the run; a fault with ``at`` never
fires before torque has been switched on), or at a tick ``tick`` (the number of Goal Current Sync
Writes received), or at once when neither is given; not both. In the text form each kind takes
only its own keys (:data:`FAULT_FORMS`), each once, and ``id`` must be a motor on the bus.

Kinds, by what they act on:

* replies of the arm bus: ``drop`` (the next ``count`` replies are not sent), ``corrupt`` (their
  CRC is wrong), ``delay`` (they leave ``ms`` late); ``id`` limits them to replies carrying that
  motor's data; ``count=all`` = every reply from then on;
* motors: ``hwerror`` (latch Hardware Error Status ``bits`` on ``id``; a REBOOT clears them, unless
  ``persist=1``: the cause stays, e.g. the motor is still too hot, and a reboot latches them
  again), ``voltage`` (Present Input Voltage reads ``v`` volts on every motor, or on ``id``; no
  error bit is raised by it);
* what a motor hears: ``deaf`` (motor ``id`` misses every ``every``-th register write meant for it,
  in a Write, Sync Write or Bulk Write, from then on: a line that loses some packets; with
  ``every=1`` it takes none. It still answers reads, unless a ``drop`` says otherwise);
* the arm port: ``disconnect`` (the pty goes away: its master is closed, so the driver's next
  transaction fails; the motors keep running on their own, so their Bus Watchdog trips);
* the DynPick sensor: ``ft-silent`` (no more answers), ``ft-freeze`` (the last record again and
  again), ``ft-saturate`` (``axis`` 0..5 at its ``level``, high or low), ``ft-garble`` (the next
  ``count`` records corrupted).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from crane_hil.errors import ConfigError

REPLY_KINDS = ("drop", "corrupt", "delay")
MOTOR_KINDS = ("hwerror", "voltage")
#: faults that stay once due and act on each write a motor would take (REPLY_KINDS stay too)
WRITE_KINDS = ("deaf",)
PORT_KINDS = ("disconnect",)
SENSOR_KINDS = ("ft-silent", "ft-freeze", "ft-saturate", "ft-garble")
FAULT_KINDS = REPLY_KINDS + MOTOR_KINDS + WRITE_KINDS + PORT_KINDS + SENSOR_KINDS
FAULT_FORMS = (
    "drop:id=3,at=2.5,count=5", "corrupt:id=4,at=1.0[,count=N]",
    "delay:ms=10,at=3[,id=N][,count=N]", "hwerror:id=5,bits=0x20,at=4[,persist=1]",
    "voltage:v=9.0,at=T[,id=N]", "deaf:id=4,every=2,at=T", "disconnect:at=T", "ft-silent:at=T",
    "ft-freeze:at=T",
    "ft-saturate:axis=2,at=T[,level=low]", "ft-garble:at=T[,count=N]",
)
#: what the time keys mean, appended to every grammar error
TIME_BASE = ("at = s since the first torque enable (the run start), tick = N Goal Current "
             "Sync Writes")
_KEYS = {"id": int, "at": float, "tick": int, "count": float, "ms": float, "bits": int,
         "persist": int, "v": float, "axis": int, "level": str, "every": int}
_FIELD = {"id": "dxl_id", "v": "volts"}
_WHEN = ("at", "tick")
#: the keys each kind takes besides at / tick (FAULT_FORMS); any other is refused, not ignored
_KIND_KEYS = {
    "drop": ("id", "count"), "corrupt": ("id", "count"), "delay": ("ms", "id", "count"),
    "hwerror": ("id", "bits", "persist"), "voltage": ("v", "id"), "deaf": ("id", "every"),
    "disconnect": (), "ft-silent": (),
    "ft-freeze": (), "ft-saturate": ("axis", "level"), "ft-garble": ("count",),
}
#: the longest reply delay, ms: far past any driver's read timeout (a longer one is a drop)
MAX_DELAY_MS = 10_000.0


@dataclass
class Fault:
    """One injected fault (see the module docstring for the kinds).

    dxl_id: the motor it concerns (None = any reply, or every motor for ``voltage``; required for
    ``hwerror``); count: replies or records affected (``math.inf`` = all from then on); ms: delay;
    bits: Hardware Error Status bits; persist: a reboot latches ``bits`` again (the cause stays);
    volts: input voltage, V; axis / level: the saturated DynPick
    channel (0..5 = Fx..Mz) and "high" or "low"; every: a ``deaf`` motor misses every
    every-th write (``heard`` counts those it was sent since); at / tick: when it fires (run
    clock s / Goal Current Sync Write count); neither = at once.
    """

    kind: str
    dxl_id: int | None = None
    count: float = 1
    ms: float = 0.0
    bits: int = 0
    persist: bool = False
    volts: float = 0.0
    axis: int = 2
    level: str = "high"
    every: int = 2
    heard: int = 0
    at: float | None = None
    tick: int | None = None
    announced: bool = False

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            allowed = ", ".join(FAULT_KINDS)
            raise ConfigError(f"unknown fault kind {self.kind!r}; allowed: {allowed}")
        if self.kind == "hwerror" and (self.dxl_id is None or not 0 < self.bits <= 0xFF):
            raise ConfigError("a hwerror fault needs id=N and bits=0x01..0xFF")
        if self.kind == "deaf" and (self.dxl_id is None or self.every < 1):
            raise ConfigError("a deaf fault needs id=N and every=1 or more (1: every write missed)")
        if self.persist not in (0, 1):
            raise ConfigError("persist must be 0 or 1 (1: a reboot latches the bits again)")
        self.persist = bool(self.persist)
        if self.kind == "delay" and not 0 < self.ms <= MAX_DELAY_MS:
            raise ConfigError(f"a delay fault needs 0 < ms <= {MAX_DELAY_MS:g} (longer: use drop)")
        if self.kind == "voltage" and not (math.isfinite(self.volts) and self.volts > 0):
            raise ConfigError("a voltage fault needs v > 0 (volts)")
        if self.kind == "ft-saturate" and (not 0 <= self.axis <= 5
                                           or self.level not in ("high", "low")):
            raise ConfigError("an ft-saturate fault needs axis=0..5 and level=high or low")
        count = float(self.count)
        if not (count == math.inf or count.is_integer()) or count < 1:
            raise ConfigError("fault count must be a whole number >= 1 (or 'all')")
        if self.at is not None and not (math.isfinite(self.at) and self.at >= 0):
            raise ConfigError("at must be a finite number >= 0 s (since the first torque enable)")
        if self.tick is not None and self.tick < 0:
            raise ConfigError("tick must be >= 0 (Goal Current Sync Writes)")
        if self.at is not None and self.tick is not None:
            raise ConfigError("give at or tick, not both")

    def due(self, run_time: float | None, tick: int) -> bool:
        """Whether the fault is active at run clock ``run_time`` (None: torque never came on)."""
        if self.at is not None and (run_time is None or run_time < self.at):
            return False
        return not (self.tick is not None and tick < self.tick)

    def describe(self) -> str:
        """The fault in the ``--fault`` text form."""
        parts = []
        if self.dxl_id is not None:
            parts.append(f"id={self.dxl_id}")
        if self.kind == "hwerror":
            parts.append(f"bits=0x{self.bits:02X}")
            if self.persist:
                parts.append("persist=1")
        if self.kind == "delay":
            parts.append(f"ms={self.ms:g}")
        if self.kind == "voltage":
            parts.append(f"v={self.volts:g}")
        if self.kind == "ft-saturate":
            parts += [f"axis={self.axis}", f"level={self.level}"]
        if self.kind == "deaf":
            parts.append(f"every={self.every}")
        if self.kind in (*REPLY_KINDS, "ft-garble") and self.count != 1:
            parts.append("count=all" if math.isinf(self.count) else f"count={self.count:g}")
        if self.at is not None:
            parts.append(f"at={self.at:g}")
        if self.tick is not None:
            parts.append(f"tick={self.tick}")
        return f"{self.kind}:{','.join(parts)}"


def parse_fault(
    spec: str, ids: tuple[int, ...] | None = None, max_volts: float | None = None
) -> Fault:
    """Parse ``kind:key=value,...`` (see :data:`FAULT_FORMS`); ConfigError lists every form.
    ``ids``: the Dynamixel IDs on the bus, which ``id`` must be one of (None: not checked);
    ``max_volts``: the most the motors' Present Input Voltage register holds, V (None: not
    checked; :func:`register_max_volts`)."""
    allowed = f"allowed forms: {'; '.join(FAULT_FORMS)} ({TIME_BASE})"
    m = re.fullmatch(r"\s*([\w-]+)\s*:?\s*(.*)", spec)
    if not m or m.group(1) not in FAULT_KINDS:
        raise ConfigError(f"bad fault {spec!r}; {allowed}")
    kind, rest = m.group(1), m.group(2)
    args: dict[str, object] = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, sep, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not sep:
            raise ConfigError(f"bad fault {spec!r}: {item!r}; {allowed}")
        takes = ", ".join((*_KIND_KEYS[kind], *_WHEN))
        if key not in _KEYS:
            raise ConfigError(f"bad fault {spec!r}: unknown key {key!r}; {kind} takes {takes}")
        if key not in (*_KIND_KEYS[kind], *_WHEN):
            raise ConfigError(f"bad fault {spec!r}: {kind} takes no {key} (it takes {takes})")
        if _FIELD.get(key, key) in args:
            raise ConfigError(f"bad fault {spec!r}: {key} is given twice")
        try:
            if key == "count" and value == "all":
                parsed: object = math.inf
            elif _KEYS[key] is int:
                parsed = int(value, 0)
            else:
                parsed = _KEYS[key](value)
        except ValueError:
            raise ConfigError(f"bad fault {spec!r}: {item!r} is not a number; {allowed}") from None
        args[_FIELD.get(key, key)] = parsed
    if ids is not None and args.get("dxl_id", ids[0]) not in ids:
        raise ConfigError(
            f"bad fault {spec!r}: id={args['dxl_id']} is no motor on the bus; IDs: "
            f"{', '.join(map(str, ids))}"
        )
    try:
        fault = Fault(kind, **args)  # type: ignore[arg-type]
    except ConfigError as exc:
        raise ConfigError(f"bad fault {spec!r}: {exc}; {allowed}") from None
    if kind == "voltage" and max_volts is not None and fault.volts > max_volts:
        raise ConfigError(
            f"bad fault {spec!r}: v={fault.volts:g} is more than Present Input Voltage holds: "
            f"0 < v <= {max_volts:g} V"
        )
    return fault


def register_max_volts(register) -> float:
    """The largest voltage an unsigned Present Input Voltage register (a profile's
    :class:`~crane_hil.profiles.registers.Register`) can hold, V."""
    return (2 ** (8 * register.size) - 1) * register.scale
