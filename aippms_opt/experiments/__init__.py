"""The benchmark sweep, its tables, figures and report.

Typical use (the CLI ``aippms bench`` / ``aippms plot`` does the same)::

    from aippms_opt.experiments import SweepSpec, run_sweep, plot_sweep, write_report

    spec = SweepSpec(methods=("random", "mcts-dpw"), budgets=(30, 60), sigmas=(0.5,), trials=10,
                     options={"mcts-dpw": {"n_iterations": 20}})
    run_sweep(spec, "runs/try", workers=2)     # resumable: rerun to finish an interrupted sweep
    plot_sweep("runs/try")                     # PNGs in runs/try/figures
    write_report("runs/try")                   # runs/try/report.md

Modules: :mod:`~.spec` (what to run), :mod:`~.sweep` (running it), :mod:`~.worker` (one run),
:mod:`~.store` (the folder), :mod:`~.table` (tidy tables), :mod:`~.figures`, :mod:`~.report`,
:mod:`~.cli`. Plotting modules import matplotlib only when called.
"""

from __future__ import annotations

import importlib
from typing import Any

# Names are imported on first use, so that ``aippms run`` (which loads the CLI hooks in
# :mod:`~.cli`) does not pay for pandas and matplotlib.
_EXPORTS = {
    "PAPER_METHODS": "spec",
    "SweepSpec": "spec",
    "Task": "spec",
    "record_path": "spec",
    "SweepFolderError": "store",
    "DaskNotAvailableError": "sweep",
    "SweepSummary": "sweep",
    "run_sweep": "sweep",
    "RUN_COLUMNS": "table",
    "TIMING_COLUMNS": "table",
    "SweepTables": "table",
    "build_tables": "table",
    "load_tables": "table",
    "write_tables": "table",
    "execute_task": "worker",
    "plot_sweep": "figures",
    "write_report": "report",
}


def __getattr__(name: str) -> Any:
    try:
        module = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'aippms_opt.experiments' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(f"aippms_opt.experiments.{module}"), name)
    globals()[name] = value
    return value


__all__ = [
    "PAPER_METHODS",
    "RUN_COLUMNS",
    "TIMING_COLUMNS",
    "DaskNotAvailableError",
    "SweepFolderError",
    "SweepSpec",
    "SweepSummary",
    "SweepTables",
    "Task",
    "build_tables",
    "execute_task",
    "load_tables",
    "plot_sweep",
    "record_path",
    "run_sweep",
    "write_report",
    "write_tables",
]
