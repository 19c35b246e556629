"""Run logs: the MCAP schema, the writer (and its process), the reader, recovery of a cut log, and
the run folder a run writes into.
"""
