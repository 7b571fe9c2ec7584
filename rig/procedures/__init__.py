"""Procedures as generators of typed steps, the scheduler that runs them, and the excitation signals they use."""
