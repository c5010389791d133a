"""Suite-wide settings.

The byte-level emulators of some tests run in a thread of the test process. CPython hands the
interpreter lock to a waiting thread only every switch interval (5 ms by default), longer than a
reply deadline sized to a 2 ms period; 0.2 ms keeps the emulator thread responsive. The emulator
tests themselves now wait in select (BoundedPortHandler), but with another process keeping a core
busy they still failed without this (seen once, pings unanswered), so it stays.
"""

import sys

sys.setswitchinterval(0.0002)
