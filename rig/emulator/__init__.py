"""The plant emulator: the gimbal, its two amplifiers and its gyro, across the wire."""
