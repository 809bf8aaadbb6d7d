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
# # Sensor selection: random perturbation, greedy, relaxed MIP, exact enumeration
#
# The rover reads every point of its path with the spectrometer (noise variance
# $\sigma_s^2$) unless it drills there (an exact reading that costs 3 energy units on top of
# the step). Which points of a fixed path should get the drill so that the summed posterior
# variance at the 121 lattice points,
#
# $$F(S) = \operatorname{tr}\Sigma_{qq}
#          - \operatorname{tr}\big(\Sigma_{qO}(\Sigma_{OO} + D_S)^{-1}\Sigma_{Oq}\big),$$
#
# is smallest within the energy budget? `aippms_opt.sensing` states this as one problem type,
# `DrillProblem`, and solves it four ways with `select_drills(problem, method)`:
#
# * `"perturbation"`: the paper's random perturbation (propose a drill at a random point, keep
#   it if $F$ drops), followed by a short neighbour refinement;
# * `"greedy"`: marginal-gain greedy (add the drill that lowers $F$ most while one does), then
#   the same refinement;
# * `"relaxed"`: the convex relaxation of the mixed-integer problem, rounded and repaired,
#   with a **certified lower bound** on the optimum (`DrillSelection.bound`);
# * `"exact"`: enumeration of every feasible subset, for small instances.
#
# Two budget rules: a *fixed path* pays its drills from spare energy; the *GP-PTO coupling*
# (`shorten=True`) keeps the longest prefix of the path that the energy left after the
# drills pays for, so once the spare energy is used up each drill costs the last 3 points
# of the path: the trade GP-PTO makes. We compare the achieved trace, the relaxation's
# bound, the gap and the time on small cases against the exact optimum, and then on the path
# of a GP-PTO episode.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from aippms_opt.errors import ProblemError
from aippms_opt.plotting import draw_field
from aippms_opt.problems import RoverProblem, lattice_points
from aippms_opt.sensing import DrillProblem, count_selections, select_drills, selection_trace
from aippms_opt.simulate import run_episode

# %matplotlib inline

# AIPPMS_NOTEBOOK_SMALL=1 (set by the test suite) shrinks every size below; the defaults
# run in about a minute on a laptop.
SMALL = os.environ.get("AIPPMS_NOTEBOOK_SMALL", "0") == "1"

LATTICE = lattice_points(11)  # the 121 query points
METHODS = ("perturbation", "greedy", "relaxed", "exact")


def rover_path(n_points, rng, step=0.08):
    """A rover-like path from near (0.1, 0.1) towards (1, 1), its heading wandering."""
    p, out = np.array([0.1, 0.1]), []
    for _ in range(n_points):
        to_goal = np.arctan2(*(np.array([1.0, 1.0]) - p)[::-1])
        heading = to_goal + rng.normal(scale=0.7)
        p = np.clip(p + step * np.array([np.cos(heading), np.sin(heading)]), 0.0, 1.0)
        out.append(p)
    return np.array(out)


def select(problem, method, seed=1, **options):
    """select_drills with a fixed generator for the (random) perturbation method."""
    if method == "perturbation":
        options["rng"] = np.random.default_rng(seed)
    return select_drills(problem, method, **options)


def as_row(selection, **keys):
    return {
        **keys,
        "method": selection.method,
        "drills": selection.drills,
        "trace": selection.trace,
        "bound": selection.bound,
        "certified gap": selection.gap,
        "time [ms]": 1e3 * selection.solve_time,
    }


# %% [markdown]
# ## 1. One instance in detail
#
# A 14-point path, $\sigma_s = 0.5$, a fixed path with energy for three drills. Exact
# enumeration visits all feasible subsets (`count_selections`); its `bound` is the optimum
# itself. The relaxation reports two lower bounds in `info` (the convex relaxation's
# Frank-Wolfe certificate and a spectral bound) and keeps the larger.

# %%
points = rover_path(14, np.random.default_rng(0))
problem = DrillProblem(points, LATTICE, noise_var=0.5**2, budget=14 + 3 * 3.0)
print(
    f"{problem.n_points} points, up to {problem.max_drills} drills, "
    f"{count_selections(problem)} feasible selections, prior trace {problem.prior_trace:.2f}"
)

