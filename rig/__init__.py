"""The rig: CLI, configuration, the control loop, scheduler and procedures,
reports, and the plant emulator (the other side of the wire)."""
