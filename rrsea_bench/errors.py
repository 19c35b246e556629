"""Errors a user can act on: each prints as one line naming the file, field or device."""

import re
import signal

# What stops a command as Ctrl-C does: kill (SIGTERM), a terminal or ssh session closed (SIGHUP),
# Ctrl-\ (SIGQUIT). Python ignores SIGPIPE: a closed output pipe is a BrokenPipeError instead.
STOP_SIGNALS: tuple[signal.Signals, ...] = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT") if hasattr(signal, name))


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


class Terminated(BaseException):
    """A stop signal other than SIGINT (its name is the message: SIGTERM, SIGHUP, SIGQUIT). A
    BaseException, as KeyboardInterrupt is: raised inside a library's `except Exception`
    (python-can wraps errors in its own), it must not be turned into a device error."""


# A URL's password (scheme://user:PASSWORD@host, greedy to the token's last "@", so a password
# holding "@" or "/" is covered whole; a missing "//" of a mistyped URL too) and a libpq-style
# password=... (a DSN or a URL's query).
_URL_PASSWORD = re.compile(r"(\b[A-Za-z][A-Za-z0-9+.\-]*:/*[^\s:/@]*:)[^\s]*(@)")
_USERINFO = re.compile(r"((?:^|[\s/])[^\s:/@]+:)(?!/|\*\*\*@)[^\s]*(@)")   # user:pw@, no scheme before
_KEY_PASSWORD = re.compile(r"(\b\w*pass(?:word|phrase)?=)[^\s&;]*", re.IGNORECASE)   # sslpassword= too


def redact(text: str) -> str:
    """`text` with every credential it may hold replaced by ***: for every message, log line and
    crash file that may quote a --catalog URL or a command line. Never raises."""
    text = _USERINFO.sub(r"\1***\2", _URL_PASSWORD.sub(r"\1***\2", text))
    return _KEY_PASSWORD.sub(r"\1***", text)
