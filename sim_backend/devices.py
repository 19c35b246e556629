"""Device twins: the twin plant behind emulated devices speaking the real protocols.

An INNFOS SCA or an MIT drive on a python-can bus, AksIM-2 encoders on pseudo-terminals, a
Net F/T RDT server on UDP, and an slcan adapter on a pseudo-terminal so that a separate
process reaches the CAN twin with python-can's own `slcan` interface. Each twin can be told
to misbehave (`Faults`) from some time after the drive was first enabled.
"""

from __future__ import annotations

import contextlib
import enum
import heapq
import math
import os
import select
import socket
import threading
import time
import tty
from dataclasses import dataclass
from typing import Any

import can

from rrsea_bench.devices import aksim2, innfos, mit, netft
from rrsea_bench.types import Command, DriveMode
from sim_backend.twin_plant import PdCommand, TwinPlant


class FaultKind(enum.Enum):
    NONE = "none"
    CAN_DROP = "can-drop"                 # the drive's replies stop reaching the bus
    CAN_LATE = "can-late"                 # every reply arrives `late_s` after it was due
    CAN_DROP_ONE = "can-drop-one"         # a single reply lost: must not stop the run
    DRIVE_FAULT = "drive-fault"           # the drive reports an error (locked rotor)
    MOTOR_SILENT = "motor-silent"         # the drive stops answering and acting
    ENCODER_ERROR = "encoder-error"       # the outer encoder sets its error bit
    SERIAL_GARBAGE = "serial-garbage"     # the outer encoder's line carries noise
    UDP_LOSS = "udp-loss"                 # the F/T sensor's records stop arriving
    SENSOR_STATUS = "sensor-status"       # the F/T sensor reports a bad status


@dataclass
class Faults:
    """Which fault to inject, and when: seconds after the drive was first enabled (≤ 0: from
    the start, before the drive is ever enabled)."""

    kind: FaultKind = FaultKind.NONE
    after_s: float = math.inf
    late_s: float = 0.2   # later than any watchdog the twins' bench files set
    enabled_at_s: float = math.inf
    hit_at_s: float = math.nan   # perf_counter time the fault first acted

    def active(self, kind: FaultKind) -> bool:
        if self.kind is not kind:
            return False
        if self.after_s > 0.0 and time.perf_counter() - self.enabled_at_s < self.after_s:
            return False
        if self.hit_at_s != self.hit_at_s:
            self.hit_at_s = time.perf_counter()
        return True

    def drive_enabled(self) -> None:
        if self.enabled_at_s == math.inf:
            self.enabled_at_s = time.perf_counter()


class DeviceTwin:
    """A twin served by the reactor: file descriptors to watch, and optionally a next deadline."""

    def fds(self) -> list[int]:
        return []

    def on_readable(self, fd: int) -> None:
        pass

    def next_due_s(self) -> float:
        """perf_counter time of the next timed action, inf if none."""
        return math.inf

    def on_due(self, now_s: float) -> None:
        pass


class Reactor:
    """One thread serving every twin: a select over all their descriptors and deadlines, so
    the twins never wait for each other's turn at the interpreter lock."""

    def __init__(self, twins: list[DeviceTwin]) -> None:
        self.twins = twins
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rrsea-twin-reactor", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        owners = {fd: twin for twin in self.twins for fd in twin.fds()}
        fds = list(owners)
        while not self._stop.is_set():
            due = min((t.next_due_s() for t in self.twins), default=math.inf)
            timeout = min(0.05, max(0.0, due - time.perf_counter()))
            ready = select.select(fds, [], [], timeout)[0]
            for fd in ready:
                owners[fd].on_readable(fd)
            now = time.perf_counter()
            for twin in self.twins:
                if twin.next_due_s() <= now:
                    twin.on_due(now)


# -- CAN: the drives --------------------------------------------------------------------------


