"""The plant emulator: the gimbal, its two amplifiers and its gyro, on the other side of the wire."""
