"""The backend side of the pipeline: the lifecycle and registry every backend plugs into, the
safety supervisor every backend runs, the loop's clocks.
"""
