"""Bad input and unlucky places, as a careless user meets them: each case is one line on stderr,
the documented exit code, no traceback, and every file that was there before is still there,
byte for byte. Every case fails early, before a run would start."""

from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.writer import Writer

from rrsea_bench.log.recorder import Recorder
from rrsea_bench.model.params import load_params
from rrsea_bench.protocol import load_protocol
from rrsea_bench.runner import run_protocol
from tests.helpers import forked_cli
from tests.helpers.tmpfs import small_tmpfs

CLI = str(Path(sys.executable).with_name("rrsea-bench"))
DATA = Path(__file__).parents[1] / "data"
TINY = DATA / "tiny_quasi_static.toml"


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A whole run folder (run.mcap, metrics.json, plot) of a one-second sweep."""
    out = tmp_path_factory.mktemp("finished") / "R"
    run_protocol(load_protocol(TINY), load_params("high"), "sim", out)
    return out


def snapshot(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def foreign_mcap(path: Path) -> None:
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema("foo", "jsonschema", b"{}")
        channel = w.register_channel("/foo", "json", schema)
        w.add_message(channel, 1, b"{}", 1)
        w.finish()


def empty_log(path: Path) -> None:
    """A log of a run that failed its start-up checks: config, an end, no sample."""
    rec = Recorder(path, metadata={}, attachments={}, config={"protocol": {}})
    rec.close("BackendError: motor 'innfos' id 1: no answer")


def flip_byte(path: Path, at_fraction: float) -> None:
    data = bytearray(path.read_bytes())
    data[int(len(data) * at_fraction)] ^= 0x10
    path.write_bytes(bytes(data))


def setup(tmp: Path, run: Path) -> None:
    """Everything a case may point at, under tmp."""
    shutil.copytree(run, tmp / "R")
    (tmp / "D").mkdir()
    (tmp / "a_file").write_text("not a folder\n")
    (tmp / "binary.toml").write_bytes(b"\xff\xfe\x00\x01name = 1\n\x80\x81")
    (tmp / "protocol_dir.toml").mkdir()
    (tmp / "suite").mkdir()
    (tmp / "suite" / "summary.json").write_text("{}\n")
    (tmp / "data.csv").write_text("t_s,inner,outer,torque_nm\n0,0,0,0\n0.001,0,0,0\n")
    (tmp / "limits.toml").write_text(TINY.read_text() + "[limits]\nrms_error_nm = 3\n")
    (tmp / "ten_bytes.mcap").write_bytes(b"\x89MCAP0\r\n\x01\x02")
    foreign_mcap(tmp / "foreign.mcap")
    empty_log(tmp / "empty.mcap")
    shutil.copy(run / "run.mcap", tmp / "flipped.mcap")
    flip_byte(tmp / "flipped.mcap", 0.5)


# (case, arguments, what the one line says, exit code)
CASES: list[tuple[str, list[str], str, int]] = [
    (
        "run into an existing run folder",
        ["run", "{tiny}", "--out", "{tmp}/R"],
        "R already holds a run; choose another folder, or --overwrite",
        2,
    ),
    ("--out empty", ["run", "{tiny}", "--out", ""], "--out: empty path", 2),
    ("--out a file", ["run", "{tiny}", "--out", "{tmp}/a_file"], "a_file is a file, not a folder", 2),
    ("--out the log itself", ["run", "{tiny}", "--out", "{tmp}/R/run.mcap"], "run.mcap is a file", 2),
    (
        "--out under /proc",
        ["run", "{tiny}", "--out", "/proc/rrsea-x/y"],
        "--out: cannot create /proc/rrsea-x/y",
        2,
    ),
    (
        "--rerun-file onto a run log",
        ["run", "{tiny}", "--rerun", "save", "--rerun-file", "{tmp}/R/run.mcap", "--out", "{tmp}/D"],
        "--rerun-file: ",
        2,
    ),
    ("--rerun-file without --rerun save (it did nothing)",
     ["run", "{tiny}", "--rerun-file", "{tmp}/x.rrd", "--out", "{tmp}/D3"], "only with --rerun save", 2),
    ("--serve-seconds without --rerun serve (it did nothing)",
     ["run", "{tiny}", "--serve-seconds", "5", "--out", "{tmp}/D4"], "only with --rerun serve", 2),
    (
        "--rerun-file onto the run's own log",
        ["run", "{tiny}", "--rerun", "save", "--rerun-file", "{tmp}/D2/run.mcap", "--out", "{tmp}/D2"],
        "where the run writes its log",
        2,
    ),
    (
        "calib fit onto its own log",
        ["calib", "fit", "{tmp}/R/run.mcap", "-o", "{tmp}/R/run.mcap"],
        "run.mcap is also an input of this command",
        2,
    ),
    (
        "calib fit onto its own CSV",
        ["calib", "fit", "{tmp}/data.csv", "--format", "csv", "-o", "{tmp}/data.csv"],
        "data.csv is also an input of this command",
        2,
    ),
    ("calib fit -o a folder", ["calib", "fit", "{tmp}/R/run.mcap", "-o", "{tmp}/D"], "D is a folder", 2),
    ("calib fit -o empty", ["calib", "fit", "{tmp}/R/run.mcap", "-o", ""], "-o: empty path", 2),
    (
        "calib fit-dynamics onto its log",
        ["calib", "fit-dynamics", "{tmp}/R/run.mcap", "-o", "{tmp}/R/run.mcap"],
        "is also an input",
        2,
    ),
    ("view --save onto its log", ["view", "{tmp}/R/run.mcap", "--save", "{tmp}/R/run.mcap"], "--save: ", 2),
    (
        "view --save into /proc",
        ["view", "{tmp}/R/run.mcap", "--save", "/proc/rrsea-x/v.rrd"],
        "--save: cannot",
        2,
    ),
    ("view with no display", ["view", "{tmp}/R/run.mcap"], "use --serve", 2),
    ("analyze --out the log", ["analyze", "{tmp}/R/run.mcap", "--out", "{tmp}/R/run.mcap"], "--out: ", 2),
    ("analyze --out a file", ["analyze", "{tmp}/R/run.mcap", "--out", "{tmp}/a_file"], "a_file is a file", 2),
    ("report of no such log", ["report", "{tmp}/nowhere.mcap"], "nowhere.mcap: no such file", 2),
    ("report of a folder with no log", ["report", "{tmp}/D"], "D: no run.mcap in this folder", 2),
    ("report onto the run's metrics", ["report", "{tmp}/R", "-o", "{tmp}/R/metrics.json"],
     "metrics.json is a run's metrics.json", 2),
    ("report onto a page that is no page", ["report", "{tmp}/R", "-o", "{tmp}/page.txt"], "is not .html", 2),
    ("report of a foreign MCAP", ["report", "{tmp}/foreign.mcap"], "foreign.mcap", 2),
    ("report of a ten-byte log", ["report", "{tmp}/ten_bytes.mcap"], "ten_bytes.mcap", 2),
    ("report of a damaged log", ["report", "{tmp}/flipped.mcap"], "--recover reads the rest", 2),
    ("report of a log with no sample", ["report", "{tmp}/empty.mcap"], "holds no samples", 2),
    ("runs site onto a file", ["runs", "site", "--out", "{tmp}/a_file", "--catalog", "{tmp}/none.sqlite"],
     "none.sqlite", 2),
    ("runs site with no catalogue", ["runs", "site", "--out", "{tmp}/suite"], "no catalogue at", 2),
    ("runs site --out empty (not the working folder)", ["runs", "site", "--out", ""], "--out: empty path", 2),
    ("runs site on a port past 65535", ["runs", "site", "--out", "{tmp}/X", "--serve", "--port", "70000"],
     "'--port': Input should be less than or equal to 65535", 2),
    ("analyze --out empty", ["analyze", "{tmp}/R/run.mcap", "--out", ""], "--out: empty path", 2),
    (
        "analyze a foreign MCAP",
        ["analyze", "{tmp}/foreign.mcap"],
        "foreign.mcap: not a readable MCAP run log",
        2,
    ),
    ("analyze a log without samples", ["analyze", "{tmp}/empty.mcap"], "empty.mcap: holds no samples", 2),
    ("analyze a bit-flipped log", ["analyze", "{tmp}/flipped.mcap"], "is corrupt", 2),
    (
        "inspect a 10-byte MCAP",
        ["inspect", "{tmp}/ten_bytes.mcap"],
        "ten_bytes.mcap: not a readable MCAP run log",
        2,
    ),
    ("inspect a folder", ["inspect", "{tmp}/D"], "D: is a folder", 2),
    ("recover onto its input", ["recover", "{tmp}/R/run.mcap", "-o", "{tmp}/R/run.mcap"], "exists", 2),
    ("twin --write-bench onto a run log", ["twin", "--write-bench", "{tmp}/R/run.mcap"], "is a run log", 2),
    ("twin --write-bench onto a folder", ["twin", "--write-bench", "{tmp}/D"], "D is a folder", 2),
    (
        "twin --write-bench onto a file of the user's",
        ["twin", "--write-bench", "{tmp}/a_file"],
        "not a twin's bench file",
        2,
    ),
    (
        "twin --write-bench under /proc",
        ["twin", "--write-bench", "/proc/rrsea-x/b.toml"],
        "--write-bench: cannot",
        2,
    ),
    (
        "run all into an existing suite",
        ["run", "all", "--out", "{tmp}/suite"],
        "suite already holds a run",
        2,
    ),
    (
        "run all --config",
        ["run", "all", "--config", "medium", "--out", "{tmp}/S"],
        "--config does not apply",
        2,
    ),
    (
        "run all --controller",
        ["run", "all", "--controller", "pi", "--out", "{tmp}/S"],
        "--controller does not apply",
        2,
    ),
    ("run all --out empty", ["run", "all", "--out", ""], "--out: empty path", 2),
    (
        "a binary protocol file",
        ["run", "{tmp}/binary.toml", "--out", "{tmp}/X"],
        "binary.toml: not a UTF-8 text file",
        2,
    ),
    ("a folder as the protocol", ["run", "{tmp}/protocol_dir.toml", "--out", "{tmp}/X"], "is a folder", 2),
    ("a folder as --config", ["run", "{tiny}", "--config", "{tmp}/D", "--out", "{tmp}/X"], "--config: ", 2),
    (
        "a binary --config",
        ["run", "{tiny}", "--config", "{tmp}/binary.toml", "--out", "{tmp}/X"],
        "not a UTF-8 text file",
        2,
    ),
    (
        "rich markup kept in a message",
        ["run", "{tmp}/limits.toml", "--out", "{tmp}/X"],
        "[limits.rms_error_nm] must be a table",
        2,
    ),
]


def run_cli(
    args: list[str], tmp: Path, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    argv = [a.format(tmp=tmp, tiny=TINY) for a in args]
    return forked_cli.run(argv, tmp, env or _headless(), timeout=120)


def _headless() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}


def assert_one_line(result: subprocess.CompletedProcess[str], message: str, code: int) -> None:
    lines = result.stderr.strip().splitlines()
    assert "Traceback" not in result.stderr + result.stdout
    assert len(lines) == 1, result.stderr
    assert message in lines[0], lines[0]
    assert result.returncode == code, result.stderr


@pytest.mark.parametrize(("args", "message", "code"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_its_exit_code_and_nothing_lost(
    tmp_path: Path, finished_run: Path, args: list[str], message: str, code: int
) -> None:
    setup(tmp_path, finished_run)
    before = snapshot(tmp_path)
    result = run_cli(args, tmp_path)
    assert_one_line(result, message, code)
    after = snapshot(tmp_path)
    assert {k: after.get(k) for k in before} == before  # nothing lost, nothing overwritten
    assert not (tmp_path / "runs").exists() and not (tmp_path / "X").exists()


def test_a_second_run_into_a_locked_folder_is_refused(tmp_path: Path) -> None:
    with open(tmp_path / ".R.lock", "ab") as lock:  # what a run in progress holds
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        result = run_cli(["run", "{tiny}", "--out", "{tmp}/R"], tmp_path)
    assert_one_line(result, "another run is writing into", 2)
    assert not (tmp_path / "R").exists()


def test_overwrite_moves_the_old_run_aside_whole(tmp_path: Path, finished_run: Path) -> None:
    setup(tmp_path, finished_run)
    (tmp_path / "R" / "run.rrd").write_bytes(b"stale dashboard")
    before = snapshot(tmp_path / "R")
    result = run_cli(["run", "{tiny}", "--out", "{tmp}/R", "--overwrite", "-q"], tmp_path)
    assert result.returncode == 0, result.stderr
    (aside,) = tmp_path.glob("R.old-*")
    assert snapshot(aside) == before  # the old run, every file, untouched
    assert "run.rrd" not in {p.name for p in (tmp_path / "R").iterdir()}  # no stale file mixed in
    assert str(aside.name) in result.stdout
    assert not list(tmp_path.glob(".*.lock"))  # the lock went with the run


def test_a_run_that_fails_before_its_first_tick_gives_the_old_run_back(
    tmp_path: Path, finished_run: Path
) -> None:
    """--overwrite, then the hardware's start-up fails: the old run is back where it was."""
    setup(tmp_path, finished_run)
    bench = tmp_path / "bench.toml"
    bench.write_text(
        'name = "nothing-there"\n[motor]\nprotocol = "innfos"\nid = 1\ninterface = "virtual"\n'
        'channel = "rrsea-no-drive"\n[encoders.inner]\nport = "/dev/rrsea-none-1"\n'
        '[encoders.outer]\nport = "/dev/rrsea-none-2"\n'
        "[limits]\ncurrent_a = 30.0\ntorque_nm = 30.0\nvelocity_rad_s = 60.0\n"
    )
    before = snapshot(tmp_path / "R")
    result = run_cli(
        [
            "run",
            str(DATA / "hw_short.toml"),
            "--backend",
            "hw",
            "--bench",
            str(bench),
            "--out",
            "{tmp}/R",
            "--overwrite",
            "-q",
        ],
        tmp_path,
    )
    assert_one_line(result, "nothing ran", 2)
    assert snapshot(tmp_path / "R") == before
    assert not list(tmp_path.glob("R.old-*"))


