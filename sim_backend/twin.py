"""The whole bench as twins: plant, drive on CAN, encoders on serial, F/T on UDP.

`Twin(...).bench()` is the bench file that reaches it; `rrsea-bench twin` runs one until
stopped. Over `virtual` CAN the hardware backend must run in the same process (as in tests);
over `slcan` a pseudo-terminal carries the CAN traffic, so any process on the machine reaches it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import math
import os
import signal
import sys
import threading
import uuid
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Any

import can

from rrsea_bench.errors import ConfigError
from rrsea_bench.hw.bench import (
    Bench,
    EncoderBench,
    EncodersBench,
    LimitsBench,
    MitSettings,
    MotorBench,
    TorqueSensorBench,
    write_bench,
)
from rrsea_bench.model.params import ActuatorParams
from rrsea_bench.model.spring import SpringModel
from sim_backend.devices import DeviceTwin, FaultKind, Faults, Reactor, open_pty
from sim_backend.twin_drives import InnfosDrive, MitDrive
from sim_backend.twin_plant import TwinPlant
from sim_backend.twin_sensors import AksimEncoders, NetFtServer
from sim_backend.twin_slcan import SlcanAdapterBus

MOTOR_ID = 1
MOTOR_OFFSET_RAD = 0.3   # the drive's own zero is not the plates': the bench file carries it


class Twin:
    """Device twins of one actuator on the bench; start() brings them up, stop() down."""

    def __init__(self, params: ActuatorParams, *, motor: str = "innfos", transport: str = "virtual",
                 fixture: str = "locked", fixture_options: dict[str, Any] | None = None, seed: int = 0,
                 faults: Faults | None = None, torque_sensor: bool = True, mit_master_id: int = 0,
                 mit_reply_dlc: int = 7, person_waits: bool = True) -> None:
        """An MIT drive replies as bgkatz/motorcontrol does: on `mit_master_id`, with
        `mit_reply_dlc` bytes (7 as the firmware today, 6 as before 2023, 8 as CubeMars). The
        fixture (a person's motion) starts when the drive is first switched on, or at once where
        not `person_waits` (someone moving the handle of a bench that only watches)."""
        if motor not in ("innfos", "mit"):
            raise ValueError(f"twin: unknown motor '{motor}' (innfos, mit)")
        if transport not in ("virtual", "slcan"):
            raise ValueError(f"twin: unknown transport '{transport}' (virtual, slcan)")
        self.params = params
        self.motor, self.transport = motor, transport
        self.faults = faults or Faults()
        self.plant = TwinPlant(params, fixture, fixture_options, seed, motor_offset_rad=MOTOR_OFFSET_RAD,
                               person_waits=person_waits)
        self._pty: tuple[int, int, str] | None = None
        self._switch_interval: float | None = None
        if transport == "virtual":
            self.channel = f"rrsea-twin-{uuid.uuid4().hex[:8]}"
            bus: can.BusABC = can.Bus(interface="virtual", channel=self.channel)
        else:
            self._pty = open_pty()
            self.channel = self._pty[2]
            bus = SlcanAdapterBus(self._pty[0])
        self.bus = bus
        self.drive: InnfosDrive | MitDrive
        if motor == "innfos":
            self.drive = InnfosDrive(bus, self.plant, MOTOR_ID, self.faults)
        else:
            self.drive = MitDrive(bus, self.plant, MOTOR_ID, self.faults, master_id=mit_master_id,
                                  reply_dlc=mit_reply_dlc)
        self.encoders = AksimEncoders(self.plant, self.faults, params.sensors.encoder_bits)
        self.sensor = NetFtServer(self.plant, self.faults) if torque_sensor else None
        twins: list[DeviceTwin] = [self.encoders] + ([self.sensor] if self.sensor else [])
        self._drive_stop = threading.Event()
        self._drive_thread: threading.Thread | None = None
        if self.drive.fds():
            twins.append(self.drive)
        else:  # python-can's virtual bus has no descriptor to wait on: a thread of its own
            self._drive_thread = threading.Thread(target=self.drive.serve_forever, args=(self._drive_stop,),
                                                  name="rrsea-twin-drive", daemon=True)
        self.reactor = Reactor(twins)

    def start(self) -> Twin:
        if self.transport == "virtual":
            # The twins share this interpreter with the loop; by default a thread waits up to
            # 5 ms for the lock, which would read as a device that stopped answering.
            self._switch_interval = sys.getswitchinterval()
            sys.setswitchinterval(2e-4)
        self.reactor.start()
        if self._drive_thread is not None:
            self._drive_thread.start()
        return self

    def stop(self) -> None:
        self.reactor.stop()
        if self._drive_thread is not None:
            self._drive_stop.set()
            self._drive_thread.join(timeout=2.0)
        self.bus.shutdown()
        if self._switch_interval is not None:
            sys.setswitchinterval(self._switch_interval)
        self.encoders.close()
        if self.sensor is not None:
            self.sensor.close()
        if self._pty is not None:
            os.close(self._pty[0])
            os.close(self._pty[1])

    def __enter__(self) -> Twin:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    def bench(self, **changes: Any) -> Bench:
        """The bench file that reaches these twins, with limits from the parameters."""
        p = self.params
        options: dict[str, Any] = {}
        # The twins share the machine (and in this process the interpreter lock) with the loop,
        # and on a shared VM a process is now and then held off its core for ~20 ms. A real
        # device has a processor of its own: the bench file's default watchdog is 5 ms.
        timeout_ms = 50.0
        if self.transport == "slcan":
            # A pty has no adapter start-up delay. timeout 0: reads never block, the driver
            # waits on the port's descriptor instead.
            options = {"sleep_after_open": 0.0, "timeout": 0.0}
        model = SpringModel.from_params(p.spring)
        mit_settings = MitSettings()
        if isinstance(self.drive, MitDrive):
            # Where and how this drive replies; its gains are the product's defaults, so that
            # the twin tests the bench a user gets (tests/hw/test_firmware_peers.py holds it to that).
            mit_settings = MitSettings(limits=self.drive.limits, master_id=self.drive.reply_id,
                                       reply_dlc=self.drive.reply_dlc)
        motor = MotorBench(protocol=self.motor, id=MOTOR_ID, interface=self.transport, channel=self.channel,
                           options=options, angle_offset_rad=MOTOR_OFFSET_RAD, timeout_ms=timeout_ms,
                           mit=mit_settings)
        encoders = EncodersBench(
            inner=EncoderBench(port=self.encoders.path("inner"), timeout_ms=timeout_ms),
            outer=EncoderBench(port=self.encoders.path("outer"), timeout_ms=timeout_ms))
        sensor = None
        if self.sensor is not None:
            sensor = TorqueSensorBench(address="127.0.0.1", port=self.sensor.port,
                                       counts_per_torque=self.sensor.counts_per_torque,
                                       timeout_ms=2.0 * timeout_ms)
        limits = LimitsBench(current_a=p.drive.current_limit_a,
                             torque_nm=1.05 * max(abs(t) for t in model.torque_limits_nm()),
                             velocity_rad_s=4.0 * p.drive.loops.max_velocity_rad_s)
        bench = Bench(name=f"twin-{self.motor}-{self.transport}", motor=motor, encoders=encoders,
                      torque_sensor=sensor, limits=limits)
        return _replace_nested(bench, changes)

    def write_bench(self, path: Path, **changes: Any) -> Bench:
        """Write the bench file atomically, so that whoever waits for it reads it whole."""
        bench = self.bench(**changes)
        tmp = path.with_name(path.name + ".tmp")
        header = (f"Bench file for the device twins ({self.motor} over {self.transport}), written by "
                  "`rrsea-bench twin`; valid while the twin runs.")
        write_bench(bench, tmp, header=header)
        tmp.replace(path)
        return bench


def _replace_nested(obj: Any, changes: dict[str, Any]) -> Any:
    """dataclasses.replace with dotted keys: {"motor.timeout_ms": 3.0}."""
    for key, value in changes.items():
        head, _, rest = key.partition(".")
        inner = getattr(obj, head)
        obj = dataclasses.replace(obj, **{head: _replace_nested(inner, {rest: value}) if rest else value})
    return obj


def faults_from(kind: str, after_s: float = math.inf) -> Faults:
    """The fault named on the command line; a one-line error for an unknown name."""
    known = [k.value for k in FaultKind]
    if kind not in known:
        raise ConfigError(f"--fault: unknown fault '{kind}' (known: {', '.join(known)})")
    return Faults(kind=FaultKind(kind), after_s=after_s)


def serve(params: ActuatorParams, bench_path: Path, *, motor: str, fixture: str,
          fixture_options: dict[str, Any], seed: int, faults: Faults, torque_sensor: bool,
          on_ready: Callable[[Bench], None], realtime_priority: int = 0) -> None:
    """Run a twin until SIGINT or SIGTERM; its bench file exists while it runs, and is removed
    at the end unless someone changed it (`bench zero` wrote offsets into it, a user a comment):
    then it is kept. With a realtime priority, the twins' threads (created after it is set, so
    inheriting it) run SCHED_FIFO."""
    if realtime_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(realtime_priority))
        except OSError as e:
            raise ConfigError(f"--realtime-priority {realtime_priority}: refused ({e.strerror}; needs root, "
                              "CAP_SYS_NICE or an rtprio limit)") from e
    twin = Twin(params, motor=motor, transport="slcan", fixture=fixture, fixture_options=fixture_options,
                seed=seed, faults=faults, torque_sensor=torque_sensor)
    signals = {signal.SIGINT, signal.SIGTERM}
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, signals)  # the twin's threads inherit the mask
    # Everything imported so far lives as long as the process: out of the collector's way, so
    # that a full collection does not stall the replies for milliseconds.
    gc.freeze()
    try:
        with twin:
            bench = twin.write_bench(bench_path)
            written = bench_path.read_bytes()
            try:
                # A thread started before the mask may take a Ctrl-C at once: then it is raised
                # here, in on_ready, and the file goes all the same.
                on_ready(bench)
                signal.sigwait(signals)
            finally:
                with contextlib.suppress(OSError):
                    if bench_path.read_bytes() == written:
                        bench_path.unlink()
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)
