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
# # Your own field
#
# The benchmark worlds are drawn on the unit square; a survey has its own map, in its own units,
# with places the rover must not go, and nobody knows the GP hyperparameters that fit it. This
# notebook
#
# 1. writes a **field file** (a 4 km x 4 km window of real terrain, the Jacksboro fault
#    elevation model that matplotlib ships) and **loads it back** with `load_field`;
# 2. **learns the hyperparameters** of the belief from a few readings (type-II maximum
#    likelihood, `GPBelief.fit_hyperparameters`) for the squared-exponential and the Matern 5/2
#    kernel with one length scale per axis;
# 3. **plans round an obstacle** with GP-PTO and MCTS-DPW, the belief's hyperparameters learned
#    online (`hyperparameters="learn"`), and plots the runs.

# %%
import os
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.patches import Circle

from aippms_opt.gp import GPBelief
from aippms_opt.kernels import Matern, SquaredExponential
from aippms_opt.problems import Disc, RoverProblem, jacksboro_field, load_field
from aippms_opt.simulate import run_episode

# %matplotlib inline

# AIPPMS_NOTEBOOK_SMALL=1 (set by the test suite) shrinks the sizes below; the defaults take
# about a minute on one core.
SMALL = os.environ.get("AIPPMS_NOTEBOOK_SMALL", "0") == "1"
BUDGET = 20 if SMALL else 30
ITERS = 10 if SMALL else 50  # GP-PTO optimiser iterations per replan
READINGS = 25 if SMALL else 60  # readings of the hyperparameter fit

# %% [markdown]
# ## 1. A field from a file
#
# Any 2-D grid will do: a `.npy`, an `.npz` (name the array with `key=`), a `.csv` of numbers, or a
# GeoTIFF (with the `geotiff` extra, which also reads the file's geo-referenced bounds). Here a
# window of the Jacksboro terrain goes to a CSV in metres; `load_field` reads it back onto the
# domain we give, `[0, 4000] x [0, 4000]` m. The orientation is the map's: `values[i, j]` is the
# value at the i-th x and the j-th y grid point.

# %%
terrain = jacksboro_field()  # [403, 344], normalised to [0, 0.9]
window = terrain.values[150:230, 120:200]  # 80 x 80 pixels of ~90 m
folder = Path(tempfile.mkdtemp())
np.savetxt(folder / "survey.csv", window, delimiter=",")

field = load_field(folder / "survey.csv", bounds=((0.0, 4000.0), (0.0, 4000.0)))
print(field)

(x0, x1), (y0, y1) = field.bounds
fig, ax = plt.subplots(figsize=(4.5, 4))
im = ax.imshow(field.values.T, origin="lower", extent=(x0, x1, y0, y1), cmap="viridis")
fig.colorbar(im, ax=ax, shrink=0.8, label="normalised elevation")
ax.set_xlabel("x (m)")
ax.set_ylabel("y (m)")
ax.set_title("the field, loaded from survey.csv")
plt.show()

# %% [markdown]
# ## 2. Hyperparameters learned from readings
#
# Sixty noisy readings at random places (noise standard deviation 0.1). The belief starts from
# the benchmark's kernel scaled to the domain (length scale 0.1 of its side: 400 m, signal
# variance 1) and fits them by maximising the log marginal likelihood on log-parameters within
# bounds, with random restarts; the test suite checks that the optimum is scikit-learn's.

# %%
rng = np.random.default_rng(0)
X = rng.uniform([x0, y0], [x1, y1], size=(READINGS, 2))
y = field.value_at(X) + 0.1 * rng.standard_normal(READINGS)

