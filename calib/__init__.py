"""Actuator parameter and calibration files (TOML); this file makes them package data."""
