"""The controller side: the cascade PI torque controller, the fixed-rate loop that runs it, its
linearised model and the tuning that sets its gains.
"""