class _CanDrive(DeviceTwin):
    """A drive on a CAN bus; replies may be held back (late) by the fault injector. On an
    slcan adapter it is served by the reactor; on `virtual` (no descriptor) by its own thread."""

    def __init__(self, bus: can.BusABC, plant: TwinPlant, motor_id: int, faults: Faults) -> None:
        self.bus, self.plant, self.id, self.faults = bus, plant, motor_id, faults
        self.reply_id = motor_id          # the arbitration id the drive answers on
        self.received: list[bytes] = []   # every frame sent to the drive, for the tests
        self._held: list[tuple[float, int, bytes]] = []
        self._n = 0
        self._dropped_one = False

    def fds(self) -> list[int]:
        return [self.bus.fd] if isinstance(self.bus, SlcanAdapterBus) else []

    def on_readable(self, fd: int) -> None:
        # A few frames at a time: the reactor's other twins must not wait behind a backlog.
        for _ in range(4):
            msg = self.bus.recv(0.0)
            if msg is None:
                return
            self._on_frame(msg)

    def next_due_s(self) -> float:
        return self._held[0][0] if self._held else math.inf

    def on_due(self, now_s: float) -> None:
        while self._held and self._held[0][0] <= now_s:
            self._send(heapq.heappop(self._held)[2])

    def serve_forever(self, stop: threading.Event) -> None:
        """The loop of a drive on a bus without a descriptor (python-can's `virtual`)."""
        while not stop.is_set():
            msg = self.bus.recv(min(0.05, max(0.0, self.next_due_s() - time.perf_counter())))
            if msg is not None:
                self._on_frame(msg)
            self.on_due(time.perf_counter())

    def _on_frame(self, msg: can.Message) -> None:
        if msg.arbitration_id != self.id or msg.is_error_frame:
            return
        data = bytes(msg.data)
        self.received.append(data)   # on the wire, whether or not the drive still listens
        if self.faults.active(FaultKind.MOTOR_SILENT):
            return
        reply = self.handle(data)
        if reply is not None:
            self._reply(reply)

    def handle(self, data: bytes) -> bytes | None:
        raise NotImplementedError

    def _reply(self, data: bytes) -> None:
        f = self.faults
        if f.active(FaultKind.CAN_DROP):
            return
        if f.active(FaultKind.CAN_DROP_ONE) and not self._dropped_one:
            self._dropped_one = True
            return
        if f.active(FaultKind.CAN_LATE):
            self._n += 1
            heapq.heappush(self._held, (time.perf_counter() + f.late_s, self._n, data))
            return
        self._send(data)

    def _send(self, data: bytes) -> None:
        with contextlib.suppress(can.CanError):
            self.bus.send(can.Message(arbitration_id=self.reply_id, data=data, is_extended_id=False))


