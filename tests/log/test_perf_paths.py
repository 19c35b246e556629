"""The fast paths of issue 16 write and read exactly what the plain paths do."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from rrsea_bench.log.protobuf_columns import _decode_layout
from rrsea_bench.log.reader import load_run
from rrsea_bench.log.schema import STATE_FIELD_NAMES, STATE_TOPIC
from rrsea_bench.log.sink import McapSink, MessageAppender, SeaState
from rrsea_bench.model.params import load_params
from rrsea_bench.types import DriveMode
from sim_backend.fixtures import make_fixture
from sim_backend.plant import Plant

STATE = STATE_TOPIC


def _rows(n: int, start: int = 0) -> list[tuple[object, ...]]:
    """Rows with the awkward values: zeros, -0.0, NaN, inf, negative ints, large ticks."""
    out = []
    for k in range(start, start + n):
        x = math.sin(k * 0.37)
        out.append((k, k * 1e-3, k % 3 - 1, k % 4, x, math.nan if k % 5 else x, -0.0 if k % 7 == 0 else x,
                    math.inf if k == 3 else x * 2, 0.0, x, -x, 3 * x, x * x, -2 * x, x, k % 4,
                    x if k % 2 else 0.0, 0.0 if k % 2 else x, k % 32, 1e-7 * k, 0.0,
                    math.nan if k % 3 else 20.0 + x))
    return out


def _encode(row: tuple[object, ...]) -> bytes:
    return SeaState(**dict(zip(STATE_FIELD_NAMES, row, strict=True))).SerializeToString()


def _write(fast: bool, chunk_size: int = 1024 * 1024) -> bytes:
    out = io.BytesIO()
    w = Writer(out, compression=CompressionType.ZSTD, chunk_size=chunk_size)
    w.start(profile="", library="test")
    channel = w.register_channel("/sea/state", "protobuf", w.register_schema("s", "protobuf", b""))
    other = w.register_channel("/other", "json", w.register_schema("j", "jsonschema", b"{}"))
    appender = MessageAppender(w, channel)
    assert appender.fast  # the installed mcap is laid out as this module expects
    for batch in range(6):
        rows = _rows(37, start=batch * 37)
        messages = [(int(r[0]), 10**9 + round(float(r[1]) * 1e9), _encode(r)) for r in rows]  # type: ignore[arg-type]
        if fast:
            appender.add(messages)
        else:
            for sequence, log_time, data in messages:
                w.add_message(channel, log_time, data, log_time, sequence=sequence)
        w.add_message(other, 10**9 + batch, b"{}", 10**9 + batch)  # out of time order on purpose
        if batch % 2:
            w.flush()
    w.finish()
    return out.getvalue()


@pytest.mark.parametrize("chunk_size", [1024 * 1024, 3000])
def test_batched_messages_make_the_same_file_byte_for_byte(chunk_size: int) -> None:
    """A small chunk size makes batches overflow the chunk: those take add_message's path."""
    assert _write(fast=True, chunk_size=chunk_size) == _write(fast=False, chunk_size=chunk_size)


