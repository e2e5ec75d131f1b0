"""The import graph of fbmm, controllers and sims: no cycles, imports point down, every module imports on its own.

docs/design.md §2: ``sims`` → ``controllers`` → ``fbmm``. The graph is read from the source (``ast``): an edge
for every ``import`` a module executes, at its top level or inside a function, with ``from pkg import name``
pointing at ``pkg.name`` when that is a module. Imports under ``if TYPE_CHECKING:`` are annotations only (they
never run) and make no edge, but they must respect the layers too. A package's implicit import of its parent
(Python runs ``sims/cli/__init__.py`` before ``sims/cli/run.py``) is not an edge either.

An import inside a function is allowed for a module of another distribution (say so in a comment there) and
for the few first-party modules that load an optional extra when imported (:data:`OPTIONAL`); anything else
inside a function would be a cycle being dodged, or an import that belongs at the top.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("fbmm", "controllers", "sims")
#: First-party modules that import an optional extra at import time, so callers import them where they are used.
OPTIONAL = {
    "fbmm.plots": "matplotlib (extra plot)",
    "sims.gym": "gymnasium (extra rl)",
    "controllers.planned": "crocoddyl (extra ocp)",
    "sims.planning": "crocoddyl (extra ocp)",
}
#: The layers: a module of a package may import only from the packages listed for it.
ALLOWED = {"fbmm": {"fbmm"}, "controllers": {"fbmm", "controllers"}, "sims": {"fbmm", "controllers", "sims"}}


@dataclass(frozen=True)
class Import:
    source: str  # the importing module
    target: str  # the first-party module imported
    line: int
    in_function: bool
    type_only: bool


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _resolve(module: str, path: Path, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for _ in range(node.level - 1):
        package = package.rpartition(".")[0]
    return f"{package}.{node.module}" if node.module else package


def _target(base: str, name: str | None = None) -> str | None:
    """The first-party Python module an import loads: ``base.name`` when that is one, else ``base``, else None.

    None for other distributions and for first-party code that is not Python source (the compiled
    ``fbmm._engine`` and ``controllers._kernels``, which only :mod:`fbmm.core.extension` and
    :mod:`controllers.kernels` load).
    """
    for candidate in ([f"{base}.{name}"] if name else []) + [base]:
        if candidate in MODULES:
            return candidate
    return None


def _imports(module: str, path: Path) -> list[Import]:
    tree = ast.parse(path.read_text(), str(path))
    out: list[Import] = []

    def visit(node: ast.AST, in_function: bool, type_only: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child.test):
                for sub in child.body:
                    visit_node(sub, in_function, True)
                for sub in child.orelse:
                    visit_node(sub, in_function, type_only)
                continue
            visit_node(child, in_function, type_only)

    def visit_node(node: ast.AST, in_function: bool, type_only: bool) -> None:
        if isinstance(node, ast.Import):
            for alias in node.names:
                target = _target(alias.name)
                if target:
                    out.append(Import(module, target, node.lineno, in_function, type_only))
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(module, path, node)
            for alias in node.names:
                target = _target(base, alias.name)
                if target and target != module:
                    out.append(Import(module, target, node.lineno, in_function, type_only))
        else:
            inner = in_function or isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
            visit(node, inner, type_only)

    visit(tree, False, False)
    return out


IMPORTS = [imp for module, path in MODULES.items() for imp in _imports(module, path)]


def _cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """A cycle of the graph as a path ``[a, b, ..., a]``, or None (depth-first search)."""
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def dfs(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt):], nxt]
            if nxt not in state and (found := dfs(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(edges):
        if node not in state and (found := dfs(node)):
            return found
    return None


def test_the_walk_sees_the_tree():
    """The walk found the packages and the edges everyone knows are there (a broken walk would pass anything)."""
    assert {"fbmm", "fbmm.robot", "controllers.smic", "sims.cli.app", "sims.modal.locus"} <= set(MODULES)
    edges = {(i.source, i.target) for i in IMPORTS}
    assert ("sims.scenario", "fbmm.robot") in edges and ("controllers.smic", "controllers.gains") in edges
    assert ("fbmm.viz.replay", "fbmm.errors") in edges  # a relative import, resolved
    assert ("sims.cli.app", "sims.cli.run") in edges  # "from sims.cli import run": the submodule
    assert any(i.type_only for i in IMPORTS)  # TYPE_CHECKING blocks are recognised
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b", "c"}, "b": {"c"}}) is None


def test_no_import_cycle():
    edges: dict[str, set[str]] = {}
    for imp in IMPORTS:
        if not imp.type_only:
            edges.setdefault(imp.source, set()).add(imp.target)
    assert _cycle(edges) is None, f"import cycle: {' -> '.join(_cycle(edges) or [])}"


def test_imports_point_down_the_layers():
    """fbmm imports nothing of controllers or sims, controllers nothing of sims (type-only imports included)."""
    bad = [f"{i.source}:{i.line} imports {i.target}" for i in IMPORTS
           if i.target.partition(".")[0] not in ALLOWED[i.source.partition(".")[0]]]
    assert not bad, "\n".join(bad)


def test_no_first_party_import_inside_a_function_except_optional_extras():
    bad = [f"{MODULES[i.source].relative_to(ROOT)}:{i.line} imports {i.target} inside a function"
           for i in IMPORTS if i.in_function and not i.type_only and i.target not in OPTIONAL]
    assert not bad, "\n".join(bad)


_FRESH = """
import importlib, json, sys
out = {}
for name in sys.argv[1:]:
    for loaded in [m for m in sys.modules if m.split(".")[0] in ("fbmm", "controllers", "sims")]:
        del sys.modules[loaded]
    try:
        importlib.import_module(name)
        out[name] = "ok"
    except Exception as exc:
        out[name] = type(exc).__name__ + ": " + str(exc)
print(json.dumps(out))
"""


def _import_each_first(names: list[str]) -> dict[str, str]:
    """Import each module with no first-party module loaded before it (only what it imports itself).

    One interpreter for all of them, which forgets every fbmm/controllers/sims module before the next one, so
    third-party imports (Pinocchio, SciPy) are paid once; "ok" or the exception, by module.
    """
    proc = subprocess.run([sys.executable, "-W", "ignore", "-c", _FRESH, *names], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_every_module_imports_first_in_a_fresh_interpreter():
    names = [m for m in MODULES if not m.endswith("__main__") and m not in OPTIONAL]
    report = _import_each_first(names)
    assert report == dict.fromkeys(names, "ok"), {k: v for k, v in report.items() if v != "ok"}


@pytest.mark.parametrize("name", sorted(OPTIONAL))
def test_optional_module_imports_first_where_its_extra_is_installed(name):
    why = _import_each_first([name])[name]
    if why.startswith(("ImportError", "ModuleNotFoundError")):
        pytest.skip(f"{name} needs {OPTIONAL[name]}: {why}")
    assert why == "ok"