chosen = {m: select(problem, m) for m in METHODS}
relaxed_info = chosen["relaxed"].info
print(
    f"relaxation bound {relaxed_info['bound_relaxation']:.3f}, "
    f"spectral bound {relaxed_info['bound_spectral']:.3f}"
)
pd.DataFrame([as_row(s) for s in chosen.values()]).set_index("method")

# %% [markdown]
# The picture: the posterior variance after the readings each selection plans (a GP's
# variance does not depend on the values read, so this is known before the rover moves).

# %%
GRID = lattice_points(61)


def planned_variance(problem, drills):
    """Posterior variance on GRID after a selection's readings (a drill replaces one)."""
    noise = np.full(problem.n_keep(len(drills)), problem.noise_var)
    noise[list(drills)] = problem.drill_var
    X = problem.points[: len(noise)]
    _, var = problem.belief.conditioned(X, np.zeros(len(X)), noise).predict(GRID)
    return var


def show_selections(problem, selections, title=""):
    fig, axes = plt.subplots(
        1, len(selections), figsize=(3.3 * len(selections), 3.5), constrained_layout=True
    )
    for ax, (label, drills) in zip(np.atleast_1d(axes), selections.items(), strict=True):
        im = draw_field(
            ax,
            planned_variance(problem, drills),
            61,
            cmap="magma",
            vmin=0,
            vmax=1,
            title=f"{label}: F = {selection_trace(problem, drills):.3f}",
        )
        kept = problem.points[: problem.n_keep(len(drills))]
        ax.plot(*problem.points.T, ":", color="0.7")
        ax.plot(*kept.T, "-", color="#ff3fa4", lw=2)
        if drills:
            ax.plot(*problem.points[list(drills)].T, "o", color="#1fbf3f", mec="k", ms=8)
    fig.colorbar(im, ax=axes, shrink=0.8, label="posterior variance")
    fig.suptitle(title)
    plt.show()


show_selections(
    problem,
    {m: s.drills for m, s in chosen.items()},
    "fixed 14-point path, sigma_s = 0.5 (green: drills)",
)

# %% [markdown]
# ## 2. Small cases against the exact optimum
#
# Paths of several lengths, three noise levels, both budget rules. With the exact optimum
# known, the *true* excess of a method is its trace minus the optimum; the relaxation's
# *certified* gap (its trace minus its bound) is what it can prove without enumeration.

# %%
LENGTHS = (8, 12) if SMALL else (8, 12, 16)
SIGMAS = (0.25, 1.0) if SMALL else (0.1, 0.5, 1.0)
RULES = {"fixed path": False, "GP-PTO coupling": True}

rng = np.random.default_rng(2)
rows = []
for rule, shorten in RULES.items():
    for n_points in LENGTHS:
        for sigma in SIGMAS:
            path = rover_path(n_points, rng)
            # fixed: energy for 3 drills; coupling: 2 drills free, each further one costs
            # the last 3 points of the path
            budget = n_points + 2 * 3.0 if shorten else n_points + 3 * 3.0
            p = DrillProblem(path, LATTICE, noise_var=sigma**2, budget=budget, shorten=shorten)
            keys = {"rule": rule, "N": n_points, "sigma_s": sigma, "subsets": count_selections(p)}
            rows += [as_row(select(p, m), **keys) for m in METHODS]
cases = pd.DataFrame(rows)
optimum = cases[cases["method"] == "exact"].set_index(["rule", "N", "sigma_s"])["trace"]
cases["excess over optimum"] = (
    cases["trace"].to_numpy()
    - optimum.loc[list(zip(cases["rule"], cases["N"], cases["sigma_s"], strict=True))].to_numpy()
)
relaxed = cases[cases["method"] == "relaxed"]
print(f"{len(optimum)} cases")
print(
    "relaxed bound <= exact optimum in every case:",
    bool((relaxed["bound"].to_numpy() <= optimum.to_numpy() + 1e-9).all()),
)
print(
    "certified gap >= true excess in every case:",
    bool((relaxed["certified gap"] >= relaxed["excess over optimum"] - 1e-9).all()),
)
exact = cases[cases["method"] == "exact"]
paid = exact[(exact["rule"] == "GP-PTO coupling") & (exact["drills"].map(len) > 2)]
print(f"coupling cases whose optimum buys a drill beyond the 2 free ones: {len(paid)}")
cases.groupby("method", sort=False).agg(
    optimal=("excess over optimum", lambda e: f"{(e <= 1e-9).sum()}/{len(e)}"),
    mean_excess=("excess over optimum", "mean"),
    max_excess=("excess over optimum", "max"),
    mean_certified_gap=("certified gap", "mean"),
    median_ms=("time [ms]", "median"),
)

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
for i, m in enumerate(METHODS):
    rows = cases[cases["method"] == m]
    jitter = np.random.default_rng(i).uniform(-0.15, 0.15, len(rows))
    axes[0].plot(i + jitter, rows["excess over optimum"], "o", mfc="none", label=m)
    axes[1].loglog(rows["subsets"], rows["time [ms]"], "o", mfc="none", label=m)
