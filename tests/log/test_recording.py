"""Run logs: what the plain mcap reader sees, and what survives a run that ends badly.

The writer in this process: tests/log/test_writer.py; the Recorder against its writer process:
tests/log/test_recorder.py and tests/log/test_recorder_failures.py."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from rrsea_bench.backend.base import BackendOptions
from rrsea_bench.errors import BackendError, DataError, RunAborted, Terminated
from rrsea_bench.log.reader import load_run
from rrsea_bench.log.recorder import Recorder
from rrsea_bench.log.schema import STATE_FIELD_NAMES
from rrsea_bench.model.params import load_params
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.protocol import load_protocol
from rrsea_bench.result import RunResult
from rrsea_bench.runner import backend_options, run_protocol
from rrsea_bench.types import ZERO_CURRENT, Command, DriveMode, State
from sim_backend.backend import SimBackend
from tests.helpers.recording import finished, plain_read, row

CLI = str(Path(sys.executable).with_name("rrsea-bench"))


class FailingSim(SimBackend):
    """The simulated bench, with an exception raised from its read at a given time."""

    def __init__(self, options: BackendOptions, at_s: float, error: BaseException) -> None:
        super().__init__(options)
        self.at_s, self.error = at_s, error

    def _read(self) -> State:
        state = super()._read()
        if state.t_s >= self.at_s - 1e-9:
            raise self.error
        return state


def test_plain_mcap_reader_decodes_every_tick(quasi_static_run: RunResult) -> None:
    states, events, metadata = plain_read(quasi_static_run.mcap_path)
    assert [s[0] for s in states] == list(range(len(states)))  # sequence = tick, none missing
    assert len(states) == 40500
    times = np.array([s[1] for s in states])
    assert np.all(np.diff(times) == 1_000_000)  # log_time steps by one 1 kHz tick
    first = states[100][2]
    assert first.tick == 100 and first.t_s == pytest.approx(0.1)
    assert set(STATE_FIELD_NAMES) <= {f.name for f in first.DESCRIPTOR.fields}
    assert [e["kind"] for e in events] == ["phase", "phase", "end"]
    assert events[-1]["reason"] == "completed" and events[-1]["samples"] == 40500
    run = metadata["run"]
    assert run["protocol"] == "quasi_static" and run["backend"] == "sim"
    assert run["configuration"] == "high" and run["seed"] == "1"
    assert {"version", "git_commit", "started_utc"} <= set(run)
    assert metadata["parameters"]["spring.offset_deg"] == "0.0"


def test_attachments_hold_the_protocol_and_parameter_files(quasi_static_run: RunResult) -> None:
    log = load_run(quasi_static_run.mcap_path)
    assert b'name = "quasi_static"' in log.attachments["protocol/quasi_static.toml"]
    assert b"[configurations.high]" in log.attachments["calib/rrseans_prototype.toml"]
    assert log.config["params"]["configuration_name"] == "high"


def test_metrics_json_is_computed_from_the_recorded_samples(quasi_static_run: RunResult) -> None:
    states, _, _ = plain_read(quasi_static_run.mcap_path)
    swept = [d for _, _, d in states if d.phase >= 1]
    beta = np.array([d.deflection_rad for d in swept])
    sensor = np.array([d.tau_sensor_nm for d in swept])
    model = SpringModel.from_params(load_params("high").spring)
    rms = math.sqrt(np.mean((sensor - model.torque_nm(beta)) ** 2))
    written = json.loads((quasi_static_run.out_dir / "metrics.json").read_text())
    assert written["metrics"]["rms_error_nm"] == pytest.approx(rms, rel=1e-12)
    assert written["outcome"] == "PASS"


@pytest.mark.parametrize(("error", "reason"), [
    (RuntimeError("injected"), "RuntimeError: injected"),
    (KeyboardInterrupt(), "interrupted (Ctrl-C)"),
])
def test_an_aborted_run_keeps_every_sample_before_the_abort_and_the_reason(
        tmp_path: Path, short_protocol: Path, error: BaseException, reason: str) -> None:
    protocol, params = load_protocol(short_protocol), load_params("medium")
    backend = FailingSim(backend_options(protocol, params), at_s=1.5, error=error)
    with pytest.raises(type(error)):
        run_protocol(protocol, params, backend, tmp_path)
    states, events, _ = plain_read(tmp_path / "run.mcap")
    assert [s[0] for s in states] == list(range(1500))  # ticks 0 .. 1499, the last before 1.5 s
    end = events[-1]
    assert end["kind"] == "end" and end["reason"] == reason
    assert end["ticks"] == 1500 and end["samples"] == 1500
    assert end["last_command"] == {"mode": 1, "current_a": 0.0, "velocity_rad_s": 0.0,
                                   "position_rad": 0.0}
    assert backend.last_command is not None and backend.last_command.current_a == 0.0
    # Its page says so, over every sample up to the abort.
    page = (tmp_path / "report.html").read_text()
    assert 'id="verdict">ABORTED<' in page and reason.split(":")[0] in page
    assert 'data-chart="torque" data-samples="1500"' in page


def _start_cli_run(tmp_path: Path) -> tuple[subprocess.Popen[bytes], Path]:
    protocol = tmp_path / "slow.toml"
    protocol.write_text((Path(__file__).parents[1] / "data" / "slow_quasi_static.toml").read_text())
    out = tmp_path / "run"
    proc = subprocess.Popen([CLI, "run", str(protocol),
                             "--out", str(out), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    mcap = out / "run.mcap"
    deadline = time.monotonic() + 60
    while not (mcap.exists() and mcap.stat().st_size > 200_000):  # a few flushes in
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "run did not start writing"
        time.sleep(0.05)
    return proc, mcap


@pytest.mark.parametrize(("sig", "reason"), [(signal.SIGINT, "interrupted (Ctrl-C)"),
                                             (signal.SIGTERM, "Terminated: SIGTERM"),
                                             (signal.SIGHUP, "Terminated: SIGHUP"),
                                             (signal.SIGQUIT, "Terminated: SIGQUIT")])
def test_a_signal_ends_the_cli_run_safely(tmp_path: Path, sig: int, reason: str) -> None:
    proc, mcap = _start_cli_run(tmp_path)
    proc.send_signal(sig)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 3
    lines = stderr.decode().strip().splitlines()
    assert len(lines) == 1 and "interrupted" in lines[0] and "run.mcap" in lines[0]
    assert finished(mcap)
    states, events, _ = plain_read(mcap)
    assert len(states) > 1000
    assert [s[0] for s in states] == list(range(len(states)))
    assert events[-1]["reason"] == reason
    assert events[-1]["last_command"]["current_a"] == 0.0
    metrics = json.loads((mcap.parent / "metrics.json").read_text())
    assert (metrics["outcome"], metrics["reason"]) == ("ABORTED", reason)


class _SignalledInAFinalizer:
    """Sends this process a SIGINT from its finalizer: the handler runs there, and Python ignores
    the exception it raises ("Exception ignored in ..."), as when the collector runs a finalizer
    at the moment a stop signal lands."""

    def __del__(self) -> None:
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(1000):   # the handler runs at one of these bytecodes, still in here
            pass


class FinalizerSignalledSim(SimBackend):
    def _read(self) -> State:
        state = super()._read()
        if abs(state.t_s - 1.0) < 1e-9:
            _SignalledInAFinalizer()   # dropped at once: its finalizer runs here
        return state


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")   # the ignored exception
def test_a_stop_signal_whose_exception_a_finalizer_swallowed_still_stops_the_run(
        tmp_path: Path, short_protocol: Path) -> None:
    """The run asks again within STOP_CHECK_TICKS (64) ticks and ends as at any Ctrl-C: ABORTED,
    the reason in the log. (Seen in CI once: a SIGINT mid-run, and the run went on to its end.)"""
    protocol, params = load_protocol(short_protocol), load_params("medium")
    with pytest.raises(KeyboardInterrupt):
        run_protocol(protocol, params, FinalizerSignalledSim(backend_options(protocol, params)), tmp_path)
    states, events, _ = plain_read(tmp_path / "run.mcap")
    assert events[-1]["reason"] == "interrupted (Ctrl-C)"
    assert 1000 < len(states) <= 1000 + 64 + 1
    assert events[-1]["last_command"]["current_a"] == 0.0


class SignalledWhileSending(SimBackend):
    """The simulated bench, which sends its own process a SIGTERM while it sends the command of
    the tick at 1 s: the handler runs there, the command already sent."""

    def __init__(self, options: BackendOptions) -> None:
        super().__init__(options)
        self.sent: list[Command] = []            # every command the drive got
        self.signalled: Command | None = None    # the one it was getting when the signal came

    def _write(self, command: Command) -> None:
        super()._write(command)
        self.sent.append(command)
        if self.signalled is None and abs(self.time_s - 1.0) < 1e-9:
            self.signalled = command
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(1000):   # the handler runs at one of these bytecodes, still in here
                pass


def test_a_stop_signal_while_a_command_is_sent_waits_for_its_tick_to_be_logged(
        tmp_path: Path, short_protocol: Path) -> None:
    """Every command the drive got is in the log with its tick: the run stops after the tick's
    record. (Seen in CI: a SIGQUIT between the send and the record; the safe stop's ramp then
    started from a current the log never held. Planted: the loop not deferring the signal.)"""
    protocol, params = load_protocol(short_protocol), load_params("medium")
    backend = SignalledWhileSending(backend_options(protocol, params))
    with pytest.raises(Terminated):
        run_protocol(protocol, params, backend, tmp_path)
    states, events, _ = plain_read(tmp_path / "run.mcap")
    assert events[-1]["reason"] == "Terminated: SIGTERM"
    assert [s[0] for s in states] == list(range(1001))   # ticks 0 … 1000, the last one signalled
    last, signalled = states[-1][2], backend.signalled
    assert signalled is not None and signalled.mode == DriveMode.POSITION
    assert (last.command_mode, last.position_command_rad) == (int(signalled.mode), signalled.position_rad)
    assert backend.sent[-1] == ZERO_CURRENT == Command(**events[-1]["last_command"])   # the safe stop


def test_a_killed_run_still_leaves_a_finished_log(tmp_path: Path) -> None:
    proc, mcap = _start_cli_run(tmp_path)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    deadline = time.monotonic() + 30
    while not finished(mcap):  # the writer notices, writes the end and finishes the file
        assert time.monotonic() < deadline, "log never finished"
        time.sleep(0.1)
    states, events, _ = plain_read(mcap)
    assert len(states) > 1000
    assert [s[0] for s in states] == list(range(len(states)))
    assert "lost the run's process" in events[-1]["reason"]


def test_a_real_time_recorder_drops_and_counts_when_the_writer_falls_behind(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "r.mcap", metadata={}, attachments={}, config={},
                   queue_batches=1, drop_when_full=True)
    ints = {"tick", "phase", "setpoint_mode", "command_mode", "faults"}
    for k in range(50_000):  # far faster than the writer takes them
        rec.state(tuple(k if n == "tick" else k * 1e-3 if n == "t_s" else 0 if n in ints else 0.5
                        for n in STATE_FIELD_NAMES))
    rec.close("completed")
    states, events, _ = plain_read(tmp_path / "r.mcap")
    end = events[-1]
    assert end["t_s"] == 0.0   # closed without a time: stamped at the run's start
    assert end["dropped_samples"] > 0
    assert end["samples"] + end["dropped_samples"] == 50_000
    assert len(states) == end["samples"]


def test_a_dead_writer_is_an_error_not_a_hang(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "r.mcap", metadata={}, attachments={}, config={})
    rec.state(("not a tick",) * len(STATE_FIELD_NAMES))  # the writer cannot encode this
    with pytest.raises(DataError, match="recorder process failed"):
        rec.close("completed")


def test_load_run_names_the_file_it_cannot_read(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"garbage" * 20)
    with pytest.raises(DataError, match=r"bad.mcap: not a readable MCAP run log"):
        load_run(bad)


def test_a_signal_during_a_blocked_put_loses_no_batch(tmp_path: Path) -> None:
    """Ctrl-C while the loop waits for a busy writer: the batch it was handing over stays with
    the recorder, and close() sends it (it used to be emptied first, losing 99 ticks)."""
    rec = Recorder(tmp_path / "r.mcap", metadata={}, attachments={}, config={}, drop_when_full=False)
    rec.wait_ready()
    os.kill(rec.pid, signal.SIGSTOP)           # the writer stalls: pipe, then queue, fill up
    timer = threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    k = -1
    try:
        with pytest.raises(KeyboardInterrupt):
            for k in range(10_000_000):
                rec.state(row(k))
    finally:
        timer.cancel()
        os.kill(rec.pid, signal.SIGCONT)
    rec.close("interrupted (Ctrl-C)")
    states, events, _ = plain_read(tmp_path / "r.mcap")
    assert [s[0] for s in states] == list(range(k + 1))   # every tick handed over, once
    assert events[-1]["samples"] == k + 1


SEQUENCES = [
    ((signal.SIGINT, signal.SIGTERM), 0.02, "interrupted (Ctrl-C)"),
    ((signal.SIGTERM, signal.SIGTERM), 0.02, "Terminated: SIGTERM"),
    ((signal.SIGTERM, signal.SIGINT), 0.0, None),   # together: whichever Python handles first
    ((signal.SIGINT, signal.SIGINT, signal.SIGTERM), 0.05, "interrupted (Ctrl-C)"),
]


@pytest.mark.parametrize(("signals", "gap_s", "reason"), SEQUENCES)
def test_any_signal_sequence_ends_the_run_once_with_every_tick_recorded(
        tmp_path: Path, signals: tuple[int, ...], gap_s: float, reason: str | None) -> None:
    proc, mcap = _start_cli_run(tmp_path)
    for sig in signals:
        proc.send_signal(sig)
        time.sleep(gap_s)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 3, stderr
    lines = stderr.decode().strip().splitlines()
    assert len(lines) == 1 and "interrupted" in lines[0]
    assert finished(mcap)
    states, events, _ = plain_read(mcap)
    ticks = [s[0] for s in states]
    end = events[-1]
    assert ticks == list(range(len(ticks))) and len(ticks) > 1000
    assert end["reason"] in ((reason,) if reason else ("interrupted (Ctrl-C)", "Terminated: SIGTERM"))
    assert end["samples"] == len(ticks)
    assert end["ticks"] <= len(ticks) <= end["ticks"] + 1   # up to the tick the stop landed in
    assert end["last_command"]["current_a"] == 0.0


class SignalledSim(SimBackend):
    """The simulated bench, sent SIGINT at 1 s of its run, and SIGTERM again in the middle of
    its safe stop, as a second Ctrl-C or a service manager would."""

    def _read(self) -> State:
        state = super()._read()
        if state.t_s >= 1.0 and not getattr(self, "signalled", False):
            self.signalled = True
            os.kill(os.getpid(), signal.SIGINT)
        return state

    def _safe_stop(self) -> None:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)        # the handler runs here: it must not cut the stop short
        super()._safe_stop()


def test_a_second_signal_during_the_safe_stop_cannot_cut_it_short(
        tmp_path: Path, short_protocol: Path) -> None:
    protocol, params = load_protocol(short_protocol), load_params("medium")
    backend = SignalledSim(backend_options(protocol, params))
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt):
        run_protocol(protocol, params, backend, tmp_path / "run")
    end = load_run(tmp_path / "run" / "run.mcap").event("end")
    assert end is not None and end["reason"] == "interrupted (Ctrl-C)"
    assert end["last_command"]["current_a"] == 0.0 and backend.last_command.current_a == 0.0
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before  # restored


def test_a_device_error_mid_run_is_an_abort_with_its_reason_beside_the_log(
        tmp_path: Path, short_protocol: Path) -> None:
    protocol, params = load_protocol(short_protocol), load_params("medium")
    backend = FailingSim(backend_options(protocol, params), at_s=1.0,
                         error=BackendError("motor 'innfos' id 1: CAN send failed"))
    with pytest.raises(RunAborted, match="CAN send failed"):
        run_protocol(protocol, params, backend, tmp_path / "run")
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["outcome"] == "ABORTED" and "CAN send failed" in metrics["reason"]
    assert metrics["samples"] == 1000 == len(load_run(tmp_path / "run" / "run.mcap").samples)


def test_a_device_error_before_the_drive_is_on_leaves_no_aborted_metrics(
        tmp_path: Path, short_protocol: Path) -> None:
    protocol, params = load_protocol(short_protocol), load_params("medium")

    class NoStart(SimBackend):
        def _on_activate(self) -> None:
            raise BackendError("motor 'sim': will not enable")

    with pytest.raises(BackendError, match="will not enable") as e:
        run_protocol(protocol, params, NoStart(backend_options(protocol, params)), tmp_path / "run")
    assert not isinstance(e.value, RunAborted)
    assert not (tmp_path / "run" / "metrics.json").exists()
