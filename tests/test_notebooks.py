"""The notebooks in notebooks/: each one executes without error, and the committed files are clean.

Execution runs every notebook top to bottom in a fresh ``python3`` kernel whose working directory
is notebooks/, with ``AIPPMS_NOTEBOOK_SMALL=1`` (the notebooks' switch to shrink their sizes) and
``MPLBACKEND=Agg``; any cell that raises fails the test. The static checks need no kernel: no
outputs or execution counts are committed, every notebook is what notebooks/_build.py writes
(its source of truth), opens with a title, and reaches the library only through public names.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import re
import sys
import types
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = ROOT / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
EXPECTED = {"solver_comparison", "sensor_selection", "custom_objectives", "reproduce_paper"}
CELL_TIMEOUT = 600  # seconds per cell; the SMALL notebooks need a few seconds per cell
IDS = [p.stem for p in NOTEBOOKS]


def _read(path: Path):
    return nbformat.read(path, as_version=4)


def _build_module():
    spec = importlib.util.spec_from_file_location("notebooks_build", NOTEBOOK_DIR / "_build.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_expected_notebook_is_present():
    assert EXPECTED <= {p.stem for p in NOTEBOOKS}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=IDS)
def test_committed_notebook_has_no_outputs(path):
    nb = _read(path)
    nbformat.validate(nb)
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [], f"{path.name} cell {i} has outputs; run notebooks/_build.py"
            assert cell.execution_count is None, f"{path.name} cell {i} has an execution count"
    assert "widgets" not in nb.metadata


@pytest.mark.parametrize("path", NOTEBOOKS, ids=IDS)
def test_committed_notebook_matches_the_build_script(path):
    built = _build_module().build_all()
    assert path.stem in built, f"{path.name} is not produced by notebooks/_build.py"
    expected = [(c.cell_type, c.source) for c in built[path.stem].cells]
    actual = [(c.cell_type, c.source) for c in _read(path).cells]
    assert actual == expected, (
        f"{path.name} differs from notebooks/_build.py; edit the script and rerun it "
        "(python notebooks/_build.py)"
    )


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


@pytest.mark.parametrize("path", NOTEBOOKS, ids=IDS)
def test_notebook_opens_with_a_title_and_uses_only_public_names(path):
    nb = _read(path)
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
@pytest.mark.parametrize("path", NOTEBOOKS, ids=IDS)
def test_notebook_executes(path, monkeypatch):
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    # the kernel is a child process: it inherits this environment
    monkeypatch.setenv("AIPPMS_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = _read(path)
    client = nbclient.NotebookClient(
        nb,
        timeout=CELL_TIMEOUT,
        kernel_name="python3",
        allow_errors=False,
        resources={"metadata": {"path": str(NOTEBOOK_DIR)}},
    )
    client.execute()  # raises CellExecutionError naming the cell and the traceback
    errors = [
        out
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.outputs
        if out.output_type == "error"
    ]
    assert errors == []
