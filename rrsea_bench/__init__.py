"""rrsea-bench: bench tests and data acquisition for rotary series elastic actuators."""

from typing import Any


def __getattr__(name: str) -> Any:
    # __version__ on first use: importlib.metadata costs ~0.1 s, which the recorder's writer
    # process (and anything else that never asks) need not pay at start-up.
    if name != "__version__":
        raise AttributeError(f"module 'rrsea_bench' has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version

    try:
        value = version("rrsea-bench")
    except PackageNotFoundError:  # running from a source tree that was never installed
        value = "0.0.0+unknown"
    globals()["__version__"] = value
    return value
