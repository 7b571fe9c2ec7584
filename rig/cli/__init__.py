"""The `gimbal-rig` command line: parsing arguments and printing results; the work is done by rig.jobs."""