def test_a_protocol_name_cannot_leave_runs(tmp_path: Path) -> None:
    result = run_cli(["run", str(DATA / "escaping_name.toml"), "-q"], tmp_path)
    assert result.returncode == 0, result.stderr
    (folder,) = [p for p in (tmp_path / "runs").iterdir() if p.is_dir()]   # beside it: the catalogue
    assert folder.name.startswith("escape_drive_-") and (folder / "run.mcap").is_file()
    assert {p.name for p in tmp_path.iterdir()} == {"runs"}


def test_an_unexpected_error_is_one_line_exit_4_and_a_traceback_file(tmp_path: Path) -> None:
    """A bug (here: a protocol loader that raises RuntimeError) is no traceback on the screen."""
    code = (
        "import sys, rrsea_bench.cli.main as cli, rrsea_bench.protocol as protocol\n"
        "def broken(name):\n    raise RuntimeError('a bug')\n"
        "protocol.load_protocol = broken\nsys.argv = ['rrsea-bench', 'run', 'step']\ncli.main()\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120
    )
    assert_one_line(result, "unexpected RuntimeError: a bug (a bug; the traceback is in", 4)
    where = Path(result.stderr.split("the traceback is in ")[1].rstrip(")\n"))
    assert "Traceback" in where.read_text() and "a bug" in where.read_text()
    where.unlink()


