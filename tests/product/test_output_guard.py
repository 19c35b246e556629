"""The output guard (issue 30, part 2): no command's output replaces a run's log or metrics, an
input, or the folder `--overwrite` moves aside; a symlink is written through, a device node or
a FIFO written to and never replaced, `-` is standard output; new files get the umask's mode.

Every command that writes a file is tried, as the installed script, with its output pointed at
another run's run.mcap and metrics.json: each must exit 2 with one line naming the option, and
both files must be byte for byte as they were."""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import stat
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from rrsea_bench.log.folder import write_atomic
from rrsea_bench.log.reader import load_run
from tests.helpers import forked_cli
from tests.helpers.processes import interrupt_while
from tests.helpers.tmpfs import small_tmpfs

CLI = str(Path(sys.executable).with_name("rrsea-bench"))
BENCH = '[motor]\nprotocol = "mit"\nid = 1\ninterface = "virtual"\nchannel = "guard"\n' \
        '[encoders.inner]\nport = "/dev/null"\n[encoders.outer]\nport = "/dev/null"\n'


def _cli(argv: list[str], cwd: Path, timeout: float = 180) -> subprocess.CompletedProcess[str]:
    return forked_cli.run(argv, cwd, {**os.environ, "XDG_CACHE_HOME": str(cwd / "cache")}, timeout=timeout)


def _digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.iterdir()) if p.is_file()}


@pytest.fixture(scope="module")
def a_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One finished run (`step`, seconds) and a catalogue indexing it, copied by each test."""
    root = tmp_path_factory.mktemp("guard")
    done = _cli(["run", "step", "--out", "R", "--catalog", "runs/catalog.sqlite"], root)
    assert done.returncode == 0, done.stderr
    (root / "bench.toml").write_text(BENCH)
    return root


@pytest.fixture
def lab(a_run: Path, tmp_path: Path) -> Iterator[Path]:
    for name in ("R", "runs"):
        shutil.copytree(a_run / name, tmp_path / name)
    shutil.copy(a_run / "bench.toml", tmp_path)
    shutil.copytree(tmp_path / "R", tmp_path / "S")   # a second run, for the commands that read one
    before = _digest(tmp_path / "R")
    yield tmp_path
    assert _digest(tmp_path / "R") == before, "a run's files were changed"


# Each command that writes a file, with {T} where its output goes.
WRITERS = {
    "run --junit": ["run", "step", "--out", "N", "--catalog", "none", "--junit", "{T}"],
    "run --rerun-file": ["run", "step", "--out", "N", "--catalog", "none", "--rerun", "save",
                         "--rerun-file", "{T}"],
    "view --save": ["view", "S/run.mcap", "--save", "{T}"],
    "recover -o": ["recover", "S/run.mcap", "-o", "{T}"],
    "tune -o": ["tune", "--config", "low", "--controller", "pi", "-o", "{T}"],
    "calib fit -o": ["calib", "fit", "S/run.mcap", "-o", "{T}"],
    "calib fit-dynamics -o": ["calib", "fit-dynamics", "S/run.mcap", "-o", "{T}"],
    "calib fit-bench -o": ["calib", "fit-bench", "S/run.mcap", "--config", "high", "-o", "{T}"],
    "design --write": ["design", "--k0-max", "0.1", "--write", "{T}"],
    "runs list --junit": ["runs", "list", "--junit", "{T}"],
    "runs show --junit": ["runs", "show", "1", "--junit", "{T}"],
    "bench jog --out": ["bench", "jog", "--bench", "bench.toml", "--by", "1", "--out", "{T}"],
    "bench monitor --record": ["bench", "monitor", "--bench", "bench.toml", "--record", "{T}"],
    "bench dump-config -o": ["bench", "dump-config", "--bench", "bench.toml", "-o", "{T}"],
}


# `nowhere/../`: the missing folder is made before the write, and its `..` is then this one. Each
# command meets both of a run's files and both spellings, every pairing by half the commands
# (the four targets for each of the 17 commands took a minute of the suite).
TARGETS = (("R/run.mcap", "nowhere/../R/metrics.json"), ("R/metrics.json", "nowhere/../R/run.mcap"))


@pytest.mark.parametrize(("command", "target"), [(command, target) for k, command in enumerate(WRITERS)
                                                 for target in TARGETS[k % 2]])
def test_no_command_overwrites_a_runs_log_or_metrics(lab: Path, command: str, target: str) -> None:
    argv = [target if a == "{T}" else a for a in WRITERS[command]]
    result = _cli(argv, lab)
    assert result.returncode == 2, (command, result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and target in lines[0], (command, lines)


def test_analyze_rewrites_its_own_logs_metrics_but_never_another_runs(lab: Path) -> None:
    result = _cli(["analyze", "S/run.mcap", "--out", "R"], lab)
    assert result.returncode == 2 and "R/metrics.json is a run's metrics.json" in result.stderr, result.stderr
    (lab / "S" / "metrics.json").unlink()
    again = _cli(["analyze", "S/run.mcap"], lab)
    assert again.returncode == 0, again.stderr
    assert (lab / "S" / "metrics.json").is_file()


def test_overwrite_never_moves_the_working_folder_aside(lab: Path) -> None:
    """`run --out . --overwrite` inside a run folder would rename the working folder, and the new
    run's relative paths would then write into the old run moved aside."""
    result = _cli(["run", "step", "--out", ".", "--overwrite", "--catalog", "none"], lab / "R")
    assert result.returncode == 2 and "holds the working folder" in result.stderr, result.stderr
    assert not list(lab.glob("R.old-*"))
    (lab / "R" / "notes").mkdir()
    outer = _cli(["run", "step", "--out", "..", "--overwrite", "--catalog", "none"], lab / "R" / "notes")
    assert outer.returncode == 2 and "holds the working folder" in outer.stderr, outer.stderr
    (lab / "R" / "notes").rmdir()


