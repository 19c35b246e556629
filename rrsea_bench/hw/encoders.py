"""RLS AksIM-2 encoders on asynchronous serial (pyserial): request 'd', read the 6-byte reply."""

from __future__ import annotations

import logging
import math
import os
import select
import time

import serial

from rrsea_bench.devices import aksim2
from rrsea_bench.errors import DeviceOpenError, DeviceOperationError, DeviceTimeout
from rrsea_bench.hw.bench import EncoderBench
from rrsea_bench.hw.watchdog import Watchdog

# -vv: every request and reply, hex.
logger = logging.getLogger(__name__)


class AksimEncoder:
    """One plate encoder, direction and offset from the bench file. `angle_rad` starts in (-π, π]
    and counts whole turns from there: a free output (`drag`, `cogging`) turns through ±π, and a
    plate cannot turn half a revolution between two readings at the loop's rate."""

    def __init__(self, name: str, settings: EncoderBench, reply_wait_s: float) -> None:
        self.name = name
        self.settings = settings
        self.reply_wait_s = reply_wait_s
        self.port: serial.Serial | None = None
        self.angle_rad = math.nan
        self.watchdog = Watchdog()
        self.error = False        # the last reply had nE low: its position is not valid
        self.warnings = 0         # replies with nW low (valid, near a limit): counted, not fatal
        self.bad_replies = 0      # malformed replies: wrong echo or length (garbage on the line)
        self.problem = ""
        self._log_frames = False  # read once when the port opens

    @property
    def label(self) -> str:
        return f"encoder '{self.name}' ({self.settings.port})"

    def open(self) -> None:
        try:
            self.port = serial.Serial(self.settings.port, self.settings.baudrate, timeout=self.reply_wait_s)
            self.angle_rad = math.nan  # a new session counts turns from its first reading
            self._log_frames = logger.isEnabledFor(logging.DEBUG)
        except (serial.SerialException, OSError, ValueError) as e:
            raise DeviceOpenError(f"{self.label}: cannot open: {e}") from e

    def close(self) -> None:
        if self.port is not None:
            self.port.close()
            self.port = None

    def request(self) -> None:
        assert self.port is not None
        try:
            if self.port.in_waiting:  # bytes left from a late or broken reply: start clean
                self.port.reset_input_buffer()
            # os.write on the port's descriptor: pyserial's write() costs ~10x more per byte sent.
            os.write(self.port.fileno(), aksim2.REQUEST)
            self.watchdog.asked()
            if self._log_frames:
                logger.debug("%s → %s", self.label, aksim2.REQUEST.hex())
        except (serial.SerialException, OSError) as e:
            raise DeviceOperationError(f"{self.label}: write failed: {e}") from e

    def collect(self, deadline_s: float | None = None) -> bool:
        """Read the reply to the last request, waiting until deadline_s (perf_counter; default
        reply_wait from now); True if it was valid. The tick's devices share one deadline, so
        late replies cost the tick that wait once, not once per device."""
        assert self.port is not None
        if deadline_s is None:
            deadline_s = time.perf_counter() + self.reply_wait_s
        fd = self.port.fileno()
        data = b""
        try:
            while len(data) < aksim2.REPLY_BYTES:
                left = deadline_s - time.perf_counter()
                if not select.select([fd], [], [], max(0.0, left))[0]:
                    break
                data += os.read(fd, aksim2.REPLY_BYTES - len(data))
        except OSError as e:
            raise DeviceOperationError(f"{self.label}: read failed: {e}") from e
        if self._log_frames:
            logger.debug("%s ← %s", self.label, data.hex() or "(nothing by the deadline)")
        if len(data) < aksim2.REPLY_BYTES:  # the rest, if it comes, is dropped at the next request
            self.problem = "no reply" if not data else f"reply cut short at the deadline ({data.hex()})"
            return False
        try:
            reading = aksim2.decode_reply(data)
        except ValueError:
            self.bad_replies += 1
            self.problem = f"malformed reply {data.hex()}"
            return False
        self.error = reading.error
        if reading.error:
            self.problem = f"error bit set (status {reading.status:#06x})"
            return False
        self.warnings += reading.warning
        s = self.settings
        angle = s.direction * reading.angle_rad - math.radians(s.offset_deg)
        angle = math.remainder(angle, 2.0 * math.pi)
        if self.angle_rad == self.angle_rad:
            angle = self.angle_rad + math.remainder(angle - self.angle_rad, 2.0 * math.pi)
        self.angle_rad = angle
        self.watchdog.answered()
        return True

    def wait_for_reading(self, timeout_s: float) -> None:
        give_up = time.perf_counter() + timeout_s
        while time.perf_counter() < give_up:
            self.request()
            if self.collect():
                return
            if self.error:
                raise DeviceOperationError(f"{self.label}: {self.problem}")
            time.sleep(0.005)
        raise DeviceTimeout(f"{self.label}: {self.problem or 'no reply'} within {timeout_s:g} s")

def align_turns(inner: AksimEncoder, outer: AksimEncoder) -> None:
    """Count the outer plate's turns from the inner's: a free output may rest near ±π, where
    the two first readings fall either side of the wrap though the spring between is relaxed."""
    outer.angle_rad = inner.angle_rad + math.remainder(outer.angle_rad - inner.angle_rad, 2.0 * math.pi)