def test_a_read_only_place_is_one_line_and_nothing_written(tmp_path: Path, finished_run: Path) -> None:
    """--out, analyze --out, calib fit -o and view --save onto a read-only file system (a real
    one: root's permission checks do not stop root, a read-only mount does)."""
    with small_tmpfs(tmp_path / "ro", "ro,size=64k") as ro:
        setup(tmp_path, finished_run)
        for args, option in ((["run", "{tiny}", "--out", "{tmp}/ro/R"], "--out: cannot create"),
                             (["analyze", "{tmp}/R/run.mcap", "--out", "{tmp}/ro/A"], "--out: cannot create"),
                             (["calib", "fit", "{tmp}/R/run.mcap", "-o", "{tmp}/ro/c.toml"], "-o: cannot"),
                             (["view", "{tmp}/R/run.mcap", "--save", "{tmp}/ro/v.rrd"], "--save: cannot")):
            assert_one_line(run_cli(args, tmp_path), option, 2)
        assert list(ro.iterdir()) == []


@pytest.mark.parametrize("load", [load_params, load_protocol])
def test_a_folder_or_a_binary_file_where_a_toml_goes_is_one_line(tmp_path: Path, load: object) -> None:
    """Whoever reads the file (`calib fit-bench --config`, `tune --config`, not only `run`): one
    line naming it, never a traceback."""
    from rrsea_bench.errors import ConfigError

    folder = tmp_path / "calib.toml"
    folder.mkdir()
    binary = tmp_path / "unit.toml"
    binary.write_bytes(b"\xff\xfe\x00binary")
    for path, says in ((folder, "is a folder, not a parameter or protocol file"),
                       (binary, "not a UTF-8 text file")):
        with pytest.raises(ConfigError) as e:
            load(path)  # type: ignore[operator]
        assert str(e.value).startswith(f"{path}: {says}") and "\n" not in str(e.value)
