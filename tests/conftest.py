"""Suite-wide settings.

The byte-level emulators run in a thread of the test process, next to dynamixel-sdk, whose receive
loop busy-waits. CPython hands the interpreter lock to a waiting thread only every switch interval
(5 ms by default), which is longer than a reply deadline sized to a 2 ms period; 0.2 ms keeps the
emulator thread responsive without changing what is tested.
"""

import sys

sys.setswitchinterval(0.0002)
