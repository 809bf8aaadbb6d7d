"""The planners import one way: no import circle, no planner importing another.

The imports of every module of ``aippms_opt`` are read from its source (``ast``, nothing is
imported): module-level imports and imports inside functions count, imports under
``if TYPE_CHECKING:`` do not (they never run). A planner is a module of ``aippms_opt/planners/``
that a registered method names, together with the modules of its family (``gp_pto_*`` belong to
``gp_pto``, ``coverage_paths`` to ``coverage``); shared modules (``base``, ``budget``,
``grid_common``, ``obstacle_support``, ``describe``) belong to none.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from aippms_opt.planners import PLANNERS

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "aippms_opt"
PLANNER_DIR = PACKAGE / "planners"


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _runtime_imports(
    tree: ast.AST, module: str, is_package: bool, known: set[str] | None = None
) -> list[tuple[str, bool]]:
    """``(imported module, inside a function)`` of every import that runs, type-only skipped.

    ``from package import name`` imports the submodule ``package.name`` when ``known`` (the
    package's modules) has it, else ``package`` itself (as ``import package.sub`` runs the
    package's ``__init__`` for every submodule, that is not counted as a dependency).
    """
    found: list[tuple[str, bool]] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for other in child.orelse:
                    visit(other, in_function)
                continue
            inner = in_function or isinstance(
                child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)
            )
            if isinstance(child, ast.Import):
                found.extend((alias.name, inner) for alias in child.names)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = module.split(".")
                    base = base[: len(base) - child.level + (1 if is_package else 0)]
                    target = ".".join([*base, child.module] if child.module else base)
                else:
                    target = child.module or ""
                for alias in child.names:
                    sub = f"{target}.{alias.name}"
                    found.append((sub if known is not None and sub in known else target, inner))
            visit(child, inner)

    visit(tree, False)
    return found


def _graph() -> tuple[dict[str, set[str]], dict[str, list[str]]]:
    """Runtime import edges between modules of the package, and each module's function-local
    imports of the package."""
    paths = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    edges: dict[str, set[str]] = {m: set() for m in paths}
    local: dict[str, list[str]] = {m: [] for m in paths}
    for module, path in paths.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for target, in_function in _runtime_imports(
            tree, module, path.name == "__init__.py", set(paths)
        ):
            if target in paths and target != module:
                edges[module].add(target)
                if in_function:
                    local[module].append(target)
    return edges, local


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            strong(v)
    return out


def _planner_of(module: str, planners: set[str]) -> str | None:
    """The registered planner module whose family ``module`` belongs to (or None)."""
    prefix = "aippms_opt.planners."
    if not module.startswith(prefix):
        return None
    name = module[len(prefix) :]
    for p in planners:
        short = p[len(prefix) :]
        if name == short or name.startswith(short + "_"):
            return p
    return None


def _planner_modules() -> set[str]:
    return {target.partition(":")[0] for target in PLANNERS.values()}


def test_the_reader_finds_the_imports_it_should():
    """The parser sees module-level and function-local imports, resolves relative ones and skips
    type-only ones (so the checks below can fail)."""
    source = (
        "from typing import TYPE_CHECKING\n"
        "import aippms_opt.gp\n"
        "from aippms_opt.planners import budget\n"
        "from .base import Plan\n"
        "if TYPE_CHECKING:\n"
        "    from aippms_opt.planners.mcts import MCTSDPWPlanner\n"
        "def f():\n"
        "    from aippms_opt.planners.ergodic import ErgodicPlanner\n"
    )
    known = {"aippms_opt.planners.budget"}
    found = _runtime_imports(ast.parse(source), "aippms_opt.planners.gp_pto", False, known)
    assert ("aippms_opt.gp", False) in found
    assert ("aippms_opt.planners.budget", False) in found
    assert ("aippms_opt.planners", False) not in found  # the submodule, not the package
    assert ("aippms_opt.planners.base", False) in found
    assert ("aippms_opt.planners.ergodic", True) in found
    assert all("mcts" not in name for name, _ in found)
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    planners = {"aippms_opt.planners.gp_pto", "aippms_opt.planners.coverage"}
    assert _planner_of("aippms_opt.planners.gp_pto_drills", planners).endswith("gp_pto")
    assert _planner_of("aippms_opt.planners.coverage_paths", planners).endswith("coverage")
    assert _planner_of("aippms_opt.planners.budget", planners) is None


def test_no_import_circle_in_the_package():
    edges, _ = _graph()
    assert _cycles(edges) == []


def test_no_function_local_import_in_the_planners():
    """Imports inside functions hide a module's dependencies (and used to dodge a circle)."""
    _, local = _graph()
    offenders = {m: t for m, t in local.items() if m.startswith("aippms_opt.planners") and t}
    assert offenders == {}


@pytest.mark.parametrize("planner", sorted(_planner_modules()))
def test_no_planner_imports_another(planner):
    edges, _ = _graph()
    planners = _planner_modules()
    family = [m for m in edges if _planner_of(m, planners) == planner]
    assert family, planner
    for module in family:
        for target in edges[module]:
            owner = _planner_of(target, planners)
            assert owner in (None, planner), f"{module} imports {target} (planner {owner})"


def test_the_planner_files_stay_short():
    """No module of aippms_opt/planners/ is over 500 lines."""
    lines = {p.name: len(p.read_text().splitlines()) for p in PLANNER_DIR.glob("*.py")}
    assert lines["gp_pto.py"] > 100  # the files are read
    long = {name: n for name, n in lines.items() if n > 500}
    assert long == {}
