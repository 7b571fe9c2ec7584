"""Parameter identification: a continuous-discrete EKF (filterpy) estimates
inertia J and viscous friction B_v from live data (paper §3, eq 13–15).
Pure math: no I/O, no threads, no clocks.
"""
