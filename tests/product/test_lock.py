"""The lock (requirements-test.txt) is what CI and the README's test command install: it must
pin, with hashes, every package pyproject.toml asks for, at a version its range admits, and the
README and .ci/run must install it (a stale lock is found here, not by a red CI on a new day)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[2]
LOCK = ROOT / "requirements-test.txt"


def _locked() -> dict[str, list[tuple[str, str, list[str]]]]:
    """name → (version, marker, hashes) per pinned entry (a name may be pinned once per marker)."""
    text = LOCK.read_text().replace("\\\n", " ")
    out: dict[str, list[tuple[str, str, list[str]]]] = {}
    for line in text.splitlines():
        m = re.match(r"^([A-Za-z0-9_.\-]+)==(\S+)\s*(?:;\s*([^-]*?))?\s*(--hash.*)?$", line.strip())
        if m:
            hashes = re.findall(r"--hash=sha256:([0-9a-f]{64})", m.group(4) or "")
            out.setdefault(canonicalize_name(m.group(1)), []).append((m.group(2), m.group(3) or "", hashes))
    return out


def _asked() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    asked = [Requirement(r) for r in project["dependencies"]]
    extras = project["optional-dependencies"]
    for r in map(Requirement, extras["test"]):
        if canonicalize_name(r.name) == "rrsea-bench":   # rrsea-bench[lab]: its extras' packages
            asked += [Requirement(x) for extra in r.extras for x in extras[extra]]
        else:
            asked.append(r)
    build = tomllib.loads((ROOT / "pyproject.toml").read_text())["build-system"]["requires"]
    return asked + [Requirement(r) for r in build]


def test_the_lock_pins_every_package_the_project_and_its_tests_ask_for_within_their_ranges() -> None:
    locked = _locked()
    assert len(locked) > 50, f"{LOCK}: too few pins ({len(locked)}): not a lock of the whole tree"
    env = default_environment()
    for requirement in _asked():
        name = canonicalize_name(requirement.name)
        assert name in locked, f"{LOCK} does not pin {name}: run .ci/lock"
        for version, marker, hashes in locked[name]:
            assert hashes, f"{LOCK}: {name}=={version} has no hash"
            if not marker or requirement.marker is None or requirement.marker.evaluate(env):
                assert requirement.specifier.contains(version, prereleases=True), (
                    f"{LOCK} pins {name}=={version}, outside pyproject.toml's {requirement}: run .ci/lock")


def test_the_readme_test_command_and_ci_install_the_lock_with_its_hashes() -> None:
    readme = (ROOT / "README.md").read_text()
    command = readme.split("<!-- test-command -->", 1)[1].split("```")[1]
    assert "pip install --require-hashes -r requirements-test.txt" in command
    assert "--no-deps" in command and "pytest" in command   # nothing resolved afresh beside the lock
    assert "test-command" in (ROOT / ".ci" / "run").read_text()   # .ci/run runs exactly that command


def test_pytest_runs_the_suite_on_two_workers_keeping_the_run_all_group_on_one() -> None:
    # README: "pytest runs the suite on two worker processes (pytest-xdist, set in pyproject.toml)".
    addopts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]["addopts"]
    assert re.search(r"(^|\s)-n 2(\s|$)", addopts) and "--dist loadgroup" in addopts, addopts
    # The modules sharing the one `run all` of conftest's suite_run share a worker, or it runs twice.
    uses = re.compile(r"def \w+\([^)]*\bsuite_run\b", re.S)
    users = [p for p in (ROOT / "tests").rglob("test_*.py") if uses.search(p.read_text())]
    assert users, "no test uses the suite_run fixture"
    for path in users:
        assert re.search(r'^pytestmark = pytest\.mark\.xdist_group\("run_all"\)$',
                         path.read_text(), re.M), path.relative_to(ROOT)


def test_python3_in_this_folder_is_the_distributions_where_pyenv_manages_it() -> None:
    """README: `.python-version` says `system`, so pyenv's `python3` here is the distribution's
    CPython (PGO and LTO: the simulator 1.4-1.5× as fast as on pyenv's own build)."""
    assert (ROOT / ".python-version").read_text().split() == ["system"]
    if shutil.which("pyenv") is None:
        pytest.skip("no pyenv here: python3 is whatever the machine has")
    # As the README's commands meet it: before any virtual environment is active (a venv's own
    # python3 is what pyenv calls `system` while it is), and no PYENV_VERSION outranking the file.
    venv_bin = str(Path(sys.prefix) / "bin")
    env = {k: v for k, v in os.environ.items() if k not in ("PYENV_VERSION", "VIRTUAL_ENV")}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if p != venv_bin)
    found = subprocess.run(["pyenv", "which", "python3"], cwd=ROOT, env=env, capture_output=True, text=True)
    root = subprocess.run(["pyenv", "root"], env=env, capture_output=True, text=True).stdout.strip()
    assert found.returncode == 0 and root, found.stderr
    python3 = Path(found.stdout.strip()).resolve()
    assert not python3.is_relative_to(Path(root).resolve()), f"{python3}: pyenv's own build, not the system's"
