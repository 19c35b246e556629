"""Many runs: sweeps over parameter-file fields on an engine (local or Dask), `run all`, their
worker processes and reports.
"""