rows = cases[cases["method"] == "relaxed"]
axes[0].plot(
    METHODS.index("relaxed") + 0.35 + 0 * rows["certified gap"],
    rows["certified gap"],
    "k_",
    ms=10,
    label="relaxed: certified gap",
)
axes[0].set_xticks(range(len(METHODS)), METHODS)
axes[0].set_ylabel("trace above the optimum")
axes[0].set_title("quality (0 = optimal)")
axes[0].legend(fontsize=8, loc="upper left")
axes[1].minorticks_off()
axes[1].set_xlabel("feasible selections (exact enumeration's work)")
axes[1].set_ylabel("milliseconds")
axes[1].set_title("time per selection")
axes[1].legend(fontsize=8)
plt.show()
excess = cases.pivot_table(
    index=["rule", "N", "sigma_s"], columns="method", values="excess over optimum"
)
excess["optimal drills"] = cases[cases["method"] == "exact"].set_index(["rule", "N", "sigma_s"])[
    "drills"
]
excess.round(4)

# %% [markdown]
# What to read here. The `optimal` column counts the cases where a method found the
# optimum; where it did not, the excess is what it lost, to be set against traces near
# 100. The relaxation's certified gap is an upper bound on its true excess (checked
# above) and is loose where the drill's exactness makes the relaxation weak (see the module
# docstring of `aippms_opt.sensing.relaxed`): a bound that is honest rather than tight.
# The `optimal drills` column shows the structure of good selections: they often sit at or
# near the ends of a path, which have the fewest neighbouring readings; and with the GP-PTO
# coupling a drill beyond the free ones costs three spectrometer readings, a trade that
# rarely pays on short paths. In time, the relaxation
# pays a conic solve per selection, and exact enumeration grows with the number of subsets:
# cheap while that number is small, impossible soon after.
#
# ## 3. Beyond enumeration
#
# A 40-point fixed path with energy for five drills has more selections than
# `select_exact` will enumerate by default; it says so, and names the alternatives. The
# relaxation still gives a proven bound, so the greedy answer can be judged without the
# optimum.

# %%
big = DrillProblem(
    rover_path(40, np.random.default_rng(3)), LATTICE, noise_var=1.0, budget=40 + 5 * 3.0
)
print(f"{count_selections(big)} feasible selections")
try:
    select_drills(big, "exact")
except ProblemError as exc:
    print("exact:", exc)
greedy_big = select(big, "greedy")
relaxed_big = select(big, "relaxed", solver="frank-wolfe")
print(
    f"greedy trace {greedy_big.trace:.3f}, relaxed trace {relaxed_big.trace:.3f}, "
    f"proven optimum >= {relaxed_big.bound:.3f}: greedy is within "
    f"{greedy_big.trace - relaxed_big.bound:.3f} of the best possible selection"
)

# %% [markdown]
# `solver="frank-wolfe"` solves the same relaxation with numpy and an LP per step instead of
# a conic solver (cvxpy with Clarabel, the default); its bound is certified the same way. On
# long paths it is far faster: the conic problem has a semidefinite cone of side about twice
# the path length, and on a 51-point path (the longer episode below) it takes minutes where
# Frank-Wolfe takes about a second.
#
# ## 4. On a full GP-PTO episode
#
# GP-PTO chooses its drills online, by the same random perturbation inside its trajectory
# optimiser, against the belief it has at each step. Afterwards, on the path it actually
# drove, we can ask what the best drill placement would have been. Because a GP's variance
# does not depend on the values read, $F$ of the executed readings is known exactly, and the
# hindsight problem is the GP-PTO coupling on that path with the episode's budget.
#
# (One bias to keep in mind: a selection with fewer drills than GP-PTO used could have
# driven further than the executed path, which this problem cannot know; it favours
# drilling slightly.)

