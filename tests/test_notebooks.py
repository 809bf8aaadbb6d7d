"""The notebooks in notebooks/: each source executes, and each committed notebook matches it.

Every notebook is a jupytext percent-format script ``notebooks/NAME.py`` (its source of truth)
with the executed ``notebooks/NAME.ipynb`` beside it, written by ``tools/build_notebooks.py``.
Execution runs every source top to bottom in a fresh ``python3`` kernel whose working directory is
notebooks/, with ``AIPPMS_NOTEBOOK_SMALL=1`` (the notebooks' switch to shrink their sizes) and
``MPLBACKEND=Agg``; any cell that raises fails the test. The static checks need no kernel: each
committed ``.ipynb`` holds exactly the cells of its source (types and text; outputs are not
compared), carries its outputs (figures included) with no volatile metadata, and every notebook
opens with a title and reaches the library only through public names.
"""

from __future__ import annotations

import ast
import copy
import importlib
import importlib.util
import re
import sys
import types
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
jupytext = pytest.importorskip("jupytext")

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = ROOT / "notebooks"
SOURCES = sorted(NOTEBOOK_DIR.glob("*.py"))
EXPECTED = {"solver_comparison", "sensor_selection", "custom_objectives", "reproduce_paper"}
CELL_TIMEOUT = 600  # seconds per cell; the SMALL notebooks need a few seconds per cell
IDS = [p.stem for p in SOURCES]
REBUILD = "python tools/build_notebooks.py"


