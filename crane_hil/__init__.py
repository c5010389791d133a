"""crane-hil: a hardware-in-the-loop servo driver for the CRANE-X7 with momentum-regulation safety.

Data path: devices -> transport -> loop -> control -> transport -> devices, with a recorder listening.
"""

__version__ = "0.1.0"
