"""Mutation testing over every module of rrsea_bench/ and sim_backend/ (benchmarks/mutation.py --every).

One mutmut tree holds every module's mutants; mutmut's stats run records, for each function, the
tests that call it, and each mutant is then checked against those tests only. Checking all of them
(about 40 000) would take a day on two cores, so a seeded random sample of each module's mutants is
checked, and each score is given with its 95 % interval (Wilson's): a score of 18 out of 20 is "90 %,
between 70 and 97", not "90 %". The tree and mutmut's results stay in the state folder, so a run
stopped by its time limit goes on where it was when started again.
"""

from __future__ import annotations

import json
import math
import os
import random
import re
import subprocess
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

from mutation import KILLED, ROOT, UNCOUNTED, copy_tree, hang_guard, mutmut, nest_data_packages

# A test that fails in the stats run (a twin's watchdog, a subprocess under the trampolines) is
# written to FAILED_FILE and left out of every later run: mutmut would otherwise stop at it, and a
# test that fails on the clean code would "kill" every mutant it runs against.
FAILED_FILE = "mutmut_left_out.txt"
POOL_PLUGIN = f'''"""Mutation runs over the pool: the tests the stats run saw fail are left out."""
import os
from pathlib import Path

import pytest

LEFT_OUT = Path(__file__).with_name("{FAILED_FILE}")


def _left_out():
    return set(LEFT_OUT.read_text().split("\\n")) - {{""}} if LEFT_OUT.exists() else set()


def pytest_collection_modifyitems(config, items):
    gone = _left_out()
    dropped = [item for item in items if item.nodeid in gone]
    if dropped:
        items[:] = [item for item in items if item.nodeid not in gone]
        config.hook.pytest_deselected(items=dropped)


def pytest_runtest_logreport(report):
    if os.environ.get("MUTANT_UNDER_TEST") == "stats" and report.failed and not hasattr(report, "wasxfail"):
        with LEFT_OUT.open("a") as f:
            f.write(report.nodeid + "\\n")


@pytest.hookimpl(trylast=True)
def pytest_sessionfinish(session, exitstatus):
    if os.environ.get("MUTANT_UNDER_TEST") == "stats" and exitstatus == 1:
        session.exitstatus = 0
'''

# Tests left out, and why: `slow` runs `run all`, sweeps and the README (minutes each, and their
# work is in the fast tests' functions too); `postgres` needs a server a mutation run does not
# start; `twin` runs the 1 kHz loop against the device twins in real time, which the stats run's
# recording of every call slows past what a loop and its watchdogs bear (a run aborts for a
# velocity limit, a start-up check reads a moved handle); `processes` starts the installed
# command or the writer, whose calls the stats run does not see (both marked per test by what
# it runs: tests/helpers/markers.py; with them in, both xdist workers of the stats run died
# ("node down: not properly terminated") after 23 min, likely the hang guard's exit, which the
# stats run no longer arms); the signal tests send a signal to their own process, which in the
# stats run is mutmut's; the check that pytest runs on two workers reads the addopts this tree
# changes. What the pool leaves untested shows as "no
# tests" in the table.
TEST_POOL = ("tests", "-m", "not slow and not postgres and not twin and not processes",
             "-k", "not signal and not sigterm and not sigint and not killed_run and not on_two_workers")
# The files tests read beside the packages (protocols, parameter files, the README's commands).
DATA = ("protocols", "calib", "examples", "plans", "docs", "benchmarks", "README.md",
        "requirements-test.txt", ".ci")
MAP_FILE = ROOT / "benchmarks" / "test_map.json"
POOL_HANG_S = 900
SEED_MUTANTS = "rrsea_bench.errors.x*"   # a few mutants, checked with the first run's stats


def state_dir(rev: str | None) -> Path:
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", rev or "HEAD"],
                            check=True, capture_output=True, text=True).stdout.strip()
    return Path("/tmp") / f"rrsea-mutation-{commit}{'' if rev else '-worktree'}"


def prepare(state: Path, rev: str | None) -> Path:
    """The tree mutmut works in, made once per state folder."""
    tree = state / "tree"
    if (tree / "setup.cfg").exists():
        return tree
    tree.mkdir(parents=True)
    copy_tree(rev, tree)
    nest_data_packages(tree)
    # The per-mutant runs are single processes (a fork of mutmut's warm one); only the stats and
    # clean runs take the two xdist workers.
    pyproject = tree / "pyproject.toml"
    pyproject.write_text(pyproject.read_text().replace('addopts = "-q -n 2 ', 'addopts = "-q '))
    (tree / "mutmut_hang_guard.py").write_text(hang_guard())
    (tree / "mutmut_pool.py").write_text(POOL_PLUGIN)
    lines = ["[mutmut]", "source_paths =", "    rrsea_bench", "    sim_backend",
             "also_copy =", "    mutmut_hang_guard.py", "    mutmut_pool.py", *(f"    {d}" for d in DATA),
             "pytest_add_cli_args_test_selection =", *(f"    {t}" for t in TEST_POOL),
             "pytest_add_cli_args_stats_run =", "    -n", "    2", "    --maxfail=1000000",
             "pytest_add_cli_args_clean_run =", "    -n", "    2",
             "pytest_add_cli_args =", "    -p", "    no:cacheprovider", "    -p", "    mutmut_hang_guard",
             "    -p", "    mutmut_pool", ""]
    (tree / "setup.cfg").write_text("\n".join(lines))
    return tree


