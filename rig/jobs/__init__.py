"""What each command does, as functions that the command line and Python scripts both call: design, run, identify, accept, demo."""
