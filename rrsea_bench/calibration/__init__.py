"""Fitting the model to measured data: the spring (and dynamics) from one log, the simulator's
physics from a bench's logs.
"""
