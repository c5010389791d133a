"""MuJoCo physics behind the simulated bus and the device emulators."""
