"""The fixed-rate control loop: sleep to the deadline → read → reference → control → write → record."""

from __future__ import annotations

import gc
from collections.abc import Callable
from typing import Protocol

from rrsea_bench.backend.base import Backend
from rrsea_bench.backend.clock import Clock
from rrsea_bench.control.cascade import Commander
from rrsea_bench.errors import RunAborted
from rrsea_bench.log.recorder import RunRecorder
from rrsea_bench.protocol import Signal
from rrsea_bench.types import ZERO_CURRENT, Fault, SetpointMode

ProgressCallback = Callable[[int, int], None]

# How often the loop asks whether a stop signal's exception was lost: within 64 ticks of it.
STOP_CHECK_TICKS = 64


class StopGate(Protocol):
    """The run's stop signals as the loop sees them (the runner's StopSignals). While `deferring`,
    a signal is only noted (`caught`): a command the drive was sent is always logged with its tick."""

    deferring: bool
    caught: int | None

    def check(self) -> None:
        """Raise the stop a signal asked for, if one did."""


class ControlLoop:
    """Runs one protocol signal through a backend; `tick` and `t_s` say how far it got."""

    def __init__(self, backend: Backend, clock: Clock, commander: Commander, signal: Signal,
                 mode: SetpointMode, recorder: RunRecorder, dt_s: float,
                 progress: ProgressCallback | None = None,
                 stops: StopGate | None = None) -> None:
        self.backend = backend
        self.clock = clock
        self.commander = commander
        self.signal = signal
        self.mode = mode
        self.recorder = recorder
        self.dt_s = dt_s
        self.progress = progress
        self.stops = stops
        self.tick = 0
        self.t_s = 0.0
        self.skipped = 0   # ticks skipped after overruns (real time only)

    def run(self) -> None:
        """Every tick of the signal, in order. Raises RunAborted on a device fault."""
        # A full garbage collection can take milliseconds; the loop makes no reference
        # cycles, so on a real-time backend the collector waits until the run is over.
        pause_gc = self.backend.realtime and gc.isenabled()
        if pause_gc:
            gc.disable()
        try:
            self._run()
        finally:
            if pause_gc:
                gc.enable()

    def _run(self) -> None:
        backend, clock, commander, recorder = self.backend, self.clock, self.commander, self.recorder
        controller = commander.controller
        # As Python lists: indexing a numpy array a tick costs more than the rest of the bookkeeping.
        signal = self.signal
        values, phases, names = signal.value.astype(float).tolist(), signal.phase.tolist(), signal.phase_names
        n = len(values)
        mode = int(self.mode)
        torque_mode = self.mode == SetpointMode.TORQUE
        report_every = max(1, n // 200)
        dt = self.dt_s
        realtime = backend.realtime
        stops = self.stops
        t0 = clock.now()
        phase = -1
        k = -1
        while k + 1 < n:
            k += 1
            clock.sleep_until(t0 + k * dt)
            t = clock.now() - t0
            missed = min(int(t / dt) - k, n - k) if realtime else 0
            if missed > 0:
                # Woken a whole tick or more late (the OS held us off): skip the missed ticks
                # rather than run them back to back, and restart the velocity estimate, which
                # a gap of unknown length would otherwise turn into a spike.
                recorder.event(t, "overrun", first_skipped_tick=k, skipped=missed)
                self.skipped += missed
                k += missed
                if k >= n:
                    break
            self.tick, self.t_s = k, t
            state = backend.read()
            if missed > 0:
                commander.resync(state)
            if phases[k] != phase:
                phase = phases[k]
                recorder.event(t, "phase", index=phase, name=names[phase])
            setpoint = values[k]
            fault = None
            if state.faults:
                detail = f": {backend.fault_detail}" if backend.fault_detail else ""
                flags = Fault(state.faults).name or str(state.faults)   # DRIVE, or DRIVE|TIMEOUT
                fault = RunAborted(f"device fault at t = {t:.3f} s: {flags}{detail}")
                # The reading that tripped it is logged too, with the safe stop's zero current
                # that follows in place of a command, and the torque estimate at its deflection.
                controller.tau_model_nm = controller.model.torque_at(state.deflection_rad)
                command = ZERO_CURRENT
            else:
                # What the backend really sent (clamped to its limits) is what the log holds: a stop
                # signal from here to the tick's record waits for the record.
                if stops is not None:
                    stops.deferring = True
                command = backend.write(commander.command(mode, setpoint, state))
            busy = clock.now() - t0 - t
            # In STATE_FIELD_NAMES order: one tuple a tick is all the loop pays for the log.
            recorder.state((
                k, t, phase, mode, setpoint,
                setpoint if torque_mode else commander.tau_desired_nm,
                controller.tau_model_nm,
                state.sensor_torque_nm,
                state.deflection_rad,
                state.inner_angle_rad,
                state.outer_angle_rad,
                state.motor_angle_rad,
                state.motor_velocity_rad_s,
                controller.velocity.value,
                state.motor_current_a,
                int(command.mode),
                command.current_a,
                command.position_rad,
                state.faults,
                t - k * dt,
                busy,
                state.drive_temperature_c,
            ))
            if fault is not None:
                raise fault
            if stops is not None:
                stops.deferring = False
                # A signal held for the record, or one whose exception was lost (a finalizer the
                # collector ran at that moment swallows it): checked at once, or every 64 ticks.
                if stops.caught is not None or k % STOP_CHECK_TICKS == 0:
                    stops.check()
            if self.progress is not None and k % report_every == 0:
                self.progress(k, n)
        self.tick = n
        if self.progress is not None:
            self.progress(n, n)
