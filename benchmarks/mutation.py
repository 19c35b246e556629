"""Mutation score of the modules a bench trusts most, each against the smallest test subset that covers it.

    python benchmarks/mutation.py                      # every module, on the work tree as it is
    python benchmarks/mutation.py safety metrics       # some modules
    python benchmarks/mutation.py --rev HEAD           # on a commit (git archive), e.g. for "before"
    python benchmarks/mutation.py safety --survivors   # also list the mutants no test killed
    python benchmarks/mutation.py recording --tests-rev HEAD   # today's code against a commit's tests
    python benchmarks/mutation.py recording --only 'rrsea_bench.log.recorder.xǁRecorderǁ*'   # some functions
    python benchmarks/mutation.py --every --sample 20     # every module of rrsea_bench/ and sim_backend/
    python benchmarks/mutation.py --every --table docs/mutation.md   # write the table of what was measured
    python benchmarks/mutation.py --guards rrsea_bench/log/recovery.py   # the tests that reach a module

The six trusted modules are each measured in full against a chosen test subset. `--every` mutates
every module at once and lets mutmut find, per function, the tests that call it (its stats run, the
suite under two xdist workers but for the slow, PostgreSQL, twin and own-signal tests); it checks a
random sample of each module's mutants (`--sample N`, seeded), since all of them (about 40 000)
would take a day. Its tree and results stay in --state (default /tmp/rrsea-mutation-<commit>): a run
stopped by --timeout-min goes on where it was when started again, and --guards reads the stats.

mutmut (3.x) does the mutating: it mutates a copy (never the work tree), finds which tests reach
each mutated function and forks a warm pytest process per mutant, so a mutant costs a fraction of
a second instead of a fresh interpreter importing numpy, scipy and pandas. The tree is copied to a
scratch folder first, so that concurrent edits of the work tree neither break a run nor get mutated.
Runs at nice 15, one mutant at a time; a module still running after --timeout-min is stopped and
its partial score printed. Needs the `mutation` extra: pip install -e '.[mutation]'.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tarfile
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Target:
    """Files mutated (globs relative to the repo) and the pytest arguments that select their tests."""

    mutate: tuple[str, ...]
    tests: tuple[str, ...]


TARGETS: dict[str, Target] = {
    # test_hw's own limit test keeps the twins' 50 ms watchdogs, which a mutation run at nice 15
    # can trip; test_oracles reaches every limit with patient watchdogs.
    "safety": Target(("rrsea_bench/backend/safety.py",),
                     ("tests/backend/test_oracles.py", "tests/backend/test_safety.py", "-k",
                      "limit or watchdog")),
    "metrics": Target(("rrsea_bench/analysis/metrics.py",),
                      ("tests/analysis/test_metrics.py", "tests/analysis/test_metrics_by_hand.py")),
    "model": Target(("rrsea_bench/model/spring.py",), ("tests/model/test_model.py",)),
    "control": Target(("rrsea_bench/control/cascade.py",),
                      ("tests/control/test_control.py", "tests/backend/test_oracles.py", "-k",
                                                     "not recorder and not test_limit and not watchdog")),
    # The signal tests send SIGINT to the test process, which under mutmut is the tool's own; the
    # killed-run test starts the `rrsea-bench` script, which imports the work tree, not the mutant.
    "recording": Target(("rrsea_bench/log/sink.py", "rrsea_bench/log/writer.py",
                         "rrsea_bench/log/recorder.py"),
                        ("tests/log/test_recording.py", "tests/log/test_writer.py",
                         "tests/log/test_recorder.py", "tests/log/test_recorder_failures.py",
                         "tests/backend/test_oracles.py", "tests/log/test_perf_paths.py",
                         "tests/log/test_run_processes.py", "-k",
                         "not deflection and not limit and not signal and not sigterm and not killed_run")),
    "devices": Target(("rrsea_bench/devices/*",),
                      ("tests/devices/test_device_codecs.py", "tests/devices/test_innfos_parameters.py")),
}

KILLED = {"killed", "timeout", "segfault", "caught by type check"}  # the tests noticed the mutant
UNCOUNTED = {"not checked", "skipped", "check was interrupted by user"}  # never ran to a verdict


def copy_tree(rev: str | None, dest: Path) -> None:
    """The project's files (not its venv, git or caches) at `rev`, or as the work tree has them."""
    if rev is not None:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], check=True,
                                 capture_output=True).stdout
        with tarfile.open(fileobj=BytesIO(archive)) as tar:
            tar.extractall(dest, filter="data")
        return
    ignore = shutil.ignore_patterns(".venv", ".git", "mutants", "__pycache__", "*.egg-info",
                                    ".ruff_cache", ".pytest_cache", "runs", "out")
    shutil.copytree(ROOT, dest, ignore=ignore, dirs_exist_ok=True)