class InnfosDrive(_CanDrive):
    """An INNFOS SCA (QDD-NU80-6): current, velocity and position modes, power on/off."""

    def __init__(self, bus: can.BusABC, plant: TwinPlant, motor_id: int, faults: Faults,
                 current_max_a: float = 33.0) -> None:
        super().__init__(bus, plant, motor_id, faults)
        self.current_max_a = current_max_a
        self.powered = False
        self.mode = innfos.Mode.CURRENT
        self.parameters = dict(INNFOS_PARAMETERS)   # what a parameter read answers (vendor units)
        self.serial = bytes.fromhex("1A2B3C4D")
        self.saved = False                          # a save (0x0D) since the last parameter write

    def handle(self, data: bytes) -> bytes | None:
        C = innfos.Cmd
        cmd = data[0]
        if cmd == C.READ_CVP:
            r = self.plant.read()
            return innfos.encode_cvp(r.motor_position_rad, r.motor_velocity_rad_s, r.motor_current_a,
                                     self.current_max_a)
        if cmd in (C.SET_CURRENT, C.SET_VELOCITY, C.SET_POSITION):
            self._setpoint(data)
            return None
        if cmd == C.READ_ERROR:  # IQ8, as the vendor's SDK reads it
            word = int(innfos.ErrorBit.LOCKED_ROTOR) if self.faults.active(FaultKind.DRIVE_FAULT) else 0
            return innfos.encode_error(word)
        if cmd == C.HEARTBEAT:
            return bytes([C.HEARTBEAT, 1])
        if cmd == C.READ_CURRENT_MAX:
            return bytes([C.READ_CURRENT_MAX]) + innfos.to_iq(self.current_max_a, 8, 16).to_bytes(2, "big",
                                                                                                 signed=True)
        if cmd == C.SET_POWER and len(data) == 2:
            self.powered = bool(data[1])
            if self.powered:
                self.faults.drive_enabled()
            self.plant.set_command(Command(DriveMode.CURRENT) if self.powered else Command(DriveMode.OFF))
            return bytes([C.SET_POWER, 1])
        if cmd == C.READ_POWER:
            return bytes([C.READ_POWER, int(self.powered)])
        if cmd == C.SET_MODE and len(data) == 2:
            self.mode = innfos.Mode(data[1])
            return bytes([C.SET_MODE, 1])
        if cmd == C.READ_MODE:
            return bytes([C.READ_MODE, int(self.mode)])
        if cmd == C.CLEAR_ERROR:
            return bytes([C.CLEAR_ERROR, 1])
        return self._parameter(data)

    def _setpoint(self, data: bytes) -> None:
        if not self.powered:
            return
        cmd, value = innfos.decode_setpoint(data)
        C = innfos.Cmd
        expected = {C.SET_CURRENT: innfos.Mode.CURRENT, C.SET_VELOCITY: innfos.Mode.VELOCITY,
                    C.SET_POSITION: innfos.Mode.POSITION}[cmd]
        if expected != self.mode:
            return  # the SCA ignores a setpoint for another mode
        if cmd == innfos.Cmd.SET_CURRENT:
            value = max(-1.0, min(1.0, value))
            command = Command(DriveMode.CURRENT, current_a=value * self.current_max_a)
        elif cmd == innfos.Cmd.SET_VELOCITY:
            rad_s = value * innfos.FULL_SCALE_RPM * math.pi / 30.0
            command = Command(DriveMode.VELOCITY, velocity_rad_s=rad_s)
        else:
            command = Command(DriveMode.POSITION, position_rad=value * 2.0 * math.pi)
        self.plant.set_command(command)


    def _parameter(self, data: bytes) -> bytes | None:
        """Parameter reads and writes, the serial number, the bus voltage and save, answered as
        the vendor SDK expects; None for a command it does not know."""
        cmd = data[0]
        if cmd == innfos.READ_SERIAL:
            return bytes([cmd]) + self.serial
        if cmd == innfos.READ_VOLTAGE:
            return bytes([cmd]) + innfos.to_iq(24.0, 10, 16).to_bytes(2, "big", signed=True)
        if cmd == innfos.SAVE_PARAMETERS:
            self.saved = True
            return bytes([cmd, 1])
        for name, param in innfos.PARAMS.items():
            if cmd == param.read and len(data) == 1:
                return innfos.encode_param_reply(param, self.parameters[name], self.current_max_a)
            if cmd == param.write:
                try:
                    value = innfos.decode_param_value(param, data, self.current_max_a)
                except ValueError:
                    return bytes([cmd, 0])
                self.parameters[name] = value
                self.saved = False
                return bytes([cmd, 1])
        return None


# What the twin INNFOS drive holds (vendor units; plausible for a QDD-NU80-6, not the maker's).
INNFOS_PARAMETERS: dict[str, float] = {
    "current_loop_p": 0.35, "current_loop_i": 0.02, "velocity_loop_p": 1.5, "velocity_loop_i": 0.01,
    "position_loop_p": 12.0, "position_loop_i": 0.0,
    "velocity_loop_output_low": -1.0, "velocity_loop_output_high": 1.0,
    "position_loop_output_low": -0.5, "position_loop_output_high": 0.5,
    "current_limit_a": 30.0, "velocity_limit_rpm": 3000.0,
    "position_limit_high_rev": 64.0, "position_limit_low_rev": -64.0, "position_limit_enabled": 0.0,
    "current_filter_bandwidth": 100.0, "velocity_filter_bandwidth": 50.0, "position_filter_bandwidth": 50.0,
    "inverter_protect_temperature_c": 80.0, "inverter_recover_temperature_c": 60.0,
    "motor_protect_temperature_c": 90.0, "motor_recover_temperature_c": 70.0,
}


