"""Procedures as generators of typed steps (stepped sine, multisine, excitation), the scheduler that runs them."""
