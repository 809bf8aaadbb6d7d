# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Reproducing the paper's experiment (reduced)
#
# The paper compares six methods (GP-PTO, GP-PTO Offline, MCTS-DPW, Ergodic, Ergodic-GP,
# Random) on the Rover Exploration benchmark: 9 cases (budget $b \in \{30, 60, 100\}$,
# spectrometer noise $\sigma_s \in \{0.1, 0.5, 1.0\}$) times 50 seeded worlds, and
# reports the variance reduction, RMSE and expected improvement against the budget spent,
# the drill placement, and example trajectories.
#
# The full sweep is one command (resumable: rerun it after an interruption and it skips the
# finished runs; `--workers` processes, or `--scheduler` for a Dask cluster):
#
# ```bash
# aippms bench --out runs/paper --workers 8
# aippms plot runs/paper            # figures in runs/paper/figures, runs/paper/report.md
# ```
#
# REPRODUCTION.md in the repository root describes the full reproduction: commands,
# settings, and what to expect. This notebook runs the same machinery through its Python API
# (`aippms_opt.experiments`) on a reduced sweep: fewer methods with cheap settings, two
# budgets, one noise level, two seeds, into a temporary folder. With two seeds nothing
# below is statistically meaningful; it shows what the full sweep produces and how to read
# it.

# %%
import os
import tempfile
from pathlib import Path

from IPython.display import Image, Markdown, display

from aippms_opt.experiments import SweepSpec, load_tables, plot_sweep, run_sweep, write_report

# %matplotlib inline

# AIPPMS_NOTEBOOK_SMALL=1 (set by the test suite) shrinks every size below; the defaults
# run in about a minute on a laptop.
SMALL = os.environ.get("AIPPMS_NOTEBOOK_SMALL", "0") == "1"

# %% [markdown]
# ## The sweep
#
# A `SweepSpec` is the product methods x budgets x sigmas x seeds; seed $k$ is the same
# world for every method, so methods are compared on identical maps, starts and sensor
# noise. Per-method `options` are planner settings: here far fewer optimiser iterations and
# tree-search iterations than the paper's, to keep the run to about a minute.

# %%
if SMALL:
    methods = ("gp-pto", "mcts-dpw", "random")
else:
    methods = ("gp-pto", "gp-pto-offline", "mcts-dpw", "ergodic-gp", "random")
options = {
    "gp-pto": {"max_iters": 10},
    "gp-pto-offline": {"max_iters": 200},
    "mcts-dpw": {"n_iterations": 20},
}
spec = SweepSpec(
    methods=methods,
    budgets=(30, 60),
    sigmas=(0.5,),
    trials=2,
    options={m: o for m, o in options.items() if m in methods},
)
out = Path(tempfile.mkdtemp(prefix="aippms-sweep-")) / "sweep"
print(f"{spec.n_tasks} runs into {out}")
summary = run_sweep(spec, out, workers=1, progress=False)
print(
    f"ran {summary.ran}, skipped {summary.skipped}, failed {len(summary.failed)}, "
    f"{summary.elapsed:.1f} s"
)

# %% [markdown]
# The folder holds one JSON record per run (`records/<method>/<case>/seed<k>.json`, the
# episode-record contract), `sweep.json` (what was asked, and every session that worked on
# it), and tidy tables (`table.csv`, `table.parquet`, and long tables for the figures).
# Running the same spec again finds everything done:

# %%
again = run_sweep(spec, out, workers=1, progress=False)
print(f"second call: ran {again.ran}, skipped {again.skipped}")
print(sorted(p.name for p in out.iterdir()))

# %% [markdown]
# ## The tables
#
# `load_tables` gives four pandas tables: one row per run (`runs`), the metric histories per
# budget unit (`histories`), the planning times (`plan_times`) and the drills (`drills`).

# %%
tables = load_tables(out)
runs = tables.runs
columns = ["variance_reduction", "final_rmse", "final_trace", "n_drills", "plan_time_mean"]
(runs[runs["status"] != "error"].groupby(["method", "case"], sort=False)[columns].mean().round(3))

# %% [markdown]
# ## The paper's figures
#
# `plot_sweep` writes every figure as a PNG (the same files `aippms plot` writes).
# The example-trajectory figure uses the world given by `example=(budget, sigma_s, seed)`.

# %%
figures = plot_sweep(out, example=(60, 0.5, 0))
captions = {
    "trace": "Tr(Sigma) of the belief against the budget spent (mean and spread over seeds)",
    "rmse": "RMSE of the posterior mean against the true map",
    "ei": "expected improvement left on the map",
    "drill_fractions": "where along the trajectory each method drills",
    "drill_positions": "where on the map each method drills",
    "examples": "example trajectories on one world",
}
for name, path in figures.items():
    display(Markdown(f"**{captions.get(name, name)}** (`{path.name}`)"))
    display(Image(filename=str(path), width=900))

# %% [markdown]
# ## The report
#
# `write_report` renders the Markdown report of the folder: runs and failures, mean $\pm$
# std tables per case, a paired comparison against GP-PTO on identical worlds (Wilcoxon
# signed-rank; with two seeds every comparison is a tie, as it should be), planning times,
# and links to the figures.

# %%
report = write_report(out)
text = report.read_text()
display(Markdown(text.split("## Figures")[0]))

# %% [markdown]
# ## Going further
#
# * The full comparison: `aippms bench --out runs/paper --workers N` (all six methods, the
#   nine cases, 50 seeds; the paper's settings are the defaults), then
#   `aippms plot runs/paper`; see REPRODUCTION.md.
# * Other worlds: `--n 21`, `--map-family gp`, `--world p_g=0.9` (`SweepSpec(world=...)`).
# * Your own planner in the same comparison: `--register name=module:Class` (see
#   `custom_objectives.ipynb` for a planner class).
# * A sweep folder is resumable and can be shared: `aippms plot` and `load_tables` work on
#   any folder `aippms bench` wrote.
#
# The temporary folder of this notebook is removed below; skip that cell to keep it.

# %%
import shutil

shutil.rmtree(out.parent, ignore_errors=True)
