"""Specifications of the identification EKF."""