# %%
BUDGETS = (30,) if SMALL else (30, 60)
rows, paths = [], {}
for budget in BUDGETS:
    world = RoverProblem(budget=budget, sigma_s=1.0, seed=0)
    facts = world.make_world().facts
    record = run_episode(world, "gp-pto", planner_settings={"max_iters": 10})
    path = record.trajectory[1:]  # row 0 is the start, which is not read
    online = tuple(d - 1 for d in record.drills)
    p = DrillProblem(
        path, facts.lattice, noise_var=facts.spectrometer.noise_var, budget=budget, shorten=True
    )
    keys = {"budget": budget, "N": p.n_points, "subsets": count_selections(p)}
    rows.append({**keys, "method": "no drill", "drills": (), "trace": selection_trace(p, ())})
    rows.append(
        {**keys, "method": "GP-PTO online", "drills": online, "trace": selection_trace(p, online)}
    )
    picks = {"no drill": (), "GP-PTO online": online}
    for m in METHODS:
        if m == "exact" and keys["subsets"] > 200_000:
            continue  # too many for enumeration: the relaxation's bound stands in
        options = {"solver": "frank-wolfe"} if m == "relaxed" else {}
        s = select(p, m, **options)
        rows.append(as_row(s, **keys))
        picks[m] = s.drills
    paths[budget] = (p, picks)
episode_table = pd.DataFrame(rows)
episode_table

# %%
p, picks = paths[BUDGETS[0]]
show_selections(
    p,
    picks,
    f"GP-PTO's executed path, b = {BUDGETS[0]}, sigma_s = 1 "
    "(dotted: points a selection cannot afford)",
)

# %% [markdown]
# GP-PTO's online drills are compared here with selections made in hindsight on the same
# path: the online choice had to be made before the rest of the path was known, so matching
# the hindsight optimum is not expected. Where enumeration is out of reach (the longer
# episode), the relaxation's bound still tells how much any placement could gain.

# %% [markdown]
# ## 5. Inside the loop: GP-PTO choosing its own drills
#
# Sections 1-4 select drills on a *fixed* path. `GPPTOPlanner(sensor_selection=...)` makes
# the choice inside the planner instead, at every replan, with the budget coupling from zero
# drills upward (`k` drills leave `T(k)` steps, and the path of a `k`-drill plan is the current
# route resampled to `T(k)` steps), each change judged after a few re-optimisation iterations
# of the trajectory for its new horizon:
#
# * `"perturbation"`: the paper's rule (a random drill now and then, the end steps cut);
# * `"greedy"`: lazy marginal-gain greedy plus single swaps;
# * `"relaxed"`: the convex relaxation above, rounded and repaired under the planner's
#   objective; its certified bound goes into the plan's `info`;
# * `"exact"`: enumeration when a round has at most `max_subsets` drill sets.
#
# `gp-pto-joint` is the greedy rule on the closed-form integrated variance. Here all four run
# on the same worlds (same seeds) with the integrated objective, against the paper's GP-PTO.

# %%
from aippms_opt.planners.gp_pto import GPPTOPlanner  # noqa: E402

LOOP_CASES = [(20, 1.0)] if SMALL else [(30, 1.0), (60, 1.0)]
LOOP_SEEDS = range(1) if SMALL else range(2)
LOOP_ITERS = {"max_iters": 12, "selection_every": 6} if SMALL else {}
VARIANTS = {
    "gp-pto (paper)": {},
    "perturbation": {"sensor_selection": "perturbation", "variance_objective": "integrated"},
    "greedy (gp-pto-joint)": {"sensor_selection": "greedy", "variance_objective": "integrated"},
    "relaxed": {"sensor_selection": "relaxed", "variance_objective": "integrated"},
    "exact": {"sensor_selection": "exact", "variance_objective": "integrated"},
}


class Recording(GPPTOPlanner):
    """GP-PTO that keeps, for every plan, the belief it planned with and the plan's info."""

    def plan(self, state, belief):
        out = super().plan(state, belief)
        self.calls.append((state.budget_left, belief.copy(), out.info))
        return out

    def reset(self, facts, rng):
        super().reset(facts, rng)
        self.calls = []