def old_tests(rev: str, tree: Path, target: Target) -> None:
    """The target's test files as they were at `rev`: the score of the code as it is now against
    the tests it had then. A test file `rev` does not have (someone's new work) stays as it is;
    so does every one for a `rev` from before tests/ was split into folders (their paths changed)."""
    for name in target.tests:
        if name.startswith("tests/"):
            shown = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{name}"], capture_output=True)
            if shown.returncode == 0:
                (tree / name).write_bytes(shown.stdout)


def nest_data_packages(tree: Path) -> None:
    """rrsea_bench.protocols and .calib live outside rrsea_bench/ (pyproject's package-dir); the
    editable install would find them in the work tree, so the copy carries them inside its package."""
    for name in ("protocols", "calib"):
        shutil.copytree(tree / name, tree / "rrsea_bench" / name, dirs_exist_ok=True)


# A mutant that makes a test wait forever (a timeout turned into None, a poll that never ends) is
# otherwise stopped only by mutmut's own limit, 15x the estimated time of all the function's tests:
# minutes per mutant for the Recorder. No test of the six modules' subsets takes a tenth of
# HANG_S, even at nice 15. The guard's exit ends the process it runs in: a test longer than it
# on unmutated code is counted a kill, or takes an xdist worker down with it ("node down").
HANG_S = 60


def hang_guard(seconds: int = HANG_S) -> str:
    """A pytest plugin: a test still running after `seconds` (or $RRSEA_MUTATION_HANG_S; 0: no
    guard) is a hang; exit at once (killed)."""
    return f'''"""Mutation runs: a test still running after {seconds} s (or $RRSEA_MUTATION_HANG_S; 0:
no guard) is a hang; exit at once (killed)."""
import faulthandler
import os
import sys

import pytest


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    seconds = float(os.environ.get("RRSEA_MUTATION_HANG_S", {seconds}))
    if seconds > 0:
        faulthandler.dump_traceback_later(seconds, exit=True, file=sys.__stderr__)  # (sys.stderr: captured)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()
'''


def write_config(tree: Path, target: Target) -> None:
    """mutmut reads [tool.mutmut] from pyproject.toml first, else [mutmut] from setup.cfg."""
    tests = [t for t in target.tests if t.startswith("-") or not t.startswith("tests/")
             or (tree / t).exists()]  # a test file a commit does not have yet is left out
    (tree / "mutmut_hang_guard.py").write_text(hang_guard())   # copied beside the mutants, importable
    lines = ["[mutmut]", "source_paths = rrsea_bench", "only_mutate =",
             *(f"    {m}" for m in target.mutate),
             "also_copy =", "    sim_backend", "    mutmut_hang_guard.py",
             "pytest_add_cli_args_test_selection =", *(f"    {t}" for t in tests),
             "pytest_add_cli_args =", "    -p", "    no:cacheprovider", "    -p", "    mutmut_hang_guard", ""]
    (tree / "setup.cfg").write_text("\n".join(lines))


def mutmut(tree: Path, *args: str, timeout_s: float | None = None) -> tuple[str, bool]:
    """Run mutmut in `tree` (its own process group, so a timeout stops all its forks): (output, finished)."""
    exe = Path(sys.executable).with_name("mutmut")
    with tempfile.TemporaryFile("w+") as out:
        # Nice 15, not 15 more: started under `nice -n 15` it would otherwise run at 19, behind
        # every nice-10 job of a shared machine (a run this stop crawled at a mutant a minute).
        proc = subprocess.Popen([str(exe), *args], cwd=tree, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True, preexec_fn=lambda: os.nice(max(0, 15 - os.nice(0))))
        try:
            proc.wait(timeout=timeout_s)
            finished = True
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            finished = False
        out.seek(0)
        return out.read(), finished


