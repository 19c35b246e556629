"""Imported by the forkserver of a sweep or of `run all` before anything else, and by nothing
else: it ties the forkserver to the command that started it (rrsea_bench.sweep.worker_process)."""

from rrsea_bench.sweep.worker_process import die_with_parent

die_with_parent()
