"""python-can's slcan bus, reading what is waiting at once instead of one byte per read().

python-can 4.6.1 `slcanBus._read` calls `read(1)` for every byte: about 27 system calls for
one frame (hardbyte/python-can#2027). The merged fix (#2028) reads everything waiting and
takes whole lines from the buffer; until a release carries it, `open_bus` uses this subclass
for `interface = "slcan"`. Same wire format, same constructor, same errors.
"""

from __future__ import annotations

from typing import Any

import can
import serial
from can.exceptions import error_check
from can.interfaces.slcan import slcanBus

# The first python-can release known to read slcan lines whole; from it on, the shim stands aside.
_FIXED_IN = (4, 7)


class FastSlcanBus(slcanBus):
    """slcanBus whose `_read` takes whole lines out of one read of everything waiting."""

    def _read(self, timeout: float | None) -> str | None:
        deadline = serial.Timeout(timeout)  # type: ignore[arg-type]  # None: no deadline (its stub says float)
        port = self.serialPortOrig
        with error_check("Could not read from serial device"):
            while True:
                line = self._take_line()
                if line is not None:
                    return line
                data = port.read(max(1, port.in_waiting))
                if data:
                    self._buffer.extend(data)
                elif deadline.expired():
                    return None

    def has_buffered_line(self) -> bool:
        return self._OK in self._buffer or self._ERROR in self._buffer or not self._queue.empty()

    def _take_line(self) -> str | None:
        """The oldest complete line (ending in CR, or BEL for an error) in the buffer, if any."""
        buffer = self._buffer
        ends = [i for i in (buffer.find(self._OK), buffer.find(self._ERROR)) if i >= 0]
        if not ends:
            return None
        end = min(ends) + 1
        line = buffer[:end].decode()
        del buffer[:end]
        return line


def buffered(bus: can.BusABC) -> bool:
    """True if `bus` holds a whole frame already read from its port: a select() on the port's
    descriptor would not see it. Only the shim reads ahead; any other bus holds none."""
    return isinstance(bus, FastSlcanBus) and bus.has_buffered_line()


def shim_needed(version: str = can.__version__) -> bool:
    """True while the installed python-can still reads slcan one byte at a time."""
    parts = tuple(int(p) for p in version.split(".")[:2] if p.isdigit())
    return parts < _FIXED_IN


def open_bus(interface: str, channel: str, bitrate: int, **options: Any) -> can.BusABC:
    """`can.Bus(...)`, with the slcan read shim where the installed python-can needs it."""
    if interface == "slcan" and shim_needed():
        return FastSlcanBus(channel=channel, bitrate=bitrate, **options)
    return can.Bus(interface=interface, channel=channel, bitrate=bitrate, **options)