loop_rows, relaxed_calls = [], []
for budget, sigma in LOOP_CASES:
    for seed in LOOP_SEEDS:
        world = RoverProblem(budget=budget, sigma_s=sigma, seed=seed)
        for name, settings in VARIANTS.items():
            planner = Recording(line_search="expand", **{**LOOP_ITERS, **settings})
            rec = run_episode(world, planner)
            loop_rows.append(
                {
                    "case": f"b={budget}, s={sigma}",
                    "seed": seed,
                    "method": name,
                    "variance reduction %": 100 * rec.metrics["variance_reduction"],
                    "drills": rec.metrics["n_drills"],
                    "plan ms": 1000 * rec.metrics["plan_time_mean"],
                    "goal": rec.goal_reached,
                }
            )
            if name == "relaxed":
                relaxed_calls += [
                    (world, *call) for call in planner.calls if call[2].get("trajectory")
                ]
loop_table = pd.DataFrame(loop_rows)
loop_table.groupby(["case", "method"], sort=False)[
    ["variance reduction %", "drills", "plan ms"]
].mean().round(2)

# %% [markdown]
# The relaxed rule's certificate, plan by plan: at each replan it solved the lattice-trace
# selection problem of its longest path (the drills shortening it from the end) and kept the
# relaxation's proven lower bound on that problem's optimum. Where the problem is small enough
# to enumerate (the late replans, with little energy left), the exact optimum shows how tight
# the bound and the relaxation's own rounding are.

# %%
cert_rows = []
for world, left, belief, info in relaxed_calls:
    if "relaxed_points" not in info:
        continue
    facts = world.make_world().facts
    problem = DrillProblem(
        np.array(info["relaxed_points"]),
        facts.lattice,
        noise_var=facts.spectrometer.noise_var,
        budget=left,
        belief=belief,
        shorten=True,
    )
    if count_selections(problem) > 20_000:
        continue  # enumeration out of reach: only the bound is known
    best = select_drills(problem, "exact")
    cert_rows.append(
        {
            "energy left": left,
            "points": problem.n_points,
            "relaxed bound": info["relaxed_bound"],
            "exact optimum": best.trace,
            "exact drills": len(best.drills),
            "relaxed rounding": info["relaxed_trace"],
            "bound gap": best.trace - info["relaxed_bound"],
        }
    )
cert = pd.DataFrame(cert_rows)
assert (cert["relaxed bound"] <= cert["exact optimum"] + 1e-8).all()  # a bound, every time
print(
    f"{len(cert)} replans enumerated; the optimum drills in {(cert['exact drills'] > 0).sum()}; "
    f"bound gap 0 in {(cert['bound gap'] < 1e-9).sum()}, largest {cert['bound gap'].max():.4f}"
)
cert.describe().loc[["count", "mean", "max"]].round(4)

# %%
if len(cert):
    fig, ax = plt.subplots(figsize=(6, 3.5))
    order = np.argsort(-cert["energy left"].to_numpy())
    ax.plot(cert["exact optimum"].to_numpy()[order], "o-", label="exact optimum")
    ax.plot(cert["relaxed bound"].to_numpy()[order], "s--", label="relaxed bound (certified)")
    ax.plot(cert["relaxed rounding"].to_numpy()[order], "x:", label="relaxed rounding")
    ax.set_xlabel("replans where enumeration runs (energy left decreasing)")
    ax.set_ylabel("summed lattice variance")
    ax.legend()
    fig.tight_layout()

# %% [markdown]
# On these replans the certificate is tight: the lattice-trace problem of the longest path
# (each drill shortening it by three readings from its end) is best solved by drilling
# nowhere, and the relaxation proves it (its spectral bound for every drill count is above
# the no-drill value), so bound, rounding and optimum coincide. The drills the relaxed rule
# does plan come from its rounding under the planner's own objective, on the resampled
# route, where paying for a drill keeps the route and the goal.
#
# Inside the loop the choice is judged on the planner's full objective after the trajectory
# has re-optimised for the new horizon, so the rules mostly agree on *how many* drills (none
# at low noise, a few at sigma_s = 1), while the paper's perturbation keeps the initial plan's
# three. REPRODUCTION.md ("Multimodal sensing, optimised") measures the four rules and
# `gp-pto-joint` on the nine cases with 20 seeds each.
