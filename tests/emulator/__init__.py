"""Specifications of the plant emulator: truth model, wire behaviour, processes."""