class MitDrive(_CanDrive):
    """A drive as bgkatz/motorcontrol's firmware runs it (stm32f4xx_it.c, can.c): every frame
    is answered, on the master id, with the state packed before the frame is acted on; the
    position field wraps; set-zero (0xFE) is honoured out of motor mode only (fsm.c)."""

    def __init__(self, bus: can.BusABC, plant: TwinPlant, motor_id: int, faults: Faults,
                 limits: mit.MitLimits | None = None, master_id: int = 0, reply_dlc: int = 7,
                 bus_voltage_v: float = 24.0) -> None:
        super().__init__(bus, plant, motor_id, faults)
        if reply_dlc not in mit.REPLY_DLCS:
            raise ValueError(f"MIT twin: reply DLC {reply_dlc}, expected one of {mit.REPLY_DLCS}")
        self.limits = limits or mit.MitLimits()
        self.reply_id, self.reply_dlc, self.bus_voltage_v = master_id, reply_dlc, bus_voltage_v
        self.motor_mode = False
        self.zero_rad = 0.0   # the plant's motor angle where the drive reads 0

    def handle(self, data: bytes) -> bytes | None:
        if len(data) != 8:
            return None
        r = self.plant.read()
        lim = self.limits
        reply = mit.encode_reply(
            self.id, r.motor_position_rad - self.zero_rad,
            max(-lim.v_max_rad_s, min(lim.v_max_rad_s, r.motor_velocity_rad_s)),
            max(-lim.t_max_nm, min(lim.t_max_nm, r.motor_current_a * self.plant.k_m)),
            dlc=self.reply_dlc, bus_voltage_v=self.bus_voltage_v, temperature_c=30,
            error=1 if self.faults.active(FaultKind.DRIVE_FAULT) else 0, limits=lim)
        if data == mit.ENTER_MOTOR_MODE:
            self.motor_mode = True
            self.faults.drive_enabled()
            self.plant.set_command(Command(DriveMode.CURRENT))
        elif data == mit.EXIT_MOTOR_MODE:
            self.motor_mode = False
            self.plant.set_command(Command(DriveMode.OFF))
        elif data == mit.SET_ZERO:
            if not self.motor_mode:
                self.zero_rad = r.motor_position_rad
        elif self.motor_mode:
            p, v, kp, kd, t = mit.decode_command(data, lim)
            # The firmware's PD works on its own (zeroed) multi-turn angle.
            self.plant.set_command(PdCommand(p + self.zero_rad, v, kp, kd, t, lim.t_max_nm))
        return reply


# -- slcan: a USB-CAN adapter on a pseudo-terminal ---------------------------------------------


class SlcanAdapterBus(can.BusABC):
    """The adapter's side of an slcan link: reads the host's ASCII commands from a pty master,
    acknowledges them, and passes frames both ways."""

    def __init__(self, master_fd: int, **kwargs: Any) -> None:
        self.fd = master_fd
        self._buffer = bytearray()
        self._lines: list[bytes] = []
        self._write_lock = threading.Lock()
        self.is_open = False
        super().__init__(channel=f"pty:{master_fd}", **kwargs)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        give_up = None if timeout is None else time.perf_counter() + timeout
        while True:
            while self._lines:
                msg = self._command(self._lines.pop(0))
                if msg is not None:
                    return msg, False
            wait = None if give_up is None else max(0.0, give_up - time.perf_counter())
            ready, _, _ = select.select([self.fd], [], [], wait)
            if not ready:
                return None, False
            try:
                chunk = os.read(self.fd, 4096)
            except OSError:  # the host closed its end: nothing to read until it reopens
                time.sleep(0.01)
                chunk = b""
            self._buffer += chunk
            *lines, rest = self._buffer.split(b"\r")
            self._buffer = bytearray(rest)
            self._lines.extend(map(bytes, lines))

    def _command(self, line: bytes) -> can.Message | None:
        if not line:
            return None
        kind = line[:1]
        if kind == b"t" and len(line) >= 5:
            dlc = int(line[4:5], 16)
            data = bytes.fromhex(line[5:5 + 2 * dlc].decode())
            return can.Message(arbitration_id=int(line[1:4], 16), data=data, is_extended_id=False,
                               timestamp=time.time())
        if kind in (b"O", b"L"):
            self.is_open = True
        elif kind == b"C":
            self.is_open = False
        if kind in (b"O", b"L", b"C", b"S", b"s", b"V", b"N", b"F", b"Z"):
            self._write(b"\r")
        return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self.is_open:
            return  # a closed adapter puts nothing on the bus
        self._write(f"t{msg.arbitration_id:03X}{msg.dlc:d}{bytes(msg.data).hex().upper()}\r".encode())

    def _write(self, data: bytes) -> None:
        with self._write_lock, contextlib.suppress(OSError):
            os.write(self.fd, data)

    def shutdown(self) -> None:
        super().shutdown()


def open_pty() -> tuple[int, int, str]:
    """(master fd, slave fd, slave path); the slave raw, and held open so that the master never
    sees a hang-up between the host's opens."""
    master, slave = os.openpty()
    tty.setraw(slave)
    return master, slave, os.ttyname(slave)


# -- serial: the plate encoders ----------------------------------------------------------------


