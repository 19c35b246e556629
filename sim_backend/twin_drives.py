"""Drive twins on a python-can bus: an INNFOS SCA (its setpoint and parameter frames) and an MIT
drive, each driving the twin plant and answering as the real drive does, misbehaving as told."""

from __future__ import annotations

import contextlib
import heapq
import math
import threading
import time

import can
import numpy as np

from rrsea_bench.devices import innfos, mit
from rrsea_bench.types import Command, DriveMode
from sim_backend.devices import DeviceTwin, FaultKind, Faults
from sim_backend.twin_plant import PdCommand, TwinPlant
from sim_backend.twin_slcan import SlcanAdapterBus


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
        self._temperature_rng = np.random.default_rng([motor_id, 22])   # the sensor's own noise

    def reported_temperature_c(self) -> float:
        """The winding's temperature as the drive's sensor reads it now."""
        noise = self.plant.params.sim.temperature_noise_c
        return self.plant.read().winding_c + noise * float(self._temperature_rng.standard_normal())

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
        if cmd == C.READ_MOTOR_TEMPERATURE:
            return innfos.encode_temperature(self.reported_temperature_c())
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
            dlc=self.reply_dlc, bus_voltage_v=self.bus_voltage_v,
            temperature_c=max(0, min(255, round(self.reported_temperature_c()))),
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
