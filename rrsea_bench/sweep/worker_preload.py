"""Imported by the forkserver of a sweep, of `run all` or of `calib fit-bench` before anything
else, and by nothing else: it ties the forkserver to the command that started it
(rrsea_bench.sweep.worker_process)."""

from rrsea_bench.sweep.worker_process import forkserver_started

forkserver_started()