class AksimEncoders(DeviceTwin):
    """The two plate encoders, each on its own pseudo-terminal, answering 'd'."""

    def __init__(self, plant: TwinPlant, faults: Faults, resolution_bits: int) -> None:
        self.plant, self.faults, self.bits = plant, faults, resolution_bits
        self.ports = {name: open_pty() for name in ("inner", "outer")}
        self._names = {master: name for name, (master, _, _) in self.ports.items()}

    def path(self, name: str) -> str:
        return self.ports[name][2]

    def fds(self) -> list[int]:
        return list(self._names)

    def on_readable(self, fd: int) -> None:
        try:
            data = os.read(fd, 64)
        except OSError:  # the host has closed its end for now
            time.sleep(0.001)
            return
        for _ in range(data.count(aksim2.REQUEST)):
            self._answer(fd, self._names[fd])

    def _answer(self, fd: int, name: str) -> None:
        f = self.faults
        broken = name == "outer"
        if broken and f.active(FaultKind.SERIAL_GARBAGE):
            reply = os.urandom(aksim2.REPLY_BYTES).replace(aksim2.REQUEST, b"\x00")
        else:
            r = self.plant.read()
            angle = r.inner_rad if name == "inner" else r.outer_rad
            error = broken and f.active(FaultKind.ENCODER_ERROR)
            reply = aksim2.encode_reply(angle, self.bits, error=error, status=0x0001 if error else 0)
        with contextlib.suppress(OSError):
            os.write(fd, reply)

    def close(self) -> None:
        for master, slave, _ in self.ports.values():
            os.close(master)
            os.close(slave)


# -- UDP: the Net F/T sensor -------------------------------------------------------------------


class NetFtServer(DeviceTwin):
    """RDT on 127.0.0.1: answers bias and stop at once; streams a record every `period_s`,
    as many as the request's sample count asks (0: until stopped)."""

    def __init__(self, plant: TwinPlant, faults: Faults, counts_per_torque: float = 1_000_000.0,
                 raw_offset_nm: float = 0.35, period_s: float = 0.001) -> None:
        self.plant, self.faults = plant, faults
        self.counts_per_torque = counts_per_torque
        self.raw_offset_nm = raw_offset_nm   # what the gauges read unloaded, before a bias
        self.resolution_nm = plant.params.sensors.torque_sensor_resolution_nm
        self.period_s = period_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.0)
        self.port = self.sock.getsockname()[1]
        self.client: tuple[str, int] | None = None
        self.requests: list[tuple[netft.RdtCommand, int]] = []   # every request received, for the tests
        self._remaining = 0   # records still to send; 0 = until stopped
        self._bias_nm = 0.0
        self._sequence = 0
        self._next_s = 0.0

    def fds(self) -> list[int]:
        return [self.sock.fileno()]

    def on_readable(self, fd: int) -> None:
        with contextlib.suppress(OSError, ValueError):
            data, address = self.sock.recvfrom(64)
            command, count = netft.decode_request(data)
            self.requests.append((command, count))
            if command in netft.STREAMING:
                self.client = address
                self._remaining = count
                self._next_s = time.perf_counter()
            elif command == netft.RdtCommand.STOP:
                self.client = None
            elif command == netft.RdtCommand.BIAS:
                self._bias_nm = self._raw_nm()

    def next_due_s(self) -> float:
        return self._next_s if self.client else math.inf

    def on_due(self, now_s: float) -> None:
        # Behind by more than a period (the thread was not scheduled): skip, as a sensor's own
        # clock would, rather than burst records to catch up.
        self._next_s = max(self._next_s + self.period_s, now_s)
        self._stream()

    def _raw_nm(self) -> float:
        torque = self.plant.read().sensor_torque_nm
        return (0.0 if torque != torque else torque) + self.raw_offset_nm

    def _stream(self) -> None:
        self._sequence += 1
        client = self.client
        assert client is not None
        if self._remaining:   # a counted request: this many records, then the stream ends
            self._remaining -= 1
            if self._remaining == 0:
                self.client = None
        if self.faults.active(FaultKind.UDP_LOSS):
            return
        torque = self._raw_nm() - self._bias_nm
        if self.resolution_nm > 0:
            torque = round(torque / self.resolution_nm) * self.resolution_nm
        counts = (0, 0, 0, 0, 0, round(torque * self.counts_per_torque))
        status = 0x80000000 if self.faults.active(FaultKind.SENSOR_STATUS) else 0
        record = netft.encode_record(self._sequence, self._sequence, status, counts)
        with contextlib.suppress(OSError):
            self.sock.sendto(record, client)

    def close(self) -> None:
        self.sock.close()
