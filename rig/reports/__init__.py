"""Figures and report files made from results."""
