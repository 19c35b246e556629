"""Errors a user can act on: each prints as one line naming the file, field or device."""


class BenchError(Exception):
    """Base of every error the CLI reports as one line with exit code 2."""


class ConfigError(BenchError):
    """A parameter, protocol or bench file is malformed or holds an out-of-range value."""


class DataError(BenchError):
    """Recorded or imported data cannot be used for what was asked."""


class DiskFull(DataError):
    """The disk filled while writing; what was written before is intact."""


class BackendError(BenchError):
    """A backend cannot be found, configured, or refuses a command."""


class RunAborted(BenchError):
    """A run ended before its protocol did; the reason is in the log."""
