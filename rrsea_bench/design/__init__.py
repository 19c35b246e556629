"""Choosing a design before a unit is built: the spring element's design space (paper Fig. 4) and
the controller's gains for a target bandwidth, each checked on the simulator.
"""
