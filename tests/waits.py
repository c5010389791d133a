"""How long a functional test waits for a device that answers from a thread of the test process.

A functional test checks what a reply says, not when it comes: its wait only bounds a reply that
never comes, so it has to outlast anything the host can do to a reply that does come:

* a freeze of the whole VM: tens of ms about once a minute, 57 ms measured on the 2-core test
  machine, 90 ms once under heavy load (README "Timing policy");
* the interpreter lock: a thread that wakes for a request waits for it up to the switch interval
  (5 ms, CPython's default, which the suite leaves alone), and a reply passes through at most
  three threads (the emulator's, a driver's reader thread, the test's): 15 ms;
* another process keeping a core busy: the scheduler runs a woken thread within a few time
  slices (a few ms on this kernel); a niced suite on a host shared with un-niced work waits
  longer: the in-process emulator's slowest reply there was 160 ms.

That is under 0.3 s in the worst case seen, so :data:`REPLY_WAIT_S` is 0.5 s. Waiting that long
costs nothing when the reply comes (the driver sleeps in ``select`` until it does); a test that
expects silence (a dropped reply, an absent ID) waits :data:`SILENCE_WAIT_S` instead, which is
safe because no reply is coming to be late.

Tests of wall-clock behaviour do not use these: they are marked ``realtime`` and take their
bounds from the timing policy.
"""

#: the longest a functional test waits for a reply from an in-process device, s
REPLY_WAIT_S = 0.5
REPLY_WAIT_MS = REPLY_WAIT_S * 1e3
#: the wait of a transaction that is expected to get no reply, s
SILENCE_WAIT_S = 0.02
SILENCE_WAIT_MS = SILENCE_WAIT_S * 1e3


def newest_within(sensor, wait_s: float = REPLY_WAIT_S):
    """Call ``sensor.read_newest()`` (as the loop does, once per tick) until it gives a sample;
    AssertionError if none has come within ``wait_s``."""
    import time

    end = time.monotonic() + wait_s
    while time.monotonic() < end:
        sample = sensor.read_newest()
        if sample is not None:
            return sample
        time.sleep(0.0005)
    raise AssertionError(f"no record within {wait_s} s")
