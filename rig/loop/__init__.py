"""The gyro-paced control cycle, its safety, and the injection signals it adds at sample boundaries."""