def _build_module():
    spec = importlib.util.spec_from_file_location(
        "build_notebooks", ROOT / "tools" / "build_notebooks.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


BUILD = _build_module()


def _read(path: Path):
    return nbformat.read(path, as_version=4)


def cells_of(nb) -> list[tuple[str, str]]:
    """What must agree between a source and its executed notebook: each cell's type and text."""
    return [(c.cell_type, c.source) for c in nb.cells]


def stale_cells(source, executed) -> list[int]:
    """Indices of the cells where ``executed`` differs from ``source`` (one past the end when the
    counts differ)."""
    a, b = cells_of(source), cells_of(executed)
    bad = [i for i, (x, y) in enumerate(zip(a, b, strict=False)) if x != y]
    if len(a) != len(b):
        bad.append(min(len(a), len(b)))
    return bad


def test_every_expected_notebook_has_a_source_and_an_executed_notebook():
    assert EXPECTED <= {p.stem for p in SOURCES}
    assert {p.stem for p in NOTEBOOK_DIR.glob("*.ipynb")} == {p.stem for p in SOURCES}
    assert not (NOTEBOOK_DIR / "_build.py").exists()


@pytest.mark.parametrize("path", SOURCES, ids=IDS)
def test_committed_notebook_is_up_to_date_with_its_source(path):
    target = path.with_suffix(".ipynb")
    assert target.exists(), f"{target.name} is missing; run {REBUILD} {path.stem}"
    bad = stale_cells(BUILD.read_source(path), _read(target))
    assert bad == [], (
        f"{target.name} is out of date with {path.name} (cells {bad}); run {REBUILD} {path.stem}"
    )


def test_stale_check_notices_an_edited_cell_and_an_added_cell():
    path = NOTEBOOK_DIR / "sensor_selection.py"
    source = BUILD.read_source(path)
    executed = _read(path.with_suffix(".ipynb"))
    assert stale_cells(source, executed) == []
    edited = copy.deepcopy(source)
    edited.cells[3].source += "\nprint('edited')"
    assert stale_cells(edited, executed) == [3]
    text = path.read_text() + "\n# %%\nprint('a new cell')\n"
    added = jupytext.reads(text, fmt="py:percent")
    assert stale_cells(added, executed) == [len(executed.cells)]


@pytest.mark.parametrize("path", SOURCES, ids=IDS)
def test_committed_notebook_carries_its_outputs_and_no_volatile_metadata(path):
    nb = _read(path.with_suffix(".ipynb"))
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.execution_count is not None for c in code), f"{path.name}: run {REBUILD}"
    outputs = [o for c in code for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    figures = [o for o in outputs if "image/png" in o.get("data", {})]
    assert figures, f"{path.stem}.ipynb shows no figure"
    assert BUILD.strip_volatile(copy.deepcopy(nb)) == nb, "volatile metadata; run the build"
    assert [c.id for c in nb.cells] == [f"cell-{i:02d}" for i in range(len(nb.cells))]


def test_strip_volatile_removes_timings_and_versions():
    nb = nbformat.v4.new_notebook()
    nb.metadata["language_info"] = {"name": "python", "version": "3.11.7"}
    nb.metadata["jupytext"] = {"text_representation": {"jupytext_version": "1.19"}}
    cell = nbformat.v4.new_code_cell("1")
    cell.metadata["execution"] = {"iopub.execute_input": "2026-01-01T00:00:00Z"}
    nb.cells.append(cell)
    out = BUILD.strip_volatile(nb)
    assert out.metadata["language_info"] == {"name": "python"}
    assert out.metadata["jupytext"] == {"formats": "ipynb,py:percent"}
    assert "execution" not in out.cells[0].metadata


def library_imports(code: str) -> list[tuple[str, str]]:
    """``(module, name)`` of every ``from aippms_opt... import name`` in notebook code.

    IPython magics (``%...`` lines) are dropped before parsing; ``import aippms_opt.x`` yields
    ``(module, "")``.
    """
    source = "\n".join(line for line in code.splitlines() if not line.lstrip().startswith("%"))
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("aippms_opt"):
            found += [(node.module, alias.name) for alias in node.names]
        elif isinstance(node, ast.Import):
            found += [(a.name, "") for a in node.names if a.name.startswith("aippms_opt")]
    return found


def private_uses(module: str, name: str) -> bool:
    """Whether importing ``name`` from ``module`` reaches past the library's public names."""
    if any(part.startswith("_") for part in module.split(".")):
        return True
    if not name:
        return False
    public = getattr(importlib.import_module(module), "__all__", None)
    return name.startswith("_") or (public is not None and name not in public)


def test_private_name_check_tells_public_from_private(monkeypatch):
    code = "%matplotlib inline\nfrom aippms_opt.optim import optimize\nimport aippms_opt.gp\n"
    assert library_imports(code) == [("aippms_opt.optim", "optimize"), ("aippms_opt.gp", "")]
    assert not private_uses("aippms_opt.optim", "optimize")
    assert not private_uses("aippms_opt.planners.gp_pto", "initial_plan")
    assert private_uses("aippms_opt.optim.pto", "_optimize")
    assert private_uses("aippms_opt._private", "")
    fake = types.ModuleType("fake_library_module")
    fake.__all__, fake.public, fake.helper = ["public"], 1, 2
    monkeypatch.setitem(sys.modules, "fake_library_module", fake)
    assert not private_uses("fake_library_module", "public")
    assert private_uses("fake_library_module", "helper")  # importable, but not in __all__


@pytest.mark.parametrize("path", SOURCES, ids=IDS)
def test_notebook_opens_with_a_title_and_uses_only_public_names(path):
    nb = BUILD.read_source(path)
    first = nb.cells[0]
    assert first.cell_type == "markdown" and first.source.startswith("# ")
    kinds = [c.cell_type for c in nb.cells]
    assert kinds.count("markdown") >= 3, "explanation cells between the code cells"
    code = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
    imports = library_imports(code)
    assert imports, f"{path.name} does not use the library"
    private = [f"{m}:{n}" for m, n in imports if private_uses(m, n)]
    assert private == [], f"{path.name} imports non-public library names {private}"
    assert not re.search(r"\b(?!self\b)\w+\._[a-z]\w*\(", code), "no private library methods"
    assert "AIPPMS_NOTEBOOK_SMALL" in code, "every notebook has the SMALL switch for CI"


@pytest.mark.slow
@pytest.mark.parametrize("path", SOURCES, ids=IDS)
def test_notebook_executes_from_its_source(path):
    pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    # raises CellExecutionError naming the cell and the traceback
    nb = BUILD.execute(BUILD.read_source(path), small=True, timeout=CELL_TIMEOUT)
    errors = [
        out
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.outputs
        if out.output_type == "error"
    ]
    assert errors == []