def score(name: str, rev: str | None, timeout_min: float, survivors: bool,
          tests_rev: str | None = None, only: tuple[str, ...] = ()) -> Counter[str]:
    target = TARGETS[name]
    with tempfile.TemporaryDirectory(prefix=f"mutation-{name}-") as scratch:
        tree = Path(scratch)
        copy_tree(rev, tree)
        if tests_rev is not None:
            old_tests(tests_rev, tree, target)
        nest_data_packages(tree)
        write_config(tree, target)
        t0 = time.monotonic()
        run_output, finished = mutmut(tree, "run", "--max-children", "1", *only, timeout_s=60 * timeout_min)
        elapsed = time.monotonic() - t0
        listing, _ = mutmut(tree, "results", "--all", "true")
        statuses: dict[str, str] = {}
        for line in listing.splitlines():
            key, sep, status = line.strip().rpartition(": ")
            if sep and "__mutmut_" in key:
                statuses[key] = status
        counts = Counter(statuses.values())
        checked = sum(n for s, n in counts.items() if s not in UNCOUNTED)
        if not checked:   # e.g. a test failed on the unmutated code: mutmut says which
            print(f"{name}: no mutant checked\n{run_output[-3000:]}", file=sys.stderr)
            return counts
        killed = sum(n for s, n in counts.items() if s in KILLED)
        pct = 100.0 * killed / checked if checked else float("nan")
        state = "" if finished else f" (stopped after {timeout_min:g} min: partial)"
        state += f" (only {', '.join(only)})" if only else ""
        detail = ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
        print(f"{name:10s} {pct:5.1f} % killed  ({killed}/{checked}; {detail}) in {elapsed:.0f} s{state}",
              flush=True)
        if survivors:
            for key, status in sorted(statuses.items()):
                if status not in KILLED | UNCOUNTED:
                    shown, _ = mutmut(tree, "show", key)
                    diff = [ln for ln in shown.splitlines() if ln.startswith(("+", "-"))
                            and not ln.startswith(("+++", "---"))]
                    print(f"  {status}: {key}\n" + "".join(f"      {ln}\n" for ln in diff), end="")
        return counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("modules", nargs="*", help=f"of {', '.join(TARGETS)} (default: all)")
    parser.add_argument("--rev", help="a git revision to measure instead of the work tree")
    parser.add_argument("--tests-rev", help="the modules' test files from this git revision (a 'before')")
    parser.add_argument("--only", action="append", default=[],
                        help="mutant names to run (mutmut globs, e.g. "
                             "'rrsea_bench.backend.safety.x*'); repeatable")
    parser.add_argument("--timeout-min", type=float, default=15.0, help="per module (default 15)")
    parser.add_argument("--survivors", action="store_true", help="list the mutants that survived")
    every = parser.add_argument_group("every module (--every)")
    every.add_argument("--every", action="store_true", help="every module of rrsea_bench/ and sim_backend/")
    every.add_argument("--sample", type=int, default=20, help="mutants checked per module (default 20)")
    every.add_argument("--seed", type=int, default=0, help="of the sample (default 0)")
    every.add_argument("--state", type=Path, help="tree and results (default /tmp/rrsea-mutation-<commit>)")
    every.add_argument("--table", type=Path, help="write the scores measured so far to this markdown file")
    every.add_argument("--map", action="store_true", help="write benchmarks/test_map.json from the stats")
    every.add_argument("--guards", metavar="MODULE", help="print the tests that call MODULE's functions")
    args = parser.parse_args()
    if args.sample < 1 or args.timeout_min <= 0:
        parser.error("--sample is at least 1 and --timeout-min above 0")
    if args.guards:   # needs neither mutmut nor a state folder: the committed map
        from mutation_every import guards
        print("\n".join(guards(args.guards)))
        return
    if shutil.which("mutmut", path=str(Path(sys.executable).parent)) is None:
        sys.exit("mutation: mutmut is not installed here (pip install -e '.[mutation]')")
    unknown = sorted(set(args.modules) - set(TARGETS))
    if unknown:
        sys.exit(f"mutation: unknown module {', '.join(unknown)} (one of {', '.join(TARGETS)})")
    if args.every or args.table or args.map:
        import mutation_every as whole
        state = args.state or whole.state_dir(args.rev)
        if args.every:
            whole.run(state, args.rev, args.sample, args.seed, args.timeout_min)
        if args.map:
            print(f"wrote {whole.write_map(state)}")
        if args.table:
            whole.write_table(state, args.table, args.sample, args.seed)
        return
    for name in args.modules or TARGETS:
        score(name, args.rev, args.timeout_min, args.survivors, args.tests_rev, tuple(args.only))


if __name__ == "__main__":
    main()
