"""The INNFOS SCA drive on python-can: its commands, state requests and parameter reads (see motors.py)."""

from __future__ import annotations

import math
import time

from rrsea_bench.devices import innfos
from rrsea_bench.errors import DeviceOperationError, DeviceTimeout
from rrsea_bench.hw.bench import MotorBench
from rrsea_bench.hw.motors import MotorDriver
from rrsea_bench.types import Command, DriveMode


class InnfosDriver(MotorDriver):
    """INNFOS SCA: state by the CVP read (0x94), the error word read every few requests."""

    def __init__(self, settings: MotorBench, torque_constant_nm_per_a: float) -> None:
        super().__init__(settings, torque_constant_nm_per_a)
        self.current_max_a = math.nan
        self.powered = False
        self._requests = 0
        self._acks: dict[int, int] = {}

    @property
    def current_range_a(self) -> float:
        """Current_Max, once read (`start`): the full scale of every current frame."""
        return self.current_max_a if math.isfinite(self.current_max_a) else math.inf

    def start(self, timeout_s: float) -> None:
        give_up = time.perf_counter() + timeout_s
        self._read_register(innfos.Cmd.READ_CURRENT_MAX, give_up)
        self._read_register(innfos.Cmd.READ_ERROR, give_up)
        self.wait_for_state(max(give_up - time.perf_counter(), 0.05))

    def enable(self) -> None:
        self._acks.pop(innfos.Cmd.SET_POWER, None)
        self.send(innfos.set_power(True))
        if not self._await(innfos.Cmd.SET_POWER, time.perf_counter() + 0.2):
            raise DeviceTimeout(f"{self.label}: no answer to power on")
        if self._acks[innfos.Cmd.SET_POWER] != 1:
            raise DeviceOperationError(f"{self.label}: power on refused by the drive")
        self.powered = True
        self._set_mode(DriveMode.CURRENT)
        self.send(innfos.set_current(0.0, self.current_max_a))

    def disable(self) -> None:
        if self.bus is not None:
            self.send(innfos.set_power(False))  # the maker: power off before the supply is cut
        self.powered = False
        self.mode = DriveMode.OFF

    def request(self) -> None:
        if self.pending:
            return
        self.send(innfos.read(innfos.Cmd.READ_CVP))
        self._asked()
        self._requests += 1
        poll = self.settings.error_poll_ticks
        if self._requests % poll == 0:
            self.send(innfos.read(innfos.Cmd.READ_ERROR))
        if self._requests % poll == poll // 2:   # between the error reads, at the same rate
            self.send(innfos.read(innfos.Cmd.READ_MOTOR_TEMPERATURE))

    def command(self, command: Command, torque_ff_nm: float = 0.0) -> None:
        # torque_ff_nm is not sent: the SCA's position mode takes no torque over CAN, nor needs
        # one (its cascade's velocity-loop integrator carries a steady load with no position error).
        if command.mode == DriveMode.OFF:
            if self.powered:
                self.disable()
            return
        if not self.powered:
            self.enable()
        if command.mode != self.mode:
            self._set_mode(command.mode)
        if command.mode == DriveMode.CURRENT:
            self.send(innfos.set_current(command.current_a, self.current_max_a))
        elif command.mode == DriveMode.VELOCITY:
            self.send(innfos.set_velocity(command.velocity_rad_s))
        else:
            self.send(innfos.set_position(command.position_rad + self.settings.angle_offset_rad))

    def describe_error(self) -> str:
        return f"error word {self.error:#06x} ({innfos.describe_error(self.error)})"

    def _set_mode(self, mode: DriveMode) -> None:
        innfos_mode = {DriveMode.CURRENT: innfos.Mode.CURRENT, DriveMode.VELOCITY: innfos.Mode.VELOCITY,
                       DriveMode.POSITION: innfos.Mode.POSITION}[mode]
        self.send(innfos.set_mode(innfos_mode))
        self.mode = mode

    def _handle(self, data: bytes) -> bool:
        if not data:
            return False
        cmd = data[0]
        if cmd == innfos.Cmd.READ_CVP and len(data) == 8:
            if not self.pending:
                self.late_replies += 1
                return False
            self.pending = False
            cvp = innfos.decode_cvp(data, self.current_max_a)
            self.position_rad = cvp.position_rad - self.settings.angle_offset_rad
            self.velocity_rad_s, self.current_a = cvp.velocity_rad_s, cvp.current_a
            return True
        if cmd == innfos.Cmd.READ_ERROR and len(data) == 3:
            self.error = int(innfos.decode_error(data))
            self._acks[cmd] = 1
        elif cmd == innfos.Cmd.READ_MOTOR_TEMPERATURE and len(data) >= 3:
            self.temperature_c = innfos.decode_temperature(data)
        elif cmd == innfos.Cmd.READ_CURRENT_MAX and len(data) >= 3:
            self.current_max_a = innfos.decode_current_max(data)
            self._acks[cmd] = 1
        elif len(data) >= 2:
            self._acks[cmd] = data[1]
        return False

    def _read_register(self, command: innfos.Cmd, give_up_s: float) -> None:
        while time.perf_counter() < give_up_s:
            self._acks.pop(command, None)
            self.send(innfos.read(command))
            if self._await(command, min(give_up_s, time.perf_counter() + 0.05)):
                return
        raise DeviceTimeout(f"{self.label}: no answer to {command.name} (0x{command:02X})")

    def _await(self, command: int, deadline_s: float) -> bool:
        while command not in self._acks:
            msg = self._recv(max(deadline_s - time.perf_counter(), 0.0))
            if msg is None:
                return False
            self._handle(bytes(msg.data))
        return True


    # -- bench tools: identity, parameters, stop (not used by the loop) -------------------

    def query(self, frame: bytes, reply_command: int, timeout_s: float, reply_bytes: int = 0) -> bytes:
        """Send `frame`, return the first reply starting with `reply_command` (of `reply_bytes`
        bytes, if given); other frames are taken in as usual. Unanswered: one line naming it."""
        give_up = time.perf_counter() + timeout_s
        self.send(frame)
        while (left := give_up - time.perf_counter()) > 0.0:
            msg = self._recv(left)
            if msg is None:
                break
            data = bytes(msg.data)
            if data and data[0] == reply_command and (not reply_bytes or len(data) == reply_bytes):
                return data
            self._handle(data)
        raise DeviceTimeout(f"{self.label}: no answer to 0x{frame[0]:02X} within {timeout_s:g} s")

    def read_identity(self, timeout_s: float) -> dict[str, object]:
        """Serial number, Current_Max, bus voltage, power state, mode and error word (after start)."""
        serial = innfos.decode_serial(self.query(bytes([innfos.READ_SERIAL]), innfos.READ_SERIAL,
                                                 timeout_s, 5))
        voltage = innfos.decode_voltage(self.query(bytes([innfos.READ_VOLTAGE]), innfos.READ_VOLTAGE,
                                                   timeout_s, 3))
        return {"model": "INNFOS SCA", "serial": serial, "current_max_a": self.current_max_a,
                "bus_voltage_v": voltage, "powered": self.read_power(timeout_s),
                "mode": innfos.Mode(self.query(innfos.read(innfos.Cmd.READ_MODE), innfos.Cmd.READ_MODE,
                                               timeout_s, 2)[1]).name.lower(),
                "error_word": self.error, "errors": innfos.describe_error(self.error),
                "firmware": "not readable over CAN (the vendor SDK has no such command)"}

    def read_power(self, timeout_s: float) -> bool:
        """Whether the drive is powered on (enabled), as it says itself."""
        return bool(self.query(innfos.read(innfos.Cmd.READ_POWER), innfos.Cmd.READ_POWER, timeout_s, 2)[1])

    def read_parameters(self, timeout_s: float) -> dict[str, float]:
        """Every parameter of innfos.PARAMS, in its vendor unit (Current_Max read by start)."""
        out = {}
        for name, param in innfos.PARAMS.items():
            size = {"state": 2, "iq8": 3}.get(param.scale, 5)
            reply = self.query(bytes([param.read]), param.read, timeout_s, size)
            out[name] = innfos.decode_param_value(param, reply, self.current_max_a)
        return out

    def write_parameter(self, name: str, value: float, timeout_s: float) -> None:
        """Write one parameter; the drive's refusal is one line naming it."""
        param = innfos.PARAMS[name]
        frame = innfos.encode_param_write(param, value, self.current_max_a)
        if self.query(frame, param.write, timeout_s, 2)[1] != 1:
            raise DeviceOperationError(f"{self.label}: the drive refused {name} = {value:g}")

    def save_parameters(self, timeout_s: float) -> None:
        """Make the parameters written survive a power cycle (the SDK's W4_Save)."""
        if self.query(bytes([innfos.SAVE_PARAMETERS]), innfos.SAVE_PARAMETERS, timeout_s, 2)[1] != 1:
            raise DeviceOperationError(f"{self.label}: the drive refused to save its parameters")

    def force_off(self, timeout_s: float) -> str:
        """Zero current, then power off, whatever state a program left the drive in; what it was.
        Current_Max (which scales the zero-current frame) and the error word are read first."""
        C = innfos.Cmd
        self.current_max_a = innfos.decode_current_max(self.query(innfos.read(C.READ_CURRENT_MAX),
                                                                  C.READ_CURRENT_MAX, timeout_s, 3))
        error = self.query(innfos.read(C.READ_ERROR), C.READ_ERROR, timeout_s, 3)
        self.error = int(innfos.decode_error(error))
        was_powered = self.read_power(timeout_s)
        if was_powered:
            self.query(innfos.set_mode(innfos.Mode.CURRENT), innfos.Cmd.SET_MODE, timeout_s, 2)
            self.send(innfos.set_current(0.0, self.current_max_a))
        if not self.query(innfos.set_power(False), innfos.Cmd.SET_POWER, timeout_s, 2)[1]:
            raise DeviceOperationError(f"{self.label}: power off refused by the drive")
        self.powered = False
        self.mode = DriveMode.OFF
        if self.read_power(timeout_s):
            raise DeviceOperationError(f"{self.label}: still powered after power off")
        return "was powered on" if was_powered else "was already off"
