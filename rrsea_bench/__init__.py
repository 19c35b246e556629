"""rrsea-bench: bench tests and data acquisition for rotary series elastic actuators."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("rrsea-bench")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"
