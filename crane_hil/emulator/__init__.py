"""Byte-level device emulators (Dynamixel bus, DynPick sensor) backed by the simulated plant."""