def mutants_by_module(tree: Path) -> dict[str, dict[str, int | None]]:
    """Each module's mutants and their exit codes (None: not checked), from mutmut's meta files."""
    found: dict[str, dict[str, int | None]] = {}
    root = tree / "mutants"
    for meta in sorted(root.glob("**/*.py.meta")):
        module = meta.relative_to(root).as_posix()[: -len(".meta")]
        found[module] = json.loads(meta.read_text())["exit_code_by_key"]
    return found


def sample(codes: dict[str, int | None], n: int, seed: int) -> list[str]:
    """The same n names of a module for the same seed and the same mutants."""
    names = sorted(codes)
    random.Random(f"{seed}:{names[0] if names else ''}").shuffle(names)
    return names[:n]


def run(state: Path, rev: str | None, n: int, seed: int, timeout_min: float) -> None:
    """Generate (once), collect the stats (once), then check the sample's unchecked mutants."""
    tree = prepare(state, rev)
    env_path = str(tree / "mutants")  # a test's subprocess imports the mutants too, not the work tree
    os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [env_path, os.environ.get("PYTHONPATH")]))
    t0 = time.monotonic()
    if not (tree / "mutants" / "mutmut-stats.json").exists():
        # The stats run records every call of every function: the longest simulated tests take
        # many times the ~100 s they take plainly, and nothing is mutated yet, so nothing hangs:
        # no guard (its exit took whole xdist workers down). Its own bound is the timeout.
        os.environ["RRSEA_MUTATION_HANG_S"] = "0"
        out, _ = mutmut(tree, "run", "--max-children", "1", SEED_MUTANTS, timeout_s=60 * timeout_min)
        if not (tree / "mutants" / "mutmut-stats.json").exists():
            sys.exit(f"mutation: the stats run did not finish\n{out[-3000:]}")
        print(f"generated and collected stats in {time.monotonic() - t0:.0f} s", flush=True)
    # The pool's longest tests (the blind-unit fits) take ~100 s plainly on a 2 GHz machine: a
    # guard near that would count their every mutant killed.
    os.environ["RRSEA_MUTATION_HANG_S"] = str(POOL_HANG_S)
    from mutmut.stats import status_by_exit_code
    todo = [name for codes in mutants_by_module(tree).values() for name in sample(codes, n, seed)
            if status_by_exit_code[codes[name]] == "not checked"]
    left_s = 60 * timeout_min - (time.monotonic() - t0)
    if todo and left_s > 60:
        print(f"checking {len(todo)} mutants", flush=True)
        out, finished = mutmut(tree, "run", "--max-children", "1", *todo, timeout_s=left_s)
        if not finished:
            print(f"stopped after {timeout_min:g} min: run again to go on", flush=True)
        elif "mutations/second" not in out:   # it stopped before checking: say why
            sys.exit(f"mutation: mutmut stopped\n{out[-3000:]}")
    (state / "last-run.json").write_text(json.dumps({"sample": n, "seed": seed, "rev": rev}))


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95 % score interval of k kills out of n checked mutants."""
    if n == 0:
        return math.nan, math.nan
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def table(state: Path, n: int, seed: int) -> tuple[str, list[tuple[str, str, str]]]:
    """The markdown table of every module's sampled score, and the survivors (module, mutant, status)."""
    from mutmut.stats import status_by_exit_code
    rows, survivors = [], []
    total_w = total_k = 0.0
    all_mutants = 0
    for module, codes in mutants_by_module(state / "tree").items():
        if not codes:
            continue
        drawn = {m: status_by_exit_code[codes[m]] for m in sample(codes, n, seed)}
        statuses = Counter(drawn.values())
        checked = sum(c for s, c in statuses.items() if s not in UNCOUNTED)
        killed = sum(c for s, c in statuses.items() if s in KILLED)
        survivors += [(module, m, status) for m, status in drawn.items()
                      if status in ("survived", "no tests", "suspicious")]
        lo, hi = wilson(killed, checked)
        score = f"{100 * killed / checked:.0f} %" if checked else "—"
        span = f"{100 * lo:.0f}–{100 * hi:.0f} %" if checked else "—"
        reached = checked - statuses["no tests"]
        where = f"{100 * killed / reached:.0f} %" if reached else "—"
        rows.append(f"| `{module}` | {len(codes)} | {checked} | {killed} | {statuses['survived']} | "
                    f"{statuses['no tests']} | {statuses['timeout']} | {score} | {span} | {where} |")
        if checked:
            total_w += len(codes)
            total_k += len(codes) * killed / checked
            all_mutants += len(codes)
    head = ["| module | mutants | checked | killed | survived | no tests | timeout | score | 95 % interval "
            "| where a pool test reaches |", "|---|---:|---:|---:|---:|---:|---:|---:|---|---:|"]
    overall = (f"\nEvery checked module together, each weighted by its mutants: "
               f"**{100 * total_k / total_w:.1f} %** of {all_mutants} mutants.\n") if total_w else ""
    return "\n".join(head + rows) + "\n" + overall, survivors


