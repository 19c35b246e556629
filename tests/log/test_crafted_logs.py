"""Crafted and odd data (issue 30, part 7): every record read from a log is checked against its
schema, so a log whose events or config are of the wrong shape is one line naming the log and
the record (exit 2) in every command that reads logs; a decompression bomb is refused by its
declared size; `runs import` skips a bad log with one line, indexes the rest and exits 2; a
read-only catalogue is an error; values at the edges are refused at the start of a run."""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import pytest
import zstandard
from mcap.reader import make_reader

from rrsea_bench.log.schema import CONFIG_SCHEMA, EVENT_SCHEMA, json_problem
from tests.helpers import forked_cli
from tests.helpers.mcap_copy import replace_first, rewrite
from tests.helpers.processes import interrupt_while

CLI = str(Path(sys.executable).with_name("rrsea-bench"))


def _cli(argv: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return forked_cli.run(argv, cwd, {**os.environ, "XDG_CACHE_HOME": str(cwd / "cache")}, timeout=180)


def _one_line(result: subprocess.CompletedProcess[str]) -> str:
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    return lines[0]


@pytest.fixture(scope="module")
def good_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("crafted")
    done = _cli(["run", "step", "--out", "R", "--catalog", "none"], root)
    assert done.returncode == 0, done.stderr
    return root / "R" / "run.mcap"


CRAFTED = {
    "an event that is a list": ("/sea/events", [1, 2, 3]),
    "an event of an unknown kind": ("/sea/events", {"kind": "explode", "t_s": 0.0}),
    "an event whose time is text": ("/sea/events", {"kind": "phase", "t_s": "soon"}),
    "a config that is a list": ("/sea/config", ["protocol"]),
    "a config whose params are text": ("/sea/config", {"protocol": {}, "excitation": {}, "params": "x",
                                                       "backend": "sim"}),
    "a config nested past any meaning": ("/sea/config", b"[" * 5000 + b"]" * 5000),
    # Numbers JSON should not hold, or no run has: printed as "completed after 1e30 samples".
    "an event at a time of NaN": ("/sea/events", {"kind": "phase", "t_s": float("nan"), "index": 0}),
    "an end of a negative count": ("/sea/events", {"kind": "end", "t_s": 1.0, "samples": -5,
                                                   "reason": "completed"}),
    "an end at 1e308 s": ("/sea/events", {"kind": "end", "t_s": 1e308, "samples": 3, "reason": "completed"}),
}
READERS = {
    "inspect": ["inspect", "{LOG}"],
    "analyze": ["analyze", "{LOG}", "--out", "A"],
    "recover": ["recover", "{LOG}", "-o", "copy.mcap"],
    "view --save": ["view", "{LOG}", "--save", "v.rrd"],
    "calib fit-bench": ["calib", "fit-bench", "{LOG}", "--config", "high", "-o", "fitted.toml"],
}


# Every crafted record against `inspect`, and every reader against one crafted record of each topic
# (they read a log by one function; every pairing took a minute and a half of the suite).
PAIRS = [("inspect", crafted) for crafted in CRAFTED] + [
    (command, crafted) for command in READERS if command != "inspect"
    for crafted in ("an event of an unknown kind", "a config that is a list")]


@pytest.mark.parametrize(("command", "crafted"), PAIRS)
def test_a_record_of_the_wrong_shape_is_one_line_naming_the_log_and_record(
        tmp_path: Path, good_log: Path, crafted: str, command: str) -> None:
    topic, value = CRAFTED[crafted]
    log = rewrite(good_log, tmp_path / "bad" / "run.mcap", replace_first(topic, value))
    result = _cli([str(log) if a == "{LOG}" else a for a in READERS[command]], tmp_path)
    assert result.returncode == 2, (command, result.stderr)
    line = _one_line(result)
    assert str(log) in line and topic in line, line


@pytest.mark.parametrize("command", list(READERS))
def test_a_config_of_nothing_is_read_and_what_needs_more_says_so_in_one_line(
        tmp_path: Path, good_log: Path, command: str) -> None:
    """{} has the config's shape (every key is optional to the schema): the log reads; a command
    that needs the protocol or the parameters says, in one line naming the log, what it lacks."""
    log = rewrite(good_log, tmp_path / "bare" / "run.mcap", replace_first("/sea/config", {}))
    result = _cli([str(log) if a == "{LOG}" else a for a in READERS[command]], tmp_path)
    assert result.returncode in (0, 2), (command, result.stderr)
    if result.returncode:
        assert str(log) in _one_line(result)


def test_the_recorders_own_records_meet_their_schemas(good_log: Path) -> None:
    """The check's other side: every event and the config a run writes pass it."""
    with open(good_log, "rb") as f:
        seen = 0
        for _, channel, message in make_reader(f).iter_messages(topics=["/sea/events", "/sea/config"]):
            schema = EVENT_SCHEMA if channel.topic == "/sea/events" else CONFIG_SCHEMA
            assert json_problem(json.loads(message.data), schema) == "", message.data[:200]
            seen += 1
    assert seen >= 3


@pytest.mark.parametrize(("value", "schema", "expected"), [
    ({"kind": "end", "t_s": 1}, EVENT_SCHEMA, ""),
    ({"kind": "end", "t_s": True}, EVENT_SCHEMA, "'t_s' is bool, not number"),
    ({"t_s": 1.0}, EVENT_SCHEMA, "no 'kind'"),
    ({"kind": "phase", "t_s": 1.0, "index": 1.5}, EVENT_SCHEMA, "'index' is float, not integer"),
    ({"kind": "end", "t_s": 1.0, "last_command": None}, EVENT_SCHEMA, ""),
    (None, CONFIG_SCHEMA, "the record is NoneType, not object"),
])
def test_json_problem_against_the_schemas_by_hand(value: object, schema: dict[str, object],
                                                  expected: str) -> None:
    assert json_problem(value, schema) == expected


def _bomb(src: Path, dst: Path, declared: int | None, payload: bytes) -> Path:
    """`src` with its first chunk replaced by one holding `payload` (zstd) and declaring
    `declared` bytes uncompressed (its true size if None)."""
    raw = bytearray(src.read_bytes())
    at = 8
    while raw[at] != 0x06:   # the first chunk record
        at += 9 + struct.unpack_from("<Q", raw, at + 1)[0]
    length = struct.unpack_from("<Q", raw, at + 1)[0]
    compressed = zstandard.ZstdCompressor(level=19).compress(payload)
    size = len(payload) if declared is None else declared
    body = (struct.pack("<QQQI", 0, 0, size, zlib.crc32(payload)) + struct.pack("<I", 4) + b"zstd"
            + struct.pack("<Q", len(compressed)) + compressed)
    new = bytes(raw[:at]) + struct.pack("<BQ", 0x06, len(body)) + body + bytes(raw[at + 9 + length:])
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(new)
    return dst


@pytest.mark.parametrize(("declared", "payload_mib", "why"), [
    (1 << 40, 1, "declares 1099511627776 bytes"),            # a header claiming a terabyte
    (1 << 20, 600, "unpacks to more than"),                  # 600 MiB of zeros behind a 1 MiB claim
])
def test_a_decompression_bomb_is_refused_by_its_declared_size(tmp_path: Path, good_log: Path, declared: int,
                                                              payload_mib: int, why: str) -> None:
    log = _bomb(good_log, tmp_path / "bomb" / "run.mcap", declared, bytes(payload_mib << 20))
    assert log.stat().st_size < good_log.stat().st_size + (1 << 20)
    result = _cli(["inspect", str(log)], tmp_path)
    assert result.returncode == 2 and why in _one_line(result), result.stderr


def test_runs_import_skips_each_bad_log_with_one_line_and_indexes_the_rest(tmp_path: Path,
                                                                          good_log: Path) -> None:
    tree = tmp_path / "runs"
    shutil.copytree(good_log.parent, tree / "good")
    rewrite(good_log, tree / "listed" / "run.mcap", attachments={"metrics.json": b"[1, 2]"})
    rewrite(good_log, tree / "nested" / "run.mcap",
             attachments={"metrics.json": b'{"metrics": ' + b"[" * 5000 + b"]" * 5000 + b"}"})
    rewrite(good_log, tree / "event" / "run.mcap", replace_first("/sea/events", [1]))
    raw = os.fsencode(tree) + b"/caf\xe9"   # a folder name that is not UTF-8
    os.mkdir(raw)
    shutil.copy(good_log, raw + b"/run.mcap")
    result = _cli(["runs", "import", str(tree), "--catalog", "cat.sqlite"], tmp_path)
    assert result.returncode == 2, result.stderr
    skipped = [line for line in result.stderr.splitlines() if line.startswith("skipped:")]
    assert len(skipped) == 4 and len(result.stderr.strip().splitlines()) == 4, result.stderr
    assert "indexed 1 runs" in result.stdout, result.stdout
    rows = sqlite3.connect(tmp_path / "cat.sqlite").execute("select path from runs").fetchall()
    assert [Path(r[0]).parent.name for r in rows] == ["good"]


def test_a_read_only_catalogue_is_an_error_not_zero_runs_indexed(tmp_path: Path, good_log: Path) -> None:
    tree = tmp_path / "runs"
    shutil.copytree(good_log.parent, tree / "good")
    first = _cli(["runs", "import", str(tree), "--catalog", "cat.sqlite"], tmp_path)
    assert first.returncode == 0, first.stderr
    uri = f"sqlite:///file:{tmp_path / 'cat.sqlite'}?mode=ro&uri=true"
    again = _cli(["runs", "import", str(tree), "--catalog", uri], tmp_path)
    assert again.returncode == 2 and "read-only" in _one_line(again), again.stderr


def test_a_seed_past_the_catalogues_integer_is_indexed_with_the_run(tmp_path: Path) -> None:
    result = _cli(["run", "step", "--out", "R", "--seed", str(2**63), "--catalog", "cat.sqlite"], tmp_path)
    assert result.returncode == 0, result.stderr
    row = sqlite3.connect(tmp_path / "cat.sqlite").execute("select seed, outcome from runs").fetchall()
    assert row == [(None, "PASS")]


@pytest.mark.parametrize(("argv", "names"), [
    (["--unit", "U" * 300], "--unit"),
    (["--operator", "O" * 201], "--operator"),
])
def test_values_past_what_a_catalogue_holds_are_refused_before_the_run(tmp_path: Path, argv: list[str],
                                                                       names: str) -> None:
    result = _cli(["run", "step", "--out", "R", *argv], tmp_path)
    assert result.returncode == 2 and names in _one_line(result), result.stderr
    assert not (tmp_path / "R").exists()


@pytest.mark.parametrize(("argv", "code", "names"), [
    (["runs", "show", "99999999999999999999"], 2, "ID"),
    (["runs", "compare", "1", "9223372036854775808"], 2, "ID"),   # was SQLite's OverflowError, exit 4
    (["runs", "list", "--limit", "99999999999999999999"], 2, "--limit"),
    (["runs", "list", "--limit", "0"], 2, "--limit"),
    (["runs", "list", "--limit", str(2**62)], 0, ""),
    (["runs", "list", "--since", "9999-12-31T23:00-12:00"], 2, "--since"),
    (["run", "step", "--out", "R", "--rerun", "serve", "--serve-seconds", "nan"], 2, "--serve-seconds"),
    (["view", "R/run.mcap", "--serve", "--serve-seconds", "-3"], 2, "--serve-seconds"),
    (["twin", "--fault-after", "nan", "--write-bench", "b.toml"], 2, "--fault-after"),
    (["tune", "--torque", "nan"], 2, "--torque"),
    (["design", "--k0-max", "nan"], 2, "--k0-max"),
    (["design", "--offset-steps", "100000", "--pretension-steps", "100000"], 2, "--offset-steps"),
    (["design", "--write", "found.toml"], 2, "--write"),
])
def test_numbers_at_the_edges_are_one_line_or_taken_as_they_are(
        tmp_path: Path, good_log: Path, argv: list[str], code: int, names: str) -> None:
    shutil.copytree(good_log.parent, tmp_path / "R")
    first = _cli(["runs", "import", "R", "--catalog", "runs/catalog.sqlite"], tmp_path)
    assert first.returncode == 0, first.stderr
    result = _cli(argv, tmp_path)
    assert result.returncode == code, result.stderr
    if code:
        assert names in _one_line(result)
    assert not (tmp_path / "found.toml").exists()


def test_a_protocol_too_long_to_analyse_in_memory_is_refused_before_it_runs(tmp_path: Path) -> None:
    text = (Path(__file__).resolve().parents[2] / "protocols" / "step.toml").read_text()
    long = tmp_path / "long_steps.toml"
    long.write_text(text.replace("levels = [2.0, 6.0]", "levels = [1.0, 2, 3, 4, 5, 6, 5, 4, 3, 2]")
                    .replace("hold_s = 1.5", "hold_s = 10000.0")
                    .replace('name = "step"', 'name = "long_steps"'))
    result = _cli(["run", str(long), "--out", "R", "--catalog", "none"], tmp_path)
    assert result.returncode == 2, result.stderr
    assert "ticks" in _one_line(result) and str(long) in result.stderr
    assert not (tmp_path / "R").exists()


def test_a_sweep_says_its_size_at_once_and_refuses_one_beyond_the_bound(tmp_path: Path) -> None:
    data = Path(__file__).resolve().parents[1] / "data"
    shutil.copy(data / "sweep_quasi_static.toml", tmp_path)
    offsets = ", ".join(f"{x / 100:g}" for x in range(1001))
    (tmp_path / "huge.toml").write_text(
        (data / "sweep_tiny.toml").read_text().replace('"spring.offset_deg" = [0.0, 20.0]',
                                                       f'"spring.offset_deg" = [{offsets}]')
        .replace("samples = 2", "samples = 1000"))
    result = _cli(["sweep", "huge.toml", "--out", "S"], tmp_path)
    assert result.returncode == 2 and "1001000 runs" in _one_line(result), result.stderr
    assert not (tmp_path / "S").exists()


def test_a_sweep_journal_line_not_as_written_runs_its_point_again(tmp_path: Path) -> None:
    from rrsea_bench.sweep.engine import JOURNAL, read_journal

    good = {"point": "g0000-s000", "protocol": "step", "outcome": "PASS"}
    lines = [json.dumps(good).encode(), b"[1, 2]", b"null", b'{"point": "g0001-s000", "protocol": "step"}',
             b'{"point": "caf\xe9", "protocol": "step", "outcome": "PASS"}', b"[" * 5000,
             b'{"point": "g0002-s000", "protocol": "st']
    (tmp_path / JOURNAL).write_bytes(b"\n".join(lines) + b"\n")
    assert read_journal(tmp_path) == {"g0000-s000/step": good}


def test_an_argument_that_is_not_utf8_is_one_line(tmp_path: Path) -> None:
    result = subprocess.run([os.fsencode(CLI), b"run", b"step", b"--out", b"R", b"--operator", b"\xff"],
                            cwd=tmp_path, capture_output=True, timeout=120)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.decode().strip().splitlines()
    assert len(lines) == 1 and "\\xff" in lines[0] and "not UTF-8" in lines[0]
    assert not (tmp_path / "R").exists()


def test_a_torque_no_spring_element_carries_is_one_line(tmp_path: Path) -> None:
    rows = "\n".join(f"{i * 0.01:.2f},{(i - 100) * 0.003:.4f},0,{1e308 if i == 50 else (i - 100) * 0.03:.6g}"
                     for i in range(200))
    (tmp_path / "huge.csv").write_text("t_s,inner,outer,torque_nm\n" + rows + "\n")
    result = _cli(["calib", "fit", "huge.csv", "--format", "csv", "-o", "fitted.toml"], tmp_path)
    assert result.returncode == 2, result.stderr
    assert "beyond" in _one_line(result) and "row 50" in result.stderr


def test_text_from_a_log_reaches_no_terminal_in_a_trend_or_json(tmp_path: Path) -> None:
    unit = "SN\x1b[2J\x1b]0;pwn\x07X\u009b1m"
    made = _cli(["run", "step", "--out", "R", "--unit", unit, "--catalog", "c.sqlite"], tmp_path)
    assert made.returncode == 0, made.stderr
    trend = _cli(["runs", "trend", "overshoot_pct_6nm", "-o", "t.png", "--catalog", "c.sqlite"], tmp_path)
    compared = _cli(["runs", "compare", "1", "1", "--catalog", "c.sqlite"], tmp_path)
    listed = _cli(["runs", "list", "--json", "--catalog", "c.sqlite"], tmp_path)
    assert trend.returncode == listed.returncode == compared.returncode == 0, trend.stderr + listed.stderr
    for out in (trend.stdout + trend.stderr, listed.stdout, compared.stdout):
        assert not any(c in out for c in "\x1b\x07\u009b"), repr(out)
    assert json.loads(listed.stdout)[0]["unit_serial"] == unit   # escaped on screen, kept as it is


def test_a_state_schema_that_is_not_one_is_one_line_and_import_skips_it(tmp_path: Path,
                                                                       good_log: Path) -> None:
    log = rewrite(good_log, tmp_path / "runs" / "bad" / "run.mcap",
                  schemas={"rrsea.SeaState": b"\xff" * 40})
    shutil.copytree(good_log.parent, tmp_path / "runs" / "good")
    for argv in (["inspect", str(log)], ["analyze", str(log)], ["recover", str(log), "-o", "c.mcap"]):
        result = _cli(argv, tmp_path)
        assert result.returncode == 2 and "schema of /sea/state" in _one_line(result), (argv, result.stderr)
    imported = _cli(["runs", "import", "runs", "--catalog", "c.sqlite"], tmp_path)
    assert imported.returncode == 2 and "indexed 1 runs" in imported.stdout, imported.stderr


@pytest.mark.parametrize("argv", [["--target-bandwidth", "1e308"], ["--stiffness", "1e-300", "1e300"],
                                  ["--stiffness", "1.0", "0.1"]])
def test_tune_refuses_a_requirement_no_loop_model_can_hold(tmp_path: Path, argv: list[str]) -> None:
    result = _cli(["tune", "--config", "low", "--no-check", "-o", "t.toml", *argv], tmp_path)
    assert result.returncode == 2 and argv[0] in _one_line(result), result.stderr
    assert not (tmp_path / "t.toml").exists()


def test_ctrl_c_of_a_command_that_does_not_catch_it_is_one_line_and_exit_3(tmp_path: Path,
                                                                          good_log: Path) -> None:
    """typer turns a KeyboardInterrupt no command caught into a silent exit 130: the CLI says it.
    A busy machine may still be importing when the signal lands ("interrupted during start-up",
    the entry's own line): the signal then goes later, until it lands in the command."""
    for delay_s in (0.3, 0.6, 1.2, 2.4, 4.8, 9.6):
        code, err = interrupt_while([CLI, "analyze", str(good_log), "--out", str(tmp_path / "A")], tmp_path,
                                    busy=lambda s, d=delay_s: s > d,
                                    again=lambda: shutil.rmtree(tmp_path / "A"), tries=5)
        if "during start-up" not in err:
            break
    assert code == 3 and err.strip() == "error: interrupted", (code, err)


def test_a_log_without_one_finite_measurement_is_one_line_not_metrics_out_of_nothing(
        tmp_path: Path, good_log: Path) -> None:
    """Every measured float NaN: comparisons with NaN are all false, so the step analysis gave
    an overshoot and a settling time of 0 and `calib fit-bench` fitted them, exit 0."""
    import math

    from rrsea_bench.log.schema import state_message_class

    message, _ = state_message_class()

    def no_number(topic: str, data: bytes) -> bytes:
        if topic != "/sea/state":
            return data
        state = message()
        state.ParseFromString(data)
        for f in state.DESCRIPTOR.fields:
            if f.type == f.TYPE_DOUBLE and f.name != "t_s":
                setattr(state, f.name, math.nan)
        return state.SerializeToString()

    log = rewrite(good_log, tmp_path / "nan" / "run.mcap", no_number)
    for argv in (["analyze", str(log), "--out", "A"],
                 ["calib", "fit-bench", str(log), "--config", "medium", "-o", "fitted.toml"]):
        result = _cli(argv, tmp_path)
        line = _one_line(result)
        assert result.returncode == 2 and "no finite sample of tau_model_nm" in line, (argv, result.stderr)
    assert not (tmp_path / "fitted.toml").exists()


def test_a_log_that_lost_samples_is_indexed_unjudged_and_its_recovered_copy_says_so(
        tmp_path: Path, good_log: Path) -> None:
    """A byte flipped in a chunk of a PASS run: `runs import` indexed it as PASS without a word,
    and `recover` wrote a copy claiming "completed" that nothing marked as short of samples."""
    damaged = tmp_path / "runs" / "flipped" / "run.mcap"
    damaged.parent.mkdir(parents=True)
    data = bytearray(good_log.read_bytes())
    data[len(data) // 2] ^= 0x10
    damaged.write_bytes(bytes(data))
    imported = _cli(["runs", "import", "runs", "--catalog", "c.sqlite"], tmp_path)
    assert imported.returncode == 0 and "indexed unjudged" in imported.stderr, imported.stderr
    listed = json.loads(_cli(["runs", "list", "--json", "--catalog", "c.sqlite"], tmp_path).stdout)
    assert [r["outcome"] for r in listed] == [None]
    # Found again as the table shows it (`--outcome unjudged` was refused as no outcome).
    unjudged = _cli(["runs", "list", "--json", "--outcome", "unjudged", "--catalog", "c.sqlite"], tmp_path)
    passed = _cli(["runs", "list", "--json", "--outcome", "PASS", "--catalog", "c.sqlite"], tmp_path)
    assert len(json.loads(unjudged.stdout)) == 1 and json.loads(passed.stdout) == [], unjudged.stderr
    recovered = _cli(["recover", str(damaged), "-o", "copy.mcap"], tmp_path)
    assert recovered.returncode == 0, recovered.stderr
    from rrsea_bench.log.reader import load_run

    copy = load_run(tmp_path / "copy.mcap")
    event = copy.event("recovered")
    assert event is not None and event["samples"] == len(copy.samples) < len(load_run(good_log).samples)
    analyzed = _cli(["analyze", "copy.mcap", "--out", "A"], tmp_path)
    assert "recovered by rrsea-bench recover" in analyzed.stderr, analyzed.stderr
    (tmp_path / "again").mkdir()
    shutil.copy(tmp_path / "copy.mcap", tmp_path / "again" / "run.mcap")
    again = _cli(["runs", "import", "again", "--catalog", "c2.sqlite"], tmp_path)
    assert "indexed unjudged" in again.stderr, again.stderr