def test_a_design_never_replaces_its_own_config(lab: Path) -> None:
    base = lab / "base.toml"
    shutil.copy(Path(__file__).resolve().parents[2] / "calib" / "rrseans_prototype.toml", base)
    before = base.read_bytes()
    result = _cli(["design", "--config", "base.toml", "--k0-max", "0.1", "--write", "base.toml"], lab)
    assert result.returncode == 2 and "--write" in result.stderr and base.read_bytes() == before


def test_a_symlink_is_written_through_and_kept(lab: Path) -> None:
    real = lab / "reports" / "ci.xml"
    real.parent.mkdir()
    real.write_text("old\n")
    real.chmod(0o640)
    (lab / "junit.xml").symlink_to(real)
    result = _cli(["runs", "list", "--junit", "junit.xml"], lab)
    assert result.returncode == 0, result.stderr
    assert (lab / "junit.xml").is_symlink(), "the link was replaced by a file"
    assert real.read_text().startswith("<?xml") and stat.S_IMODE(real.stat().st_mode) == 0o640


def test_a_fifo_is_written_to_and_stays_a_fifo(lab: Path) -> None:
    fifo = lab / "pipe.xml"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()), daemon=True)
    reader.start()
    result = _cli(["runs", "list", "--junit", str(fifo)], lab, timeout=60)
    reader.join(30)
    assert result.returncode == 0, result.stderr
    assert stat.S_ISFIFO(os.stat(fifo).st_mode) and got and got[0].startswith(b"<?xml")


@pytest.mark.skipif(os.geteuid() != 0, reason="making a device node takes root")
def test_a_device_node_is_written_to_and_never_replaced(lab: Path) -> None:
    # A null device of our own: the guard failing must not replace the machine's /dev/null.
    null = lab / "null"
    os.mknod(null, 0o666 | stat.S_IFCHR, os.makedev(1, 3))
    result = _cli(["runs", "list", "--junit", str(null)], lab)
    assert result.returncode == 0, result.stderr
    assert stat.S_ISCHR(os.stat(null).st_mode), "the device node was replaced by a file"


def test_dash_is_standard_output(lab: Path) -> None:
    result = _cli(["runs", "show", "1", "--junit", "-"], lab)
    assert result.returncode == 0, result.stderr
    assert "<testsuites" in result.stdout and not (lab / "-").exists()
    for command in ("list", "show"):   # JSON and XML on one stdout: neither parses
        both = _cli(["runs", command, *(["1"] if command == "show" else []), "--json", "--junit", "-"], lab)
        assert both.returncode == 2 and "--json already writes to standard output" in both.stderr


@pytest.mark.parametrize("argv", [["analyze", "S/run.mcap", "--out", "-"], ["run", "step", "--out", "-"],
                                  ["run", "all", "--out", "-"], ["runs", "export", "--parquet", "-"],
                                  ["design", "--figures", "-"], ["sweep", "s.toml", "--out", "-"]])
