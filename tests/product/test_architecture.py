"""The package's shape: no import circle, layers that follow the pipeline, a core that knows no
concrete backend. Read from the source (every import statement, also those inside functions and
under TYPE_CHECKING), so a lazy import cannot hide a circle."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("rrsea_bench", "sim_backend")

# Low to high: a package imports from its own layer and those below, never from above.
LAYERS: tuple[frozenset[str], ...] = tuple(frozenset(layer) for layer in (
    {"rrsea_bench", "errors", "inputs", "devices"},   # the standard library only (and the codecs' numpy)
    {"config"},                                      # strict TOML
    {"types", "log", "model", "measurements"},       # what every stage passes on, logs, the actuator
    {"protocol", "backend", "analysis"},             # the reference, the bench, the metrics
    {"control", "viz"},                              # the loop that joins them, the dashboards
    {"runner", "result", "report"},                  # one run, end to end, and what it leaves
    {"calibration", "design", "sweep", "records"},   # what is made of runs
    {"hw", "cli", "api", "sim_backend", "__main__"}, # the plug-ins, the command line, the Python API
))


def modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            found[name] = path
    return found


def imports(path: Path, known: dict[str, Path]) -> set[str]:
    """The project's modules `path` imports anywhere in it."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in known}
    return {m for m in out if m in known}


def graph() -> dict[str, set[str]]:
    known = modules()
    return {name: imports(path, known) - {name} for name, path in known.items()}


def layer_of(module: str) -> str:
    """rrsea_bench.log.writer → log; rrsea_bench.runner → runner; sim_backend.* → sim_backend."""
    parts = module.split(".")
    if parts[0] == "sim_backend":
        return "sim_backend"
    return parts[1] if len(parts) > 1 else "rrsea_bench"


def test_no_module_is_in_an_import_circle() -> None:
    edges = graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in edges:
        if v not in index:
            visit(v)
    assert circles == []


def test_each_package_imports_only_its_own_layer_and_those_below() -> None:
    rank = {name: i for i, layer in enumerate(LAYERS) for name in layer}
    edges = graph()
    unplaced = sorted({layer_of(m) for m in edges} - set(rank))
    assert unplaced == [], "a package without a layer: add it to LAYERS"
    upward = sorted(f"{a} → {b}" for a, deps in edges.items() for b in deps
                    if rank[layer_of(b)] > rank[layer_of(a)])
    assert upward == []


def test_the_core_imports_neither_the_simulator_nor_the_hardware_backend() -> None:
    """Backends plug in by name (entry points); the CLI's bench commands are the hardware's own."""
    edges = graph()
    core = [m for m in edges if m.startswith("rrsea_bench") and layer_of(m) not in ("hw", "cli")]
    assert sorted(f"{m} → {d}" for m in core for d in edges[m]
                  if d.startswith(("sim_backend", "rrsea_bench.hw"))) == []


def backend_name_tests(source: str) -> list[str]:
    """Comparisons of a value with a shipped backend's name (`backend != "sim"`, `in ("sim",)`)."""
    names = {"sim", "hw"}
    found = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Compare):
            continue
        operands = [node.left, *node.comparators]
        operands += [e for c in node.comparators if isinstance(c, ast.Tuple | ast.List | ast.Set)
                     for e in c.elts]
        if any(isinstance(c, ast.Constant) and c.value in names for c in operands):
            found.append(f"line {node.lineno}: {ast.unparse(node)}")
    return found


def test_the_core_asks_a_backend_its_capabilities_never_its_name() -> None:
    """What a backend can do (real time: one run at a time, on its own spring) is the plug-in's
    to say; a core that tested `backend != "sim"` shut out every other simulator."""
    core = {name: path for name, path in modules().items()
            if name.startswith("rrsea_bench") and layer_of(name) != "hw"}
    found = [f"{path.relative_to(ROOT)} {hit}" for path in core.values()
             for hit in backend_name_tests(path.read_text())]
    assert found == []
    assert backend_name_tests("if backend != 'sim' or kind in ('hw', 'x'):\n    pass\n") == [
        "line 1: backend != 'sim'", "line 1: kind in ('hw', 'x')"]


def test_the_check_sees_a_lazy_import_and_one_under_type_checking(tmp_path: Path) -> None:
    """The reader of imports is itself tested: a circle hidden in a function or TYPE_CHECKING
    block counts (the old hal ↔ safety and dashboard ↔ live circles were of those kinds)."""
    known = {"rrsea_bench.a": tmp_path / "a.py", "rrsea_bench.b": tmp_path / "b.py"}
    known["rrsea_bench.a"].write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                                      "    from rrsea_bench.b import X\n")
    known["rrsea_bench.b"].write_text("def f():\n    import rrsea_bench.a\n")
    assert imports(known["rrsea_bench.a"], known) == {"rrsea_bench.b"}
    assert imports(known["rrsea_bench.b"], known) == {"rrsea_bench.a"}


MAX_LINES = 500


def test_no_module_is_over_500_lines() -> None:
    """A module past 500 lines holds more than one concern: split it into modules named for what
    each holds (physical lines counted, as `wc -l` counts them)."""
    long = [f"{path.relative_to(ROOT)}: {count} lines" for path in sorted(modules().values())
            if (count := len(path.read_bytes().splitlines())) > MAX_LINES]
    assert long == [], f"over {MAX_LINES} lines: " + "; ".join(long)


def test_the_markers_select_what_the_readme_says() -> None:
    """`pytest -m "not twin and not slow"` (README): the twins' tests left out, the others kept,
    test by test: test_hw.py's codec and bench-file tests stay, its runs on the twins go."""
    import subprocess
    import sys

    chosen = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-n", "0", "-p",
                             "no:cacheprovider", "-m", "not twin and not slow",
                             "tests/hw/test_hw.py", "tests/model/test_model.py", "tests/sweep/test_suite.py"],
                            capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert chosen.returncode == 0, chosen.stdout + chosen.stderr
    ids = [line for line in chosen.stdout.splitlines() if "::" in line]
    assert {i.split("::")[0] for i in ids} == {"tests/hw/test_hw.py", "tests/model/test_model.py"}, ids
    hw = {i.split("::")[1].split("[")[0] for i in ids if i.startswith("tests/hw/")}
    assert "test_a_garbled_slcan_line_costs_one_frame_not_the_run" in hw, hw
    assert not hw & {"test_impedance_mode_over_the_hardware_path_renders_what_it_does_on_the_simulator",
                     "test_quasi_static_over_slcan_against_a_twin_process_matches_the_simulator",
                     "test_a_stop_signal_ramps_the_current_to_zero_then_powers_the_drive_off"}, hw


def test_the_code_says_its_reasons_not_issue_numbers() -> None:
    """A reader of the package cannot look an issue number up: a comment says the reason."""
    import re

    cited = [f"{path.relative_to(ROOT)}:{n}" for path in modules().values()
             for n, line in enumerate(path.read_text().splitlines(), 1)
             if re.search(r"\bissue #?\d+", line, re.IGNORECASE)]
    assert cited == []
