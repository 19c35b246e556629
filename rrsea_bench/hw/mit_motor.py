"""A drive of the MIT protocol (bgkatz/motorcontrol, CubeMars) on python-can (see motors.py)."""

from __future__ import annotations

import time

from rrsea_bench.devices import mit
from rrsea_bench.errors import BackendError, DeviceOperationError, DeviceTimeout
from rrsea_bench.hw.bench import MotorBench
from rrsea_bench.hw.motors import MotorDriver
from rrsea_bench.types import Command, DriveMode


class MitDriver(MotorDriver):
    """MIT protocol: every frame is answered with the drive's state, so a command is its own
    state request. Replies come on the master id (bgkatz/motorcontrol's CAN_MASTER, 0 unless
    set; hosts such as TMotorCANControl listen on every id) and are told apart by byte 0, the
    motor id. Replies on the drive's own id are taken too: that firmware with CAN_MASTER set
    to the drive's id does so, as did this project's twins before. The position field wraps
    every 65536 counts (2·p_max·65536/65535): the driver unwraps it, in counts."""

    def __init__(self, settings: MotorBench, torque_constant_nm_per_a: float) -> None:
        super().__init__(settings, torque_constant_nm_per_a)
        self.limits = settings.mit.limits
        self._last_frame = mit.torque_command(0.0, self.limits)
        self._counts: int | None = None   # the position field, unwrapped: any integer
        self.wrong_dlc: int | None = None  # a reply of another length than motor.mit.reply_dlc
        self.reply_ids = frozenset((settings.mit.master_id, settings.id))
        # The reply length: the bench file's, or (0) the first reply's, held from then on.
        self.reply_dlc: int | None = settings.mit.reply_dlc or None
        self._motion_rad: float | None = None   # speed mode: where the commanded speeds lead
        self._motion_at_s = 0.0

    @property
    def current_range_a(self) -> float:
        """t_max of the frame's torque field, as current through the torque constant."""
        return self.limits.t_max_nm / self.k_m

    def start(self, timeout_s: float) -> None:
        try:
            self.wait_for_state(timeout_s)
        except BackendError as e:
            if self.wrong_dlc is None:
                raise
            said = (f"the bench file says motor.mit.reply_dlc = {self.reply_dlc}"
                    if self.settings.mit.reply_dlc else f"its first reply had {self.reply_dlc}")
            raise DeviceOperationError(f"{e}: it replies with DLC {self.wrong_dlc}, {said}") from e

    def enable(self) -> None:
        self._last_frame = mit.torque_command(0.0, self.limits)
        self._send_frame(mit.ENTER_MOTOR_MODE)
        self.mode = DriveMode.CURRENT

    def disable(self) -> None:
        if self.bus is not None:
            self._send_frame(mit.EXIT_MOTOR_MODE)
        self.mode = DriveMode.OFF

    def request(self) -> None:
        # With no frame out, repeat the last command (outside motor mode the drive answers a
        # zero-torque frame without acting on it).
        if not self.pending:
            idle = mit.torque_command(0.0, self.limits)
            self._send_frame(self._last_frame if self.mode != DriveMode.OFF else idle)

    def command(self, command: Command, torque_ff_nm: float = 0.0) -> None:
        s, lim = self.settings.mit, self.limits
        if command.mode == DriveMode.OFF:
            if self.mode != DriveMode.OFF:
                self.disable()
            return
        if self.mode == DriveMode.OFF:
            self.enable()
        if command.mode == DriveMode.CURRENT:
            frame = mit.torque_command(command.current_a * self.k_m, lim)
        elif command.mode == DriveMode.VELOCITY:
            behind_rad = self._commanded_motion_rad(command.velocity_rad_s) - self.position_rad
            t_ff = max(-lim.t_max_nm, min(lim.t_max_nm, s.velocity_ki_nm_per_rad * behind_rad))
            frame = mit.encode_command(0.0, command.velocity_rad_s, 0.0, s.velocity_kd_nms_per_rad, t_ff, lim)
        else:
            # The firmware's PD compares p_des with its multi-turn angle, not the wrapped field:
            # the target is absolute (within ±p_max, the field's range).
            # τ = kp·(p_des − p) + kd·(v_des − v) + t_ff: with the spring's torque as t_ff the
            # PD holds only what the model missed. Within the t_ff field's range, said here
            # rather than left to the encoder's silent clamp.
            target = command.position_rad + self.settings.angle_offset_rad
            t_ff = max(-lim.t_max_nm, min(lim.t_max_nm, torque_ff_nm))
            frame = mit.encode_command(target, 0.0, s.position_kp_nm_per_rad, s.position_kd_nms_per_rad,
                                       t_ff, lim)
        self.mode = command.mode
        self._last_frame = frame
        self._send_frame(frame)

    def _commanded_motion_rad(self, velocity_rad_s: float) -> float:
        """Where the speeds told since the drive was first told one would have taken the motor
        (drive frame): the integral of the speed error, as a position. The firmware's PD is not
        given it as p_des: a target that steps once a command, against kp, makes a torque
        sawtooth of kp·v·Δt (2.4 N·m at 12 rad/s), and each reply samples it at its low."""
        now = time.perf_counter()
        if self.mode != DriveMode.VELOCITY or self._motion_rad is None:
            self._motion_rad = self.position_rad
        else:
            self._motion_rad += velocity_rad_s * (now - self._motion_at_s)
        self._motion_at_s = now
        return self._motion_rad

    def describe_error(self) -> str:
        return f"error code {self.error} ({mit.CUBEMARS_ERRORS.get(self.error, 'unknown')})"

    def _send_frame(self, frame: bytes) -> None:
        # An answer to an earlier frame still on its way would now be taken for this one's;
        # it is at most a tick older, and a drive that stops answering still trips the watchdog.
        self.send(frame)
        self._asked()

    def _handle(self, data: bytes) -> bool:
        if len(data) not in mit.REPLY_DLCS or data[0] != self.settings.id & 0xFF:
            return False
        if self.reply_dlc is None:
            self.reply_dlc = len(data)
        elif len(data) != self.reply_dlc:
            self.wrong_dlc = len(data)
            return False
        if not self.pending:
            self.late_replies += 1
            return False
        self.pending = False
        reply = mit.decode_reply(data, self.limits)
        if self._counts is None:
            self._counts = reply.position_counts
        else:  # the shortest way round: less than half a period (~12.5 rad) between replies
            self._counts += ((reply.position_counts - self._counts + 0x8000) & 0xFFFF) - 0x8000
        position = mit.counts_to_position_rad(self._counts, self.limits)
        self.position_rad = position - self.settings.angle_offset_rad
        self.velocity_rad_s = reply.velocity_rad_s
        self.current_a = reply.torque_nm / self.k_m
        self.error = reply.error or 0
        if reply.temperature_c is not None:   # DLC 8 (CubeMars): whole degrees
            self.temperature_c = float(reply.temperature_c)
        return True


    # -- bench tools (not used by the loop) -----------------------------------------------

    def read_identity(self, timeout_s: float) -> dict[str, object]:
        """What the MIT protocol tells of a drive: where and how it replies, its error code."""
        s = self.settings.mit
        return {"model": "MIT protocol drive", "reply_id": s.master_id, "reply_dlc": self.reply_dlc,
                "error_code": self.error if self.reply_dlc == 8 else None,
                "firmware": "not readable over CAN (the MIT protocol has no such frame)"}

    def force_off(self, timeout_s: float) -> str:
        """A zero-torque frame, then exit motor mode, each answered: the drive is off either way
        (outside motor mode the firmware answers a command frame without acting on it)."""
        self.mode = DriveMode.OFF
        self.request()
        if not self.collect(time.perf_counter() + timeout_s):
            raise DeviceTimeout(f"{self.label}: no answer to a zero-torque frame within {timeout_s:g} s")
        self._send_frame(mit.EXIT_MOTOR_MODE)
        if not self.collect(time.perf_counter() + timeout_s):
            raise DeviceTimeout(f"{self.label}: no answer to exit motor mode within {timeout_s:g} s")
        return "zero torque sent, motor mode exited"
