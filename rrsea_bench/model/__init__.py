"""The actuator's model: parameter files, the nonlinear spring, the design space and what the paper
reports.
"""
