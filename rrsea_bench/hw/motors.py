"""Motor drivers on python-can: what every drive shares (this module), the INNFOS SCA protocol
(innfos_motor.py) and the MIT protocol (mit_motor.py).

One state request is out at a time. The backend asks right after each command, so the
answer travels while the loop sleeps and `collect(deadline)` takes it at the next tick. A
request unanswered by its deadline is given up; an answer after that is late: counted, not
used. Angles are at the drive's output, in the bench's frame (the bench file's offset removed).
"""

from __future__ import annotations

import logging
import math
import select
import time
from abc import ABC, abstractmethod

import can

from rrsea_bench.errors import DeviceOpenError, DeviceOperationError, DeviceTimeout
from rrsea_bench.hw.bench import MotorBench
from rrsea_bench.hw.slcan import buffered, open_bus
from rrsea_bench.hw.watchdog import Watchdog
from rrsea_bench.types import Command, DriveMode

# -vv: every frame sent and received, as `candump` shows it (id#data, hex).
logger = logging.getLogger(__name__)


class MotorDriver(ABC):
    """The state of one drive and the frames that command it."""

    def __init__(self, settings: MotorBench, torque_constant_nm_per_a: float) -> None:
        self.settings = settings
        self.k_m = torque_constant_nm_per_a
        self.bus: can.BusABC | None = None
        self._fd: int | None = None
        self.position_rad = math.nan
        self.velocity_rad_s = math.nan
        self.current_a = math.nan
        self.temperature_c = math.nan   # the winding's, as the drive reports it (not every drive does)
        self.error = 0            # the drive's own error word or code, 0 = healthy
        self.watchdog = Watchdog()
        self.late_replies = 0     # answers to requests already given up
        self.garbled_frames = 0   # lines the interface could not parse (python-can's slcan raises)
        self.pending = False      # a state request is out, unanswered
        self.mode = DriveMode.OFF
        self.reply_ids = frozenset((settings.id,))   # the arbitration ids the drive answers on
        self._log_frames = False  # read once when the bus opens: no cost a frame when not asked

    @property
    def label(self) -> str:
        s = self.settings
        return f"motor '{s.protocol}' id {s.id} ({s.interface} {s.channel})"

    @property
    def current_range_a(self) -> float:
        """The largest current a command to this drive can carry, A: beyond it the drive (or
        its frame's encoding) clips. Infinite where the drive has not said."""
        return math.inf

    def open(self) -> None:
        s = self.settings
        try:
            self.bus = open_bus(s.interface, s.channel, s.bitrate, **s.options)
        except Exception as e:  # python-can raises many kinds, by interface
            raise DeviceOpenError(f"{self.label}: cannot open the CAN bus: {e}") from e
        self._log_frames = logger.isEnabledFor(logging.DEBUG)
        try:
            fd = self.bus.fileno()
            self._fd = fd if isinstance(fd, int) and fd >= 0 else None
        except (NotImplementedError, OSError, AttributeError):
            self._fd = None

    def close(self) -> None:
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None

    def _asked(self) -> None:
        self.pending = True
        self.watchdog.asked()

    def send(self, data: bytes) -> None:
        assert self.bus is not None
        if self._log_frames:
            logger.debug("%s → %03X#%s", self.label, self.settings.id, data.hex().upper())
        try:
            self.bus.send(can.Message(arbitration_id=self.settings.id, data=data, is_extended_id=False))
        except can.CanError as e:
            raise DeviceOperationError(f"{self.label}: send failed: {e}") from e

    def drain(self) -> None:
        """Handle whatever has arrived, without waiting."""
        while (msg := self._recv(0.0)) is not None:
            self._handle(bytes(msg.data))

    def collect(self, deadline_s: float) -> bool:
        """Receive until the pending request is answered or the deadline passes; True if it
        was. Unanswered by then, the request is given up."""
        while self.pending:
            msg = self._recv(max(deadline_s - time.perf_counter(), 0.0))
            if msg is None:
                self.pending = False
                return False
            if self._handle(bytes(msg.data)):
                self.watchdog.answered()
                return True
        return False

    def wait_for_state(self, timeout_s: float) -> None:
        """Start-up: ask until the drive answers with its state."""
        give_up = time.perf_counter() + timeout_s
        while time.perf_counter() < give_up:
            if not self.pending:
                self.request()
            if self.collect(min(give_up, time.perf_counter() + 0.02)):
                return
        raise DeviceTimeout(f"{self.label}: no answer within {timeout_s:g} s")

    def _recv(self, timeout_s: float) -> can.Message | None:
        """The next frame from the drive, or None after timeout_s. Where the interface has a
        file descriptor, wait on it with select: polling python-can's slcan costs far more."""
        assert self.bus is not None
        deadline = time.perf_counter() + timeout_s
        fd = self._fd
        while True:
            # A partial line completes only with new bytes: the descriptor tells the truth, but
            # for whole lines the bus already read into its own buffer (the slcan shim's).
            left = max(0.0, deadline - time.perf_counter())
            if fd is not None and not buffered(self.bus) and not select.select([fd], [], [], left)[0]:
                return None
            try:
                msg = self.bus.recv(0.0 if fd is not None else left)
            except can.CanError as e:
                raise DeviceOperationError(f"{self.label}: receive failed: {e}") from e
            except ValueError:
                # A line cut short (a signal landed mid-read) or corrupted on the wire: python-can's
                # slcan raises on it. One lost frame; the watchdog judges the drive, not this.
                self.garbled_frames += 1
                continue
            if msg is None:
                if fd is None:
                    return None
                continue
            if self._log_frames:
                logger.debug("%s ← %03X#%s%s", self.label, msg.arbitration_id, bytes(msg.data).hex().upper(),
                             "" if msg.arbitration_id in self.reply_ids else " (not this drive's: ignored)")
            if msg.arbitration_id in self.reply_ids and not msg.is_error_frame:
                return msg

    @abstractmethod
    def start(self, timeout_s: float) -> None:
        """Find the drive and read its state and error word; the drive stays disabled."""

    @abstractmethod
    def enable(self) -> None: ...

    @abstractmethod
    def disable(self) -> None:
        """Stop driving current; leave the motor free."""

    @abstractmethod
    def request(self) -> None:
        """Ask for the drive's state (sets `pending`) unless a request is already out."""

    @abstractmethod
    def command(self, command: Command, torque_ff_nm: float = 0.0) -> None:
        """Send `command`. In position mode `torque_ff_nm` (N·m at the drive's output) is the
        torque the setpoint is expected to take, for a drive whose position loop adds one."""

    @abstractmethod
    def _handle(self, data: bytes) -> bool:
        """Take in one frame from the drive; True if it answered the pending state request."""

    @abstractmethod
    def describe_error(self) -> str: ...
