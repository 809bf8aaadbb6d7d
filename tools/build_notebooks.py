"""Execute the notebook sources ``notebooks/*.py`` and write the ``.ipynb`` beside each one.

    python tools/build_notebooks.py                 # every notebook, at its default sizes
    python tools/build_notebooks.py sensor_selection --small

Each source is a jupytext percent-format script (``# %%`` cells). It is run top to bottom in a
fresh ``python3`` kernel whose working directory is ``notebooks/`` (``MPLBACKEND=Agg``; with
``--small``, ``AIPPMS_NOTEBOOK_SMALL=1`` too), and the executed notebook is written with its
outputs, so that figures show on the repository page. What changes from one run to the next
without the notebook changing is stripped (:func:`strip_volatile`): execution timings, the kernel's
version strings, the jupytext version. Cell ids are numbered (``cell-00``, ...), so a rebuild
changes only outputs. ``tests/test_notebooks.py`` checks that every committed ``.ipynb`` holds
the cells of its source.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import jupytext
import nbformat

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = ROOT / "notebooks"
KERNELSPEC = {"name": "python3", "display_name": "Python 3 (ipykernel)", "language": "python"}
CELL_TIMEOUT = 1800  # seconds per cell


def sources(names: list[str] | None = None) -> list[Path]:
    """The notebook sources: every ``notebooks/*.py`` (or the named stems)."""
    found = sorted(NOTEBOOK_DIR.glob("*.py"))
    if not names:
        return found
    by_stem = {p.stem: p for p in found}
    missing = [n for n in names if n not in by_stem]
    if missing:
        raise SystemExit(f"no notebook source {missing}; known: {sorted(by_stem)}")
    return [by_stem[n] for n in names]


def read_source(path: Path) -> nbformat.NotebookNode:
    """The notebook of a percent-format source, with stable cell ids and the python3 kernel."""
    nb = jupytext.read(path)
    nb.metadata["kernelspec"] = dict(KERNELSPEC)
    for i, cell in enumerate(nb.cells):
        cell.id = f"cell-{i:02d}"
    return nb


def strip_volatile(nb: nbformat.NotebookNode) -> nbformat.NotebookNode:
    """``nb`` without what varies between identical runs (timings, versions); in place."""
    nb.metadata.pop("widgets", None)
    nb.metadata["language_info"] = {"name": "python"}
    jt = nb.metadata.get("jupytext")
    if isinstance(jt, dict):
        jt.pop("text_representation", None)
        jt.setdefault("formats", "ipynb,py:percent")
    for cell in nb.cells:
        cell.metadata.pop("execution", None)
        cell.metadata.pop("ExecuteTime", None)
        if cell.cell_type == "code":
            for out in cell.outputs:
                out.get("metadata", {}).pop("execution", None)
    return nb


def execute(
    nb: nbformat.NotebookNode, *, small: bool, timeout: float = CELL_TIMEOUT
) -> nbformat.NotebookNode:
    """Run every cell of ``nb`` in a fresh kernel (working directory ``notebooks/``,
    ``MPLBACKEND=Agg``, ``AIPPMS_NOTEBOOK_SMALL=1`` when ``small``); this process's environment
    is restored afterwards. Raises ``nbclient``'s CellExecutionError naming the failing cell."""
    import nbclient

    saved = dict(os.environ)
    os.environ["MPLBACKEND"] = "Agg"  # the kernel is a child process: it inherits these
    if small:
        os.environ["AIPPMS_NOTEBOOK_SMALL"] = "1"
    else:
        os.environ.pop("AIPPMS_NOTEBOOK_SMALL", None)
    try:
        nbclient.NotebookClient(
            nb,
            timeout=timeout,
            kernel_name="python3",
            allow_errors=False,
            resources={"metadata": {"path": str(NOTEBOOK_DIR)}},
        ).execute()
    finally:
        os.environ.clear()
        os.environ.update(saved)
    return nb


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="notebook stems (default: all)")
    parser.add_argument("--small", action="store_true", help="AIPPMS_NOTEBOOK_SMALL=1 sizes")
    args = parser.parse_args(argv)
    for path in sources(args.names):
        start = time.perf_counter()
        nb = strip_volatile(execute(read_source(path), small=args.small))
        target = path.with_suffix(".ipynb")
        nbformat.validate(nb)
        nbformat.write(nb, target)
        print(f"wrote {target.relative_to(ROOT)} ({time.perf_counter() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