def test_the_sink_writes_every_row_readable_by_the_plain_mcap_reader(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    sink = McapSink(path, metadata={}, attachments={}, config={}, start_ns=10**9, flush_every_s=0.01)
    rows = _rows(250)
    sink.rows(rows[:120])
    sink.rows(rows[100:])  # a batch handed over twice in part: the repeated ticks are skipped
    sink.finish()
    with path.open("rb") as f:
        got = [(m.sequence, m.log_time, m.data) for _, _, m in make_reader(f).iter_messages(topics=[STATE])]
    assert [g[0] for g in got] == list(range(250))
    assert [g[2] for g in got] == [_encode(r) for r in rows]
    assert [g[1] for g in got] == [10**9 + round(float(r[1]) * 1e9) for r in rows]  # type: ignore[arg-type]


def test_a_log_reads_back_as_each_message_decodes_alone(tmp_path: Path) -> None:
    """The column-wise decoder against protobuf's own, message by message, on awkward values."""
    path = tmp_path / "run.mcap"
    sink = McapSink(path, metadata={}, attachments={}, config={"protocol": {}}, start_ns=0,
                    flush_every_s=0.05)
    rows = _rows(400)
    for i in range(0, len(rows), 100):
        sink.rows(rows[i:i + 100])
    sink.finish()
    samples = load_run(path).samples
    with path.open("rb") as f:
        decoded = [SeaState.FromString(m.data) for _, _, m in make_reader(f).iter_messages(topics=[STATE])]
    for name in STATE_FIELD_NAMES:
        expected = np.array([getattr(d, name) for d in decoded])
        got = samples[name].to_numpy()
        assert got.dtype == expected.dtype, name
        # Bit for bit: NaN where NaN, -0.0 where -0.0.
        assert got.tobytes() == expected.tobytes(), name
    assert list(samples.index) == list(range(400))


def test_messages_laid_out_otherwise_are_decoded_one_by_one() -> None:
    """A field twice (the last wins), a field out of order, an unknown field: not the layout the
    fast decoder reads, so it declines and protobuf decodes them."""
    plain = _encode(_rows(1, start=5)[0])
    twice = plain + SeaState(t_s=9.5).SerializeToString()
    reordered = SeaState(t_s=2.0).SerializeToString() + SeaState(tick=7).SerializeToString()
    unknown = plain + b"\xf8\x07\x01"   # field 127, varint 1
    for odd in (twice, reordered, unknown):
        assert _decode_layout(SeaState.DESCRIPTOR, [plain, odd]) is None
    columns = _decode_layout(SeaState.DESCRIPTOR, [plain, plain])
    assert columns is not None and list(columns["tick"]) == [5, 5]
    assert _decode_layout(SeaState.DESCRIPTOR, [b"", plain])["tick"].tolist() == [0, 5]  # type: ignore[index]


@pytest.mark.parametrize("config", ["high", "low", "paper-high", "paper-low"])
@pytest.mark.parametrize("fixture", ["locked", "handle"])
def test_the_plant_run_in_one_go_is_the_plant_stepped_and_its_spring_the_model(config: str,
                                                                               fixture: str) -> None:
    """Plant.run(n) against n calls of step, through every drive mode and a moving output; the
    spring torque it keeps is SpringModel.torque_at's, to the last bit, plus the hysteresis. The
    paper profiles take the drive-chain effects' loop (its belt, delay, lag, cogging, ripple),
    whose spring is a closure of its own."""
    params = load_params(config)
    options = {"motion_amplitude_deg": 10.0, "motion_frequency_hz": 2.0} if fixture == "handle" else {}

    def plant() -> Plant:
        return Plant(params, make_fixture(fixture, dict(options), params.sim.fixtures))

    stepped, run = plant(), plant()
    dt = 1.0 / params.controller.loop_rate_hz / params.sim.substeps
    commands = [(DriveMode.CURRENT, 3.0, 0.0, 0.0), (DriveMode.CURRENT, -50.0, 0.0, 0.0),
                (DriveMode.POSITION, 0.0, 0.0, 0.4), (DriveMode.VELOCITY, 0.0, -2.0, 0.0),
                (DriveMode.OFF, 0.0, 0.0, 0.0), (DriveMode.POSITION, 0.0, 0.0, -0.3)]
    for i in range(60):
        mode, current, velocity, position = commands[i % len(commands)]
        steps = 1 + i % 7
        for _ in range(steps):
            stepped.step(dt, mode, current, velocity, position)
        run.run(steps, dt, mode, current, velocity, position)
        a, b = vars(stepped), vars(run)
        assert {k: v for k, v in a.items() if isinstance(v, float)} == \
            {k: v for k, v in b.items() if isinstance(v, float)}
        beta = run.theta - run.fixture.q_rad
        assert run.spring_torque_nm == run.spring.torque_at(beta) + run.tau_h
    assert run.t_s > 0.0 and abs(run.theta) > 1e-4  # it went somewhere
    assert (run.fixture.q_rad != 0.0) == (fixture == "handle")


def test_short_negative_ints_and_large_ticks_read_as_protobuf_reads_them() -> None:
    """An int32 -1 in 5 bytes (another encoder's way), as protobuf truncates it; a tick past 2⁶³
    is not the layout decoder's (numpy has no room for it): protobuf decodes it."""
    five_byte_minus_one = b"\x18\xff\xff\xff\xff\x0f"   # phase (field 3) = -1 in 32 bits
    assert SeaState.FromString(five_byte_minus_one).phase == -1
    columns = _decode_layout(SeaState.DESCRIPTOR, [five_byte_minus_one])
    assert columns is not None and columns["phase"].tolist() == [-1]
    assert _decode_layout(SeaState.DESCRIPTOR, [SeaState(tick=2**63 + 5).SerializeToString()]) is None


def test_long_varints_read_as_protobuf_reads_them() -> None:
    """Varints of every width the word-at-a-time decoder splits on (1-8 bytes from one word, 9
    and 10 byte by byte); one of 11 bytes is not protobuf's layout: the decoder declines it."""
    ticks = [0, 1, 127, 128, 2**14, 2**21 - 1, 2**49, 2**56 - 1, 2**56, 2**62 + 3, 2**63 - 1]
    datas = [SeaState(tick=t, phase=p).SerializeToString()
             for t, p in zip(ticks, [-1, 1, -2**31, 2**31 - 1, 0, -7, 3, 0, -1, 5, 9], strict=True)]
    columns = _decode_layout(SeaState.DESCRIPTOR, datas)
    assert columns is not None
    assert columns["tick"].tolist() == ticks
    assert columns["phase"].tolist() == [SeaState.FromString(d).phase for d in datas]
    eleven = b"\x08" + b"\xff" * 10 + b"\x01"   # tick as an 11-byte varint
    assert _decode_layout(SeaState.DESCRIPTOR, [datas[0], eleven]) is None


def test_messages_outside_chunks_read_as_those_inside(tmp_path: Path) -> None:
    """An unchunked MCAP (message records straight in the data section) reads back as the same
    log does chunked; read_records' messages are the plain mcap reader's, field by field."""
    from rrsea_bench.log.mcap_records import read_records

    logs = {}
    for chunked in (True, False):
        path = tmp_path / f"{chunked}.mcap"
        with path.open("wb") as f:
            w = Writer(f, compression=CompressionType.ZSTD, use_chunking=chunked)
            w.start(profile="", library="test")
            state = w.register_channel(STATE, "protobuf", w.register_schema(SeaState.DESCRIPTOR.full_name,
                                                                            "protobuf", _schema_bytes()))
            config = w.register_channel("/sea/config", "json", w.register_schema("c", "jsonschema", b"{}"))
            w.add_message(config, 5, b'{"protocol": {}}', 6, sequence=9)
            for k, row in enumerate(_rows(120)):
                w.add_message(state, 10**9 + k, _encode(row), 7 + k, sequence=k)
            w.finish()
        logs[chunked] = load_run(path)
        records, damage = read_records(path)
        assert damage is None
        with path.open("rb") as f:
            plain = [(c.id, m.log_time, m.publish_time, m.sequence, m.data)
                     for _, c, m in make_reader(f).iter_messages(log_time_order=False)]
        ours = [(m.channel_id, m.log_time, m.publish_time, m.sequence, m.data) for m in records.messages]
        assert ours == plain
    assert logs[True].samples.equals(logs[False].samples) and len(logs[False].samples) == 120
    assert logs[False].config == {"protocol": {}}


def _schema_bytes() -> bytes:
    from rrsea_bench.log.schema import KNOWN_SCHEMAS

    return KNOWN_SCHEMAS[1].data


def test_the_runner_loads_neither_pandas_nor_matplotlib_before_its_loop_ends() -> None:
    """What a run needs after its loop (the read-back's pandas, the plots' matplotlib, the
    chirps' scipy) is imported then, not before the loop: importing the runner loads none."""
    import subprocess
    import sys

    code = "import sys, rrsea_bench.runner; print(sorted({m.split('.')[0] for m in sys.modules} & " \
           "{'pandas', 'matplotlib', 'scipy', 'sqlalchemy'}))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


SHORT_CHIRP = """
name = "chirp_short"
fixture = "locked"
mode = "current"
settle_s = 0.1
analysis = "frequency_response"
[excitation]
kind = "chirp"
f0_hz = 2.0
f1_hz = 60.0
period_s = 1.0
periods = 3
amplitude = 0.6
biases = [1.2, 9.0]
lead_s = 0.2
"""


def test_a_chirps_responses_are_computed_once_and_are_trusted_responses(tmp_path: Path) -> None:
    """The analysis keeps the responses its metrics came from, for the run's figure, the suite's
    and the dashboard: the same arrays trusted_responses computes from the log."""
    from rrsea_bench.analysis.analyses import ANALYSES, analyze, params_from_log, trusted_responses
    from rrsea_bench.measurements import ANALYSIS_NAMES
    from rrsea_bench.protocol import load_protocol
    from rrsea_bench.runner import run_protocol

    assert tuple(ANALYSES) == ANALYSIS_NAMES  # what the runner checks a protocol's analysis against
    chirp = tmp_path / "chirp_short.toml"
    chirp.write_text(SHORT_CHIRP)
    result = run_protocol(load_protocol(str(chirp)), load_params("high"), "sim", tmp_path / "run")
    assert result.log is not None and result.analysis.responses is not None
    expected = trusted_responses(result.log, params_from_log(result.log))
    names = [name for name, _, _ in result.analysis.responses]
    assert names == [name for name, _, _ in expected] == ["low", "high"]
    for (_, f, h), (_, f_ref, h_ref) in zip(result.analysis.responses, expected, strict=True):
        assert f.size > 10 and np.array_equal(f, f_ref) and np.array_equal(h, h_ref)
    assert analyze(load_run(result.mcap_path)).metrics == result.analysis.metrics
    assert [p.name for p in result.plots] == ["bode.png"]
