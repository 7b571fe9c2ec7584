"""The paper's controller design: plant model, weights, frequency-shaped
LQG/LTR synthesis, robustness tests, reduction, discretization and the
run-time controller. Pure math: no I/O, no threads, no clocks.
"""
