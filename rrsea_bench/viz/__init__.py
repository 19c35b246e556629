"""Rerun dashboards: where a dashboard goes (file, served, native viewer), live during a run or
from a log.
"""
