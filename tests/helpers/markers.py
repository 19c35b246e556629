"""What a test needs beyond its process, read from the code it runs: its body, the fixtures it
uses and the helpers they call, followed through its module, the conftest files and the test
modules it imports from, until one names a word of the marker's: `subprocess` or `forked_cli`
(`processes`), a device twin (`twin`). A module with one such test is not marked whole: the rest
of its tests stay in `pytest -m "not processes"` and `-m "not twin"`."""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

PROCESS_WORDS = frozenset({"subprocess", "forked_cli"})
# The twins (slcan over a pty, UDP, a virtual bus, in real time) and the helpers that start them.
TWIN_WORDS = frozenset({"Twin", "TwinPlant", "start_until_bench_file", "run_until_judged"})
TESTS = Path(__file__).resolve().parents[1]
REPO = TESTS.parent

Key = tuple[Path, str]   # a top-level name in a test file: (file, name)


class _Module:
    """A file's top-level definitions: what each names, and where each imported name lives."""

    def __init__(self, path: Path) -> None:
        self.path = path
        tree = ast.parse(path.read_text())
        self.names: dict[str, set[str]] = {}     # definition -> the names it refers to
        self.imported: dict[str, Key] = {}        # name -> where it is defined
        self.modules: dict[str, Path] = {}        # name -> a test file imported as a module
        for node in tree.body:
            if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "tests":
                self._import(node)
            for name in _defined(node):
                self.names.setdefault(name, set()).update(_referred(node))

    def _import(self, node: ast.ImportFrom) -> None:
        base = REPO.joinpath(*(node.module or "").split("."))
        for alias in node.names:
            local = alias.asname or alias.name
            if base.with_suffix(".py").is_file():
                self.imported[local] = (base.with_suffix(".py"), alias.name)
            elif (base / f"{alias.name}.py").is_file():
                self.modules[local] = base / f"{alias.name}.py"

    def resolve(self, name: str, attribute: str | None = None) -> Key | None:
        if name in self.names:
            return self.path, name
        if name in self.imported:
            return self.imported[name]
        if name in self.modules and attribute:
            return self.modules[name], attribute
        return None


def _defined(node: ast.stmt) -> list[str]:
    if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
        return [node.name]
    if isinstance(node, ast.Assign):
        return [t.id for t in node.targets if isinstance(t, ast.Name)]
    if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
        return [node.target.id]
    return []


def _referred(node: ast.AST) -> set[str]:
    """The bare names code refers to, and its `module.attribute` pairs (as "module.attribute"),
    but for those in type annotations: a `subprocess.CompletedProcess` return type runs nothing."""
    found: set[str] = set()
    todo = [node]
    while todo:
        sub = todo.pop()
        if isinstance(sub, ast.Name):
            found.add(sub.id)
        elif isinstance(sub, ast.Attribute) and isinstance(sub.value, ast.Name):
            found.add(f"{sub.value.id}.{sub.attr}")
        todo.extend(child for field, child in _children(sub) if field not in ("annotation", "returns"))
    return found


def _children(node: ast.AST) -> list[tuple[str, ast.AST]]:
    out: list[tuple[str, ast.AST]] = []
    for field, value in ast.iter_fields(node):
        for child in value if isinstance(value, list) else [value]:
            if isinstance(child, ast.AST):
                out.append((field, child))
    return out


@cache
def _module(path: Path) -> _Module:
    return _Module(path)


@cache
def reaches(key: Key, words: frozenset[str]) -> bool:
    """Whether the definition `key` names one of `words`, itself or through what it refers to."""
    seen: set[Key] = set()
    todo = [key]
    while todo:
        path, name = todo.pop()
        if (path, name) in seen or not path.is_file():
            continue
        seen.add((path, name))
        module = _module(path)
        referred = module.names.get(name, set())
        if referred & words:
            return True
        for ref in referred:
            head, _, attribute = ref.partition(".")
            target = module.resolve(head, attribute or None)
            if target is not None:
                todo.append(target)
    return False


def fixture_key(test_file: Path, fixture: str) -> Key | None:
    """Where a fixture of the suite is defined for a test in `test_file` (or imported into it):
    its module, else the nearest conftest.py above it; None for pytest's own (tmp_path, ...)."""
    found = _module(test_file).resolve(fixture)
    for folder in test_file.parents:
        if found is not None or folder == TESTS.parent:
            break
        conftest = folder / "conftest.py"
        if conftest.is_file():
            found = _module(conftest).resolve(fixture)
    return found


def runs_any(test_file: Path, function: str, fixtures: set[str], words: frozenset[str]) -> bool:
    """Whether a test (by its file, function name and every fixture it uses) runs code that
    names one of `words`. A test that is not a top-level function (a method of a class) is
    judged by its whole module, as every test was before."""
    module = _module(test_file)
    own = [(test_file, function)] if function in module.names else [(test_file, n) for n in module.names]
    keys = [*own, *(fixture_key(test_file, f) for f in fixtures)]
    return any(key is not None and reaches(key, words) for key in keys)
