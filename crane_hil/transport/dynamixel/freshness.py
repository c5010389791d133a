"""Is a status packet the answer to the request just sent? The motors' Realtime Tick says.

Protocol 2.0 status packets carry no sequence number: a reply that arrives late (a slow USB
adapter, the U2D2's FTDI latency timer at its default 16 ms instead of 1 ms, a busy emulator)
after its own request timed out lands in the next transaction's wait and looks like that
transaction's answer. Flushing the input before each request (dynamixel-sdk's ``clearPort``
does) cannot help: the late reply comes after the flush. Each motor's Realtime Tick (address
120, ms, wraps after 32767) read in the same block tells when the motor took the data, on its
own clock; :class:`ReplyClock` maps it onto the host's.

The mapping needs no synchronisation. For every reply ``t_recv - tick`` is the clock offset
plus the reply's age (plus up to 1 ms for the tick's truncation), so its minimum over the replies
seen so far is the offset plus the age of the freshest reply ever seen. A reply's *excess age*
(its ``t_recv - tick`` above that minimum) is then how much older it is than the freshest; a
reply whose excess age is more than the time since its request was sent (plus the tick's 1 ms)
was taken before the request went out: it answers an earlier one. Late replies only raise
``t_recv - tick``, so they never corrupt the minimum; a fresher one lowers it. The minimum is
let rise at :data:`DRIFT` (two quartz clocks' worst disagreement, generously) so that the
motor's clock running slower than the host's does not look like ageing.
"""

from __future__ import annotations

#: the Realtime Tick's period, ms (0..32767, 1 ms per count; facts/dynamixel-x-series.md)
TICK_WRAP_MS = 32768
_HALF_WRAP_MS = TICK_WRAP_MS // 2
#: the tick's resolution, ms: it counts whole milliseconds
TICK_RESOLUTION_MS = 1.0
#: how fast the minimum may rise: 200 ppm, twice the sum of two +-50 ppm crystals
DRIFT = 2e-4


def _wrapped(ms: float) -> float:
    """``ms`` reduced to (-16384, 16384]: differences of tick-based times across a wrap."""
    return (ms + _HALF_WRAP_MS) % TICK_WRAP_MS - _HALF_WRAP_MS


class ReplyClock:
    """The offset between each motor's Realtime Tick and the host clock (ms), learnt from the
    replies, and the check of a reply against its request (see the module docstring)."""

    def __init__(self, n: int) -> None:
        self._base: list[float | None] = [None] * n  # min of (t_recv - tick), ms, per motor
        self._at = 0.0  # host ms of the last update (the minimum's drift runs from there)

    def reset(self) -> None:
        """Forget the offsets (a reboot restarts a motor's tick)."""
        self._base = [None] * len(self._base)

    def stale_by_ms(self, t_send_ms: float, t_recv_ms: float, ticks) -> float:
        """How long before the request went out (``t_send_ms``, host ms) the oldest motor's data
        of this reply (received at ``t_recv_ms``, Realtime Tick ``ticks`` per motor) was taken,
        ms, beyond the tick's resolution: > 0 means the reply answers an earlier request.
        A fresh reply (<= 0) updates the offsets; a stale one leaves them as they were."""
        base = self._base
        rise = DRIFT * (t_recv_ms - self._at)
        round_trip = t_recv_ms - t_send_ms
        worst = -round_trip
        excess = []
        for i, tick in enumerate(ticks):
            b = base[i]
            if b is None:
                excess.append(None)
                continue
            e = _wrapped(t_recv_ms - tick - b - rise)  # this reply's age above the freshest's
            excess.append(e)
            if e - round_trip > worst:
                worst = e - round_trip
        stale = worst - TICK_RESOLUTION_MS
        if stale > 0:
            return stale
        for i, e in enumerate(excess):
            if e is None:
                base[i] = _wrapped(t_recv_ms - ticks[i])
            else:
                base[i] = _wrapped(base[i] + rise + min(e, 0.0))
        self._at = t_recv_ms
        return stale
