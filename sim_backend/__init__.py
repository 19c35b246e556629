"""Simulated RRSEAns bench: the plant, its output fixtures, and the `sim` backend."""
