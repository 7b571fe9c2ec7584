"""Specifications of the rig layer: configuration, the loop, procedures, jobs, the command line."""