rows = []
for name, kernel in [
    ("SE", SquaredExponential(400.0, 1.0)),
    ("Matern 5/2, ARD", Matern(2.5, (400.0, 400.0), 1.0)),
]:
    belief = GPBelief(kernel, prior_mean=float(np.mean(y)))
    belief.add_many(X, y, 0.01)
    before = belief.copy()
    fit = belief.fit_hyperparameters(
        length_scale_bounds=(50.0, 4000.0), variance_bounds=(1e-3, 10.0), restarts=3
    )
    grid = field.points()
    rmse = {
        label: float(np.sqrt(np.mean((b.predict(grid)[0] - field.values.ravel()) ** 2)))
        for label, b in (("before", before), ("after", belief))
    }
    rows.append(
        {
            "kernel": name,
            "length scale (m)": np.round(fit.length_scale, 0),
            "signal variance": round(fit.variance, 4),
            "log marginal likelihood": round(fit.log_marginal_likelihood, 2),
            "RMSE before": round(rmse["before"], 4),
            "RMSE after": round(rmse["after"], 4),
        }
    )
pd.DataFrame(rows)

# %% [markdown]
# ## 3. Planning round an obstacle
#
# A keep-out disc of 600 m radius sits on the straight line from the start to the goal. Start,
# goal, speed (400 m per step, 0.1 of the side as in the benchmark) and obstacle are in metres.
# The world checks at construction that the goal can be reached round the obstacle within the
# budget (it reports the shortest feasible path otherwise). Each planner runs twice: with the
# benchmark's fixed hyperparameters and with `hyperparameters="learn"` (a refit every 5 readings,
# warm-started), which every planner takes.

# %%
problem = RoverProblem(
    budget=BUDGET,
    sigma_s=0.1,
    seed=3,
    field=field,
    n=11,
    max_speed=400.0,
    start=(200.0, 200.0),
    goal=None,  # the top-right corner (4000, 4000)
    obstacles=[Disc((2000.0, 2000.0), 600.0)],
)
print(f"shortest feasible path {problem.min_steps} steps; budget {problem.budget:g}")

runs = {}
for method, settings in [("gp-pto", {"max_iters": ITERS}), ("mcts-dpw", {})]:
    for mode in ("fixed", "learn"):
        runs[method, mode] = run_episode(
            problem, method, planner_settings={**settings, "hyperparameters": mode}
        )

pd.DataFrame(
    [
        {
            "method": m,
            "hyperparameters": mode,
            "status": r.status,
            "final RMSE": round(r.metrics["final_rmse"], 4),
            "variance reduction": round(r.metrics["variance_reduction"], 3),
            "final length scale (m)": round(r.hyperparameters[-1]["length_scale"], 0),
            "goal reached": r.goal_reached,
        }
        for (m, mode), r in runs.items()
    ]
)

# %%
fig, axes = plt.subplots(1, len(runs), figsize=(4.2 * len(runs), 4), constrained_layout=True)
for ax, ((method, mode), record) in zip(axes, runs.items(), strict=True):
    ax.imshow(field.values.T, origin="lower", extent=(x0, x1, y0, y1), cmap="viridis")
    ax.add_patch(Circle((2000.0, 2000.0), 600.0, fc="0.2", ec="k", alpha=0.85))
    traj = record.trajectory
    ax.plot(traj[:, 0], traj[:, 1], "-", color="#ff3fa4", lw=2)
    if record.drills:
        ax.plot(*traj[record.drills].T, "o", color="#1fbf3f", mec="k", ms=7)
    ax.plot(*problem.goal, "*", color="gold", mec="k", ms=12, clip_on=False)
    ax.set_title(f"{method}, {mode}")
    ax.set_xlabel("x (m)")
plt.show()

# %% [markdown]
# The learned length scale over the episode (GP-PTO, `record.hyperparameters` holds the values
# each planning call was given):

# %%
hp = pd.DataFrame(runs["gp-pto", "learn"].hyperparameters)
fig, ax = plt.subplots(figsize=(5, 3))
ax.step(hp["step"], hp["length_scale"], where="post")
ax.set_xlabel("step")
ax.set_ylabel("length scale (m)")
ax.set_title("GP-PTO, hyperparameters learned online")
plt.show()