def test_dash_is_never_a_folder(lab: Path, argv: list[str]) -> None:
    """`analyze --out -` made a folder named "-"."""
    result = _cli(argv, lab)
    assert result.returncode == 2 and "'-' is standard output" in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and not (lab / "-").exists()


def test_new_files_get_the_umasks_mode_and_a_replaced_file_keeps_its_own(tmp_path: Path) -> None:
    old = os.umask(0o027)
    try:
        new = write_atomic(tmp_path / "new.json", "{}\n")
        assert stat.S_IMODE(new.stat().st_mode) == 0o640
        kept = tmp_path / "kept.json"
        kept.write_text("{}\n")
        kept.chmod(0o604)
        write_atomic(kept, "[]\n")
        assert stat.S_IMODE(kept.stat().st_mode) == 0o604 and kept.read_text() == "[]\n"
    finally:
        os.umask(old)


def test_a_run_writes_its_metrics_with_the_umasks_mode(tmp_path: Path) -> None:
    result = subprocess.run(["sh", "-c", f"umask 022 && exec {CLI} run step --out R --catalog none"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stderr
    for name in ("metrics.json", "run.mcap"):
        assert stat.S_IMODE((tmp_path / "R" / name).stat().st_mode) == 0o644, name


def test_a_jog_that_failed_its_start_leaves_nothing_that_blocks_the_retry(tmp_path: Path) -> None:
    (tmp_path / "bench.toml").write_text(BENCH.replace("/dev/null", str(tmp_path / "no-such-port")))
    argv = ["bench", "jog", "--bench", "bench.toml", "--by", "1", "--out", "jog.mcap"]
    first = _cli(argv, tmp_path)
    assert first.returncode == 2 and "no-such-port" in first.stderr, first.stderr
    log = load_run(tmp_path / "jog.mcap")   # the log it left reads back: a bench tool's, no sample
    assert len(log.samples) == 0 and log.config["bench_tool"] == "jog"
    again = _cli(argv, tmp_path)
    assert again.returncode == 2 and "no-such-port" in again.stderr, again.stderr   # not "exists"


@pytest.mark.parametrize("command", ["runs list --junit", "view --save", "design --write", "calib fit -o"])
def test_a_link_to_another_runs_metrics_is_refused_as_the_file_is(lab: Path, command: str) -> None:
    (lab / "report").symlink_to(lab / "R" / "metrics.json")
    argv = {"runs list --junit": ["runs", "list", "--junit", "report"],
            "view --save": ["view", "S/run.mcap", "--save", "report"],
            "design --write": ["design", "--k0-max", "0.1", "--write", "report"],
            "calib fit -o": ["calib", "fit", "S/run.mcap", "-o", "report"]}[command]
    result = _cli(argv, lab)
    assert result.returncode == 2 and "report is a run's metrics.json" in result.stderr, result.stderr


def test_analyze_of_another_log_in_a_run_folder_leaves_the_folders_metrics(lab: Path) -> None:
    """A folder's metrics.json is its run.mcap's: a second log copied beside it has none there."""
    shutil.copy(lab / "S" / "run.mcap", lab / "R" / "other.mcap")
    result = _cli(["analyze", "R/other.mcap"], lab)
    assert result.returncode == 2 and "R/metrics.json is a run's metrics.json" in result.stderr, result.stderr
    (lab / "R" / "other.mcap").unlink()


@pytest.mark.parametrize("argv", [
    ["recover", "S/run.mcap", "-o", "-"],
    ["view", "S/run.mcap", "--save", "-"],
    ["design", "--k0-max", "0.1", "--write", "-"],
    ["calib", "fit", "S/run.mcap", "-o", "{FIFO}"],
    ["twin", "--write-bench", "{FIFO}"],
])
def test_an_output_read_back_later_is_a_file_never_a_stream(lab: Path, argv: list[str]) -> None:
    """Only a report read once (--junit) may be `-`, a FIFO or a device: a parameter file, a bench
    file, a log or a dashboard written there is lost (and the twin would remove the node at exit)."""
    fifo = lab / "fifo"
    os.mkfifo(fifo)
    result = _cli([str(fifo) if a == "{FIFO}" else a for a in argv], lab)
    assert result.returncode == 2 and "this output is a file" in result.stderr, result.stderr
    assert stat.S_ISFIFO(os.stat(fifo).st_mode) and not (lab / "-").exists()


def test_a_successful_run_says_nothing_on_stderr_where_it_is_not_a_terminal(tmp_path: Path) -> None:
    result = _cli(["run", "step", "--out", "R", "--catalog", "none"], tmp_path)
    assert result.returncode == 0 and result.stderr == "", repr(result.stderr)


def test_a_sweep_onto_a_full_disk_is_one_line_and_keeps_what_it_wrote(tmp_path: Path) -> None:
    """A tmpfs of one page: sweep.toml fits, the journal of its points does not."""
    with small_tmpfs(tmp_path / "disk", "size=4k") as disk:
        data = Path(__file__).parents[1] / "data"
        result = _cli(["sweep", str(data / "sweep_tiny.toml"), "--out", str(disk / "S"), "--workers", "1"],
                      tmp_path)
        assert result.returncode == 2, result.stderr
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and "disk full" in lines[0] and str(disk / "S") in lines[0], lines
        assert (disk / "S" / "sweep.toml").is_file() and not list((disk / "S").glob("*.tmp"))


def test_a_hard_link_to_a_runs_file_is_refused_before_an_in_place_writer_changes_it(lab: Path) -> None:
    os.link(lab / "R" / "metrics.json", lab / "hard.rrd")
    result = _cli(["view", "S/run.mcap", "--save", "hard.rrd"], lab)
    assert result.returncode == 2 and "hard link" in result.stderr, result.stderr


def test_a_name_too_long_for_the_system_is_one_line(tmp_path: Path) -> None:
    result = _cli(["run", "step", "--out", "R" * 300, "--catalog", "none"], tmp_path)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "name too long" in lines[0] and len(lines[0]) < 200, lines


def test_the_twin_keeps_a_bench_file_someone_changed_and_removes_its_own(tmp_path: Path) -> None:
    def twin() -> subprocess.Popen[str]:
        return subprocess.Popen([CLI, "twin", "--write-bench", "tw.toml"], cwd=tmp_path, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)

    for edited in (False, True):
        proc = twin()
        assert proc.stdout is not None
        said = [proc.stdout.readline()]
        while said[-1] and "twin up" not in said[-1]:
            said.append(proc.stdout.readline())
        assert "twin up" in said[-1], (said, proc.stderr.read() if proc.stderr else "")
        if edited:   # as `bench zero` writes its offsets into it
            with open(tmp_path / "tw.toml", "a") as f:
                f.write("# zeroed on the bench, room 2\n")
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode in (0, 3), err   # 3: the Ctrl-C reached it before it waited for one
        assert (tmp_path / "tw.toml").exists() == edited, (edited, proc.returncode, err)


def test_a_second_twin_replaces_neither_a_running_twins_nor_a_zeroed_bench_file(tmp_path: Path) -> None:
    """A second twin on the same --write-bench overwrote the first's file, then deleted it when it
    stopped: the offsets `bench zero` had written were lost, and the first twin had no file."""
    first = subprocess.Popen([CLI, "twin", "--write-bench", "tw.toml"], cwd=tmp_path, text=True,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert first.stdout is not None
    said = [first.stdout.readline()]
    while said[-1] and "twin up" not in said[-1]:
        said.append(first.stdout.readline())
    try:
        before = (tmp_path / "tw.toml").read_bytes()
        second = _cli(["twin", "--write-bench", "tw.toml"], tmp_path, timeout=60)
        assert second.returncode == 2 and "the bench file of a running twin" in second.stderr, second.stderr
        design = _cli(["design", "--k0-max", "0.1", "--write", "tw.toml"], tmp_path)
        assert design.returncode == 2 and "the bench file of a running twin" in design.stderr, design.stderr
        assert (tmp_path / "tw.toml").read_bytes() == before
    finally:
        first.send_signal(signal.SIGINT)
        first.communicate(timeout=60)
    zeroed = tmp_path / "zeroed.toml"   # a stopped twin's file that `bench zero` then edited
    zeroed.write_bytes(before + b"# bench zero 2026-12-24T10:00; was 0.0\n")
    again = _cli(["twin", "--write-bench", "zeroed.toml"], tmp_path, timeout=60)
    assert again.returncode == 2 and "a bench file ([motor], [encoders])" in again.stderr, again.stderr


def test_view_save_is_whole_or_not_there_after_a_ctrl_c(lab: Path) -> None:
    """Interrupted halfway, `view --save` leaves neither a truncated .rrd nor its temporary."""
    code, err = interrupt_while([CLI, "view", "S/run.mcap", "--save", "v.rrd"], lab,
                                busy=lambda s: bool(list(lab.glob(".v.rrd.*"))),   # it is saving
                                again=(lab / "v.rrd").unlink)
    assert code == 3 and "interrupted" in err, (code, err)
    assert not (lab / "v.rrd").exists() and not list(lab.glob(".v.rrd.*"))
    whole = _cli(["view", "S/run.mcap", "--save", "v.rrd"], lab)
    assert whole.returncode == 0 and (lab / "v.rrd").stat().st_size > 0 and not list(lab.glob(".v.rrd.*"))


@pytest.mark.parametrize(("argv", "planted"), [
    (["analyze", "S/run.mcap", "--out", "A"], "A/traces.png"),
    (["calib", "fit", "S/run.mcap", "-o", "F/unit.toml"], "F/unit_fit.png"),
    (["runs", "export", "--parquet", "E"], "E/runs.parquet"),
    (["design", "--k0-max", "0.1", "--figures", "G"], "G/design_space.png"),
])
@pytest.mark.parametrize("how", ["symlink", "hard link", "fifo"])
def test_a_file_the_command_names_itself_is_never_followed(lab: Path, argv: list[str], planted: str,
                                                           how: str) -> None:
    """A plot, a fit's figure or an export's table is written under a name the user did not type:
    a link or a FIFO planted there is refused, never followed (nor waited on)."""
    if argv[0] == "calib":   # a quasi-static log to fit: the step run is refused before any file
        tiny = Path(__file__).parents[1] / "data" / "tiny_quasi_static.toml"
        done = _cli(["run", str(tiny), "--out", "Q", "--catalog", "none"], lab)
        assert done.returncode == 0, done.stderr
        argv = ["calib", "fit", "Q/run.mcap", "-o", "F/unit.toml"]
    target = lab / planted
    target.parent.mkdir()
    if how == "symlink":
        target.symlink_to(lab / "R" / "metrics.json")
    elif how == "hard link":
        os.link(lab / "R" / "metrics.json", target)
    else:
        os.mkfifo(target)
    result = _cli(argv, lab, timeout=120)
    assert result.returncode == 2 and planted in result.stderr, result.stderr


def test_a_fit_never_replaces_a_calibration(lab: Path) -> None:
    tiny = Path(__file__).parents[1] / "data" / "tiny_quasi_static.toml"
    assert _cli(["run", str(tiny), "--out", "Q", "--catalog", "none"], lab).returncode == 0
    first = _cli(["calib", "fit", "Q/run.mcap", "-o", "unit.toml"], lab)
    assert first.returncode == 0, first.stderr
    before = (lab / "unit.toml").read_bytes()
    again = _cli(["calib", "fit", "Q/run.mcap", "-o", "unit.toml"], lab)
    assert again.returncode == 2, again.stderr
    assert "unit.toml is a calibration ([calibration]), which no output replaces" in again.stderr
    assert (lab / "unit.toml").read_bytes() == before


@pytest.mark.parametrize("argv", [
    ["runs", "list", "--catalog", "runs/catalog.sqlite", "--junit", "runs/catalog.sqlite"],
    ["runs", "show", "1", "--junit", "runs/catalog.sqlite"],
    ["runs", "trend", "overshoot_pct_6nm", "--catalog", "cat.png", "-o", "cat.png"],
    ["runs", "compare", "1", "1", "--catalog", "cat.png", "-o", "cat.png"],
    ["runs", "export", "--catalog", "E/runs.parquet", "--parquet", "E"],
    ["run", "step", "--out", "N", "--catalog", "runs/catalog.sqlite", "--junit", "runs/catalog.sqlite"],
    ["run", "step", "--out", "runs/N", "--junit", "runs/catalog.sqlite"],   # the default catalogue
])
def test_no_output_replaces_the_catalogue_it_reads(lab: Path, argv: list[str]) -> None:
    """The catalogue was no input: a JUnit file, a figure or an export written over it, exit 0."""
    for copy in ("cat.png", "E/runs.parquet"):
        (lab / copy).parent.mkdir(exist_ok=True)
        shutil.copy(lab / "runs" / "catalog.sqlite", lab / copy)
    before = {p: hashlib.sha256((lab / p).read_bytes()).hexdigest()
              for p in ("runs/catalog.sqlite", "cat.png", "E/runs.parquet")}
    result = _cli(argv, lab)
    assert result.returncode == 2 and "also an input" in result.stderr, (argv, result.stderr)
    assert before == {p: hashlib.sha256((lab / p).read_bytes()).hexdigest() for p in before}


@pytest.mark.parametrize("argv", [
    ["tune", "--config", "low", "--controller", "pi", "--no-check", "-o", "unit.toml"],
    ["design", "--k0-max", "0.1", "--write", "unit.toml"],
])
def test_a_calibration_is_never_replaced_by_another_commands_output(lab: Path, argv: list[str]) -> None:
    """`tune -o` or `design --write` onto a fitted unit's file replaced it, its [calibration] gone."""
    calibrated = lab / "unit.toml"
    calibrated.write_text((Path(__file__).parents[2] / "calib" / "rrseans_prototype.toml").read_text()
                          + '\n[calibration]\nmethod = "calib fit"\nunit = "SN-7"\n')
    before = calibrated.read_bytes()
    result = _cli(argv, lab)
    assert result.returncode == 2 and "is a calibration ([calibration])" in result.stderr, result.stderr
    assert calibrated.read_bytes() == before


@pytest.mark.parametrize("command", ["run --junit", "view --save", "recover -o", "tune -o",
                                     "runs show --junit"])
def test_a_loop_of_symbolic_links_as_an_output_is_one_line(lab: Path, command: str) -> None:
    """It was Path.resolve's RuntimeError: exit 4, "a bug"."""
    (lab / "loopA").symlink_to("loopB")
    (lab / "loopB").symlink_to("loopA")
    result = _cli([("loopA" if a == "{T}" else a) for a in WRITERS[command]], lab)
    assert result.returncode == 2 and "loopA is a loop of symbolic links" in result.stderr, result.stderr


def test_view_save_keeps_the_mode_of_the_file_it_replaces(lab: Path) -> None:
    """Rerun writes its own temporary (0644 whatever the file was): a 0600 dashboard became 0644."""
    kept = lab / "private.rrd"
    kept.write_bytes(b"old")
    kept.chmod(0o600)
    (lab / "link.rrd").symlink_to("target.rrd")
    (lab / "target.rrd").write_bytes(b"old")
    (lab / "target.rrd").chmod(0o640)
    for name in ("private.rrd", "link.rrd"):
        result = _cli(["view", "S/run.mcap", "--save", name], lab)
        assert result.returncode == 0, result.stderr
    assert stat.S_IMODE(kept.stat().st_mode) == 0o600 and kept.stat().st_size > 3
    assert (lab / "link.rrd").is_symlink() and stat.S_IMODE((lab / "target.rrd").stat().st_mode) == 0o640


@pytest.mark.parametrize("command", ["tune -o", "design --write", "view --save"])
@pytest.mark.parametrize("kept", ["K.sqlite", "bench.toml"])
def test_a_catalogue_or_a_bench_file_is_never_replaced_by_an_output(lab: Path, command: str,
                                                                    kept: str) -> None:
    """`tune -o K.sqlite` replaced a run catalogue (exit 0), `design --write` a twin's bench file."""
    shutil.copy(lab / "runs" / "catalog.sqlite", lab / "K.sqlite")
    before = (lab / kept).read_bytes()
    result = _cli([(kept if a == "{T}" else a) for a in WRITERS[command]], lab)
    assert result.returncode == 2 and "which no output replaces" in result.stderr, result.stderr
    assert (lab / kept).read_bytes() == before


def test_tune_and_design_write_no_calibration_they_did_not_fit(lab: Path) -> None:
    """Both wrote an empty [calibration] (then their next output onto the same name was refused
    as a calibration), and `design` copied a calibrated base's [calibration] onto another spring."""
    import tomllib

    calibrated = lab / "unit.toml"
    calibrated.write_text((Path(__file__).parents[2] / "calib" / "rrseans_prototype.toml").read_text()
                          + '\n[calibration]\nmethod = "calib fit"\nunit = "SN-7"\n')
    for attempt in range(2):   # the same output twice: a tuned file of a nominal base is no calibration
        tuned = _cli(["tune", "--config", "low", "--controller", "pi", "--no-check", "-o", "tuned.toml"], lab)
        assert tuned.returncode == 0, (attempt, tuned.stderr)
    assert "calibration" not in tomllib.loads((lab / "tuned.toml").read_text())
    designed = _cli(["design", "--config", "unit.toml", "--k0-max", "0.1", "--write", "new.toml"], lab)
    assert designed.returncode == 0, designed.stderr
    assert "calibration" not in tomllib.loads((lab / "new.toml").read_text())
