"""The CRANE-X7 model the controller uses (Pinocchio, built from the same MJCF MuJoCo loads)."""