# In one process in the tree (mutmut reads its config from the working folder): `mutmut show`
# per survivor would start an interpreter each, minutes for a few hundred.
_DIFFS = """
import json, sys
from mutmut.mutation.diff_apply import get_diff_for_mutant
out = {}
for module, name in json.load(sys.stdin):
    lines = [ln[1:].strip() for ln in get_diff_for_mutant(name, path=module).splitlines()
             if ln.startswith(("+", "-")) and not ln.startswith(("+++", "---"))]
    out[name] = " → ".join(f"`{ln}`" for ln in lines[:2])
json.dump(out, sys.stdout)
"""


def diffs_of(tree: Path, mutants: list[tuple[str, str]]) -> dict[str, str]:
    """Each mutant's changed line, before → after."""
    done = subprocess.run([sys.executable, "-c", _DIFFS], cwd=tree, input=json.dumps(mutants),
                          capture_output=True, text=True, check=True)
    return dict(json.loads(done.stdout))


def write_map(state: Path) -> Path:
    """benchmarks/test_map.json: for each module, the tests that call its functions, fastest first."""
    stats = json.loads((state / "tree" / "mutants" / "mutmut-stats.json").read_text())
    duration = stats.get("duration_by_test", {})
    by_module: dict[str, set[str]] = defaultdict(set)
    for function, tests in stats["tests_by_mangled_function_name"].items():
        dotted = re.split(r"\.x[_ǁ]", function, maxsplit=1)[0]
        by_module[dotted.replace(".", "/") + ".py"].update(tests)
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                            capture_output=True, text=True).stdout.strip()
    doc = {"made_at_commit": commit,
           "how": "python benchmarks/mutation.py --every --map (mutmut's stats run over the test pool)",
           "test_pool": " ".join(TEST_POOL),
           "modules": {m: sorted(t, key=lambda x: (duration.get(x, 0.0), x))
                       for m, t in sorted(by_module.items())}}
    MAP_FILE.write_text(json.dumps(doc, indent=1, ensure_ascii=False) + "\n")
    return MAP_FILE


def guards(module: str) -> list[str]:
    """The tests that call the module's functions, fastest first, from benchmarks/test_map.json;
    a test the map names that is no longer in its file is left out, and said so on stderr.

    Raises SystemExit naming the module when the map does not know it."""
    path = Path(module).resolve()
    if path.is_relative_to(ROOT):
        module = path.relative_to(ROOT).as_posix()
    known = json.loads(MAP_FILE.read_text())["modules"]
    if module not in known:
        sys.exit(f"mutation: {module}: no test of the map calls it (see {MAP_FILE.relative_to(ROOT)})")
    sources: dict[str, str] = {}
    kept = []
    for test in known[module]:
        file, _, name = test.partition("::")
        if file not in sources:
            sources[file] = (ROOT / file).read_text() if (ROOT / file).is_file() else ""
        if re.search(rf"def {re.escape(name.split('[')[0].split('::')[-1])}\(", sources[file]):
            kept.append(test)
    if len(kept) < len(known[module]):
        print(f"mutation: {len(known[module]) - len(kept)} test(s) of the map are gone; make it again "
              "(python benchmarks/mutation.py --every --map)", file=sys.stderr)
    return kept


BEGIN, END = "<!-- scores: made by benchmarks/mutation.py --table -->", "<!-- /scores -->"


def write_table(state: Path, page: Path, n: int, seed: int) -> None:
    """Put the scores (and the sample's survivors) between the page's markers; the rest of the page,
    the reading of the survivors, is written by hand and kept."""
    scores, survivors = table(state, n, seed)
    diffs = diffs_of(state / "tree", [(m, name) for m, name, _ in survivors])
    # The reached ones first: those are the survivors a test could have killed.
    ordered = sorted(survivors, key=lambda x: (x[2] == "no tests", x[0], x[1]))
    listed = "\n".join(f"- {status}: `{m}` `{name.rsplit('.', 1)[-1]}`: {diffs[name]}"
                       for m, name, status in ordered)
    block = (f"{BEGIN}\n\nSample of {n} mutants per module, seed {seed}, tree {state.name}.\n\n{scores}\n"
             f"<details><summary>The sample's {len(survivors)} survivors</summary>\n\n{listed}\n\n"
             f"</details>\n\n{END}")
    if page.is_dir():
        sys.exit(f"mutation: --table {page}: a folder, not a page")
    text = page.read_text() if page.exists() else f"# Mutation scores\n\n{BEGIN}\n{END}\n"
    if BEGIN not in text or END not in text:
        sys.exit(f"mutation: {page}: has no {BEGIN} … {END} markers to write between")
    head, rest = text.split(BEGIN, 1)
    page.write_text(head + block + rest.split(END, 1)[1])
    print(f"wrote {page}")
