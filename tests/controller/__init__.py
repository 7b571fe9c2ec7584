"""Specifications of the controller design: the paper's figures, with tolerances."""
