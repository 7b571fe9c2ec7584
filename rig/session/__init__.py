"""A session on the rig: opening the hardware (or the emulator), real-time policy, the run directory and its sample log."""
