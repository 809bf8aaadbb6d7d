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
# # Solver comparison: one descent-direction problem, six backends
#
# Every iteration of GP-PTO's trajectory optimiser (`aippms_opt.optim.optimize`) finds a
# descent direction $(z, v)$ by solving a time-varying linear-quadratic (LQ) problem
#
# $$\min_{z, v}\ \sum_{t=0}^{T} \big(a_t^\top z_t + \tfrac12 \lVert z_t\rVert^2\big)
#   + \sum_{t=0}^{T-1} \big(b_t^\top v_t + \tfrac12 \lVert v_t\rVert^2\big)
#   \quad\text{s.t.}\quad z_{t+1} = A_t z_t + B_t v_t,\ z_0 = 0,$$
#
# where $a_t = \partial J/\partial x_t$ and $b_t = \partial J/\partial u_t$ are the
# objective's gradients and $A_t, B_t$ the linearised dynamics.
# `aippms_opt.solvers.solve_lq(problem, solver=...)` solves it with any of five backends
# behind one signature: a Riccati recursion, OSQP, Clarabel, cvxpy, CasADi and PIQP.
#
# This notebook
#
# 1. builds real GP-PTO descent problems and checks that every backend returns the same
#    direction;
# 2. times one solve against the horizon $T$ (a plot);
# 3. runs a whole optimisation, and a whole GP-PTO episode, with each backend;
# 4. shows what the QP backends add: box bounds on the direction, which the Riccati
#    recursion cannot take;
# 5. solves the same *constrained* descent QP (box, linear rows, the speed ball) with every
#    backend that takes it;
# 6. runs the constrained descent (`PTOSettings(descent="constrained")`): a unicycle with
#    speed and turn-rate limits that goes round a keep-out disc given as a hard
#    `ConstraintTerm`.
#
# Timings come from whatever machine runs the notebook; compare the backends with each
# other (same run), not with numbers from elsewhere.

# %%
import dataclasses
import os
import time

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from aippms_opt.errors import CapabilityError
from aippms_opt.optim import (
    BoundaryTerm,
    ConstraintTerm,
    ControlTerm,
    GoalTerm,
    GPVarianceTerm,
    PTOSettings,
    SingleIntegrator,
    Unicycle,
    optimize,
)
from aippms_opt.planners.gp_pto import initial_plan
from aippms_opt.problems import RoverProblem
from aippms_opt.simulate import make_belief, run_episode
from aippms_opt.solvers import available_solvers, descent_problem, solve_lq, solver_info

# %matplotlib inline

# AIPPMS_NOTEBOOK_SMALL=1 (set by the test suite) shrinks every size below; the defaults
# run in about a minute on a laptop.
SMALL = os.environ.get("AIPPMS_NOTEBOOK_SMALL", "0") == "1"

# %% [markdown]
# `available_solvers()` lists the backends whose packages import here; `solver_info` says
# what each one can do. Only the QP backends take bounds; only Riccati produces the feedback
# gains $K_t$ itself (for the others the gains come from a Riccati pass on the same
# $A, B, Q, R$: the optimiser's projection step needs them).

# %%
SOLVERS = available_solvers()
pd.DataFrame([dataclasses.asdict(solver_info(s)) for s in SOLVERS]).set_index("name")

# %% [markdown]
# ## The problems: GP-PTO's first plan on a benchmark world
#
# We take the world of case $b = 60$, $\sigma_s = 0.5$, seed 0, the planner's belief before
# any reading (the SE prior of the paper), and GP-PTO's objective: the posterior variance
# summed over the 121 lattice points, the goal penalty ($Q_f = 1000$), the control effort
# ($R = 0.1$) and the boundary penalty. For a horizon $T$ the trajectory is GP-PTO's initial
# plan, the constant-speed straight line to the goal with drills at 1/4, 1/2 and 3/4 of it
# (`initial_plan`). The gradients there and the rover's Jacobians (single integrator:
# $A_t = I$, $B_t = I$) define the descent problem (`descent_problem`).

# %%
facts = RoverProblem(budget=60, sigma_s=0.5, seed=0).make_world().facts
belief = make_belief()
dynamics = SingleIntegrator(max_speed=facts.max_speed)


def gp_pto_objective(drills):
    """GP-PTO's objective with the paper's weights (what GPPTOPlanner builds)."""
    variance = GPVarianceTerm(
        belief,
        facts.lattice,
        noise_var=facts.spectrometer.noise_var,
        drills=drills,
        drill_var=facts.drill.noise_var,
    )
    return (
        variance
        + GoalTerm(facts.goal, Q_f=1000.0)
        + ControlTerm(R=0.1)
        + BoundaryTerm(*facts.bounds, c=1e5)
    )


def first_plan(energy):
    """GP-PTO's initial controls [T, 2] and drills for this much energy."""
    return initial_plan(
        facts.start,
        facts.goal,
        energy,
        (0.25, 0.5, 0.75),
        step_cost=facts.step_cost,
        drill_cost=facts.drill_cost,
        max_speed=facts.max_speed,
    )


def descent_problem_at(T):
    """The descent problem at the initial plan of horizon T (energy T + 3 drills)."""
    u, drills = first_plan(T + 3 * facts.drill_cost)
    x = dynamics.rollout(facts.start, u)
    _, a, b = gp_pto_objective(drills).term_values_and_gradient(x, u)
    A, B = dynamics.jacobians(x[:-1], u)
    return descent_problem(a, b, A, B)


problem = descent_problem_at(51)  # the b = 60 plan: 51 steps and 3 drills
print(f"T = {problem.T}, n = {problem.n}, m = {problem.m}, bounds: {problem.has_bounds}")

# %% [markdown]
# ## 1. Agreement
#
# Solve that problem with every backend and compare with the Riccati solution (a backward
# sweep and a forward rollout: direct, exact up to round-off). Two further checks need no
# reference: the directional derivative $D = \sum a^\top z + b^\top v$ must be negative
# (a descent direction), and because the constraints are homogeneous ($z_0 = 0$), the optimal
# LQ objective equals $D/2$ exactly.

# %%
reference = solve_lq(problem, solver="riccati")
rows = []
for name in SOLVERS:
    sol = solve_lq(problem, solver=name)
    D = float(np.vdot(problem.q, sol.z) + np.vdot(problem.r, sol.v))
    rows.append(
        {
            "solver": name,
            "status": sol.status.value,
            "max |v - v_riccati|": np.abs(sol.v - reference.v).max(),
            "max |z - z_riccati|": np.abs(sol.z - reference.z).max(),
            "LQ objective": sol.objective,
            "objective - D/2": sol.objective - D / 2,
            "D": D,
        }
    )
agreement = pd.DataFrame(rows).set_index("solver")
agreement

# %% [markdown]
# ## 2. Time per solve against the horizon
#
# Each backend caches its set-up per problem shape: OSQP and Clarabel set up the sparse QP
# once and update its vectors, cvxpy builds a DPP-parametrised problem once, CasADi builds a
# `qpsol` Function once. So the first call at a new horizon costs more than the calls after
# it. We time both: the first call, and the median of repeated calls on the same problem,
# which is what the optimiser sees (tens of iterations at one horizon). Wall-clock around
# `solve_lq`, single-threaded BLAS as in the planners.

# %%
HORIZONS = (20, 50, 100, 200) if SMALL else (20, 50, 100, 200, 400)
REPEATS = 5 if SMALL else 20

rows = []
with threadpool_limits(1):
    for T in HORIZONS:
        p = descent_problem_at(T)
        for name in SOLVERS:
            t0 = time.perf_counter()
            solve_lq(p, solver=name)
            first = time.perf_counter() - t0
            times = []
            for _ in range(REPEATS):
                t0 = time.perf_counter()
                solve_lq(p, solver=name)
                times.append(time.perf_counter() - t0)
            rows.append(
                {
                    "T": T,
                    "solver": name,
                    "first call [ms]": 1e3 * first,
                    "median [ms]": 1e3 * float(np.median(times)),
                }
            )
timing = pd.DataFrame(rows)
timing.pivot(index="T", columns="solver", values="median [ms]")[list(SOLVERS)].round(3)

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True, constrained_layout=True)
for ax, column in zip(axes, ["median [ms]", "first call [ms]"], strict=True):
    for name in SOLVERS:
        rows = timing[timing["solver"] == name]
        ax.loglog(rows["T"], rows[column], "o-", label=name)
    ax.set_xlabel("horizon T")
    ax.set_xticks(HORIZONS, [str(T) for T in HORIZONS])
    ax.minorticks_off()
    ax.set_title(column.replace(" [ms]", "") + " time of one solve")
    ax.grid(True, which="both", alpha=0.3)
axes[0].set_ylabel("milliseconds")
axes[0].legend()
plt.show()

median = timing.pivot(index="T", columns="solver", values="median [ms]")
others = median.drop(columns="riccati")
ratio = others.min(axis=1) / median["riccati"]
for T, r in ratio.items():
    print(f"T = {T:3d}: the fastest QP backend ({others.loc[T].idxmin()}) takes {r:.1f}x Riccati")

# %% [markdown]
# Riccati, the default of every planner, is the cheapest: at these horizons its time is
# mostly fixed per-call overhead. The sparse QP backends grow with $T$ and pay more per
# call; cvxpy adds its canonicalisation layer. The first-call panel shows why the backends
# cache their set-up: building a problem costs several solves.
#
# ## 3. Effect on a whole optimisation run
#
# The descent direction is one part of an iteration: the gradient of the GP variance term and
# the Armijo line search (each trial a projection and an objective evaluation) are the same
# for every backend. Run the optimiser on GP-PTO's first plan of the $b = 60$ world with each
# backend, and compare the objective per iteration and the time spent.

# %%
ITERS = 15 if SMALL else 50  # 50 is GP-PTO's per-plan setting
u0, drills0 = first_plan(facts.budget)
objective = gp_pto_objective(drills0)

results, rows = {}, []
for name in SOLVERS:
    t0 = time.perf_counter()
    res = optimize(dynamics, objective, facts.start, u0, PTOSettings(max_iters=ITERS, solver=name))
    wall = time.perf_counter() - t0
    results[name] = res
    rows.append(
        {
            "solver": name,
            "status": res.status,
            "iterations": res.iterations,
            "final objective": res.value,
            "max |x - x_riccati|": np.abs(res.x - results[SOLVERS[0]].x).max(),
            "wall time [s]": wall,
            "descent share": np.nansum(res.history_array("t_descent")) / wall,
        }
    )
pd.DataFrame(rows).set_index("solver")

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
base = results["riccati"].history_array("value")
styles = ["-", "--", ":", "-.", (0, (3, 1, 1, 1))]
for name, style in zip(SOLVERS, styles, strict=False):
    values = results[name].history_array("value")
    axes[0].plot(values, linestyle=style, lw=2, label=name)
    if name == "riccati":
        continue
    n = min(len(values), len(base))
    gap = np.abs(values[:n] - base[:n]) / np.abs(base[:n])
    axes[1].semilogy(np.maximum(gap, 1e-17), linestyle=style, lw=2, label=name)
axes[0].set_xlabel("iteration")
axes[0].set_ylabel("objective J")
axes[0].set_title("objective per iteration")
axes[0].legend()
axes[1].set_xlabel("iteration")
axes[1].set_ylabel("|J - J_riccati| / |J_riccati|  (floored at 1e-17)")
axes[1].set_title("difference from the Riccati run")
plt.show()

# %% [markdown]
# The runs agree to round-off as long as the directions do. The optimiser's decisions
# (Armijo acceptances, drill proposals) are discrete, so a difference at the level of a
# solver's accuracy could change a step and the runs would part; the column
# `max |x - x_riccati|` shows whether that happened here. The `descent share` column is the
# fraction of the wall time spent building and solving the descent problem: where it is
# small, the backend barely changes the cost of an iteration.
#
# The same holds for a whole GP-PTO episode: `GPPTOPlanner` takes the backend as a setting
# (`solver=`). A short episode ($b = 30$, 10 iterations per plan) with each one:

# %%
world = RoverProblem(budget=30, sigma_s=0.5, seed=0)
episodes, rows = {}, []
for name in SOLVERS:
    rec = run_episode(world, "gp-pto", planner_settings={"solver": name, "max_iters": 10})
    episodes[name] = rec
    rows.append(
        {
            "solver": name,
            "variance reduction [%]": 100 * rec.metrics["variance_reduction"],
            "final RMSE": rec.metrics["final_rmse"],
            "drills": rec.n_drills,
            "mean plan time [ms]": 1e3 * np.mean(rec.plan_times),
            "same path as riccati": bool(
                np.allclose(rec.trajectory, episodes[SOLVERS[0]].trajectory, atol=1e-9)
            ),
        }
    )
pd.DataFrame(rows).set_index("solver").round(3)

# %% [markdown]
# ## 4. What the QP backends add: box bounds on the direction
#
# The Riccati recursion solves the equality-constrained problem only. The QP backends also
# take box bounds $v_{\min} \le v_t \le v_{\max}$ (`descent_problem(..., v_min=,
# v_max=)`), for instance a trust region on the change of the controls. Riccati refuses a
# bounded problem with a `CapabilityError` instead of dropping the bounds silently:

# %%
delta = float(np.quantile(np.abs(reference.v), 0.8))  # a box that ~20% of the entries exceed
v_lo = np.full((problem.T, problem.m), -delta)
v_hi = np.full((problem.T, problem.m), delta)
bounded = descent_problem(problem.q, problem.r, problem.A, problem.B, v_min=v_lo, v_max=v_hi)
try:
    solve_lq(bounded, solver="riccati")
except CapabilityError as exc:
    print("riccati:", exc)

# %% [markdown]
# Every backend that declares `bounds` solves it. The answers agree to the backends'
# tolerances (OSQP is a first-order method, its default accuracy looser than the interior
# point methods'; CasADi runs OSQP by default, `plugin="osqp"`), every bound holds, and the
# direction is still a descent direction ($D < 0$).
#
# Clipping the unbounded Riccati direction into the box is feasible too, but it is not the
# bounded optimum: its LQ objective is higher, because the other entries are not re-optimised.

# %%
capable = [s for s in SOLVERS if solver_info(s).bounds]
bounded_solutions, rows = {}, []
for name in capable:
    solve_lq(bounded, solver=name)  # set-up
    t0 = time.perf_counter()
    sol = solve_lq(bounded, solver=name)
    elapsed = time.perf_counter() - t0
    bounded_solutions[name] = sol
    rows.append(
        {
            "solver": name,
            "status": sol.status.value,
            "time [ms]": 1e3 * elapsed,
            "LQ objective": sol.objective,
            "max bound violation": max(0.0, float(np.max(np.abs(sol.v)) - delta)),
            "active bounds": int(np.sum(np.isclose(np.abs(sol.v), delta, atol=1e-4 * delta))),
            "D": float(np.vdot(bounded.q, sol.z) + np.vdot(bounded.r, sol.v)),
        }
    )
clarabel = bounded_solutions.get("clarabel", bounded_solutions[capable[0]])
table = pd.DataFrame(rows).set_index("solver")
table["max |v - v_clarabel|"] = [np.abs(bounded_solutions[s].v - clarabel.v).max() for s in capable]

# the naive alternative: clip the unbounded direction, then roll the states out
v_clip = np.clip(reference.v, v_lo, v_hi)
z_clip = np.zeros_like(reference.z)
for t in range(problem.T):
    z_clip[t + 1] = problem.A[t] @ z_clip[t] + problem.B[t] @ v_clip[t]
print(f"unbounded optimum (Riccati):          {reference.objective:.6f}")
print(f"clipped Riccati direction:            {bounded.objective(z_clip, v_clip):.6f}")
print(f"bounded optimum (clarabel):           {clarabel.objective:.6f}")
table

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True, constrained_layout=True)
t = np.arange(problem.T)
for k, ax in enumerate(axes):
    ax.plot(t, reference.v[:, k], color="0.6", lw=2, label="unbounded (riccati)")
    ax.plot(t, v_clip[:, k], "--", color="C3", label="clipped riccati")
    for name, marker in zip(capable, "os^v", strict=False):
        ax.plot(t, bounded_solutions[name].v[:, k], marker, ms=4, mfc="none", label=name)
    ax.axhline(delta, color="k", lw=0.8)
    ax.axhline(-delta, color="k", lw=0.8)
    ax.set_xlabel("step t")
    ax.set_ylim(-4 * delta, 4 * delta)
    ax.set_title(f"direction component v[:, {k}] (box: ±{delta:.3g})")
axes[0].set_ylabel("v")
axes[0].legend(fontsize=8)
fig.suptitle("bounded and unbounded directions (the unbounded one's first entries leave the plot)")
plt.show()

# %% [markdown]
# By default `optimize` asks for the unbounded direction; the rover's speed limit enters
# through the projection's clamp (section 6 puts the limits inside the QP instead). Bounded
# directions are also there for your own iteration through `solve_lq`, with whichever QP
# backend suits: Clarabel for accuracy, OSQP for warm-started repeated solves, CasADi and
# cvxpy to reach their other inner solvers (`solve_lq(..., solver="cvxpy", inner="OSQP")`,
# `solve_lq(..., solver="casadi", plugin="qrqp")`; unknown options are rejected with the list
# of accepted ones).
#
# ## 5. Constrained descent QPs: every backend on the same problem
#
# With `PTOSettings(descent="constrained")` the optimiser linearises the dynamics' limits at
# the current plan and puts them in the descent QP. For the rover at controls $u_t$ the speed
# limit $\lVert u_t + v_t\rVert \le 0.1$ is a norm ball around $-u_t$ (a second-order cone);
# a unicycle's speed and turn-rate limits are a box; the domain, as a constraint, is linear
# rows $F_t z_t \le f_t$ on the states. `LQProblem` carries all three (`v_min`/`v_max`,
# `E`/`e` and `F`/`f`, `ball_center`/`ball_radius`), and `solver_info` says which backend
# takes what: Clarabel and cvxpy take the ball natively, OSQP, CasADi and PIQP as its
# inscribed 16-gon (`ball_sides`), conservative by $1 - \cos(\pi/16) = 1.9\,\%$ of the
# radius. Riccati takes no constraint and says which backends do.
#
# The problem below is the descent QP of the $b = 60$ plan above with the speed ball at its
# controls, the unit box on the positions as state rows, and a trust box on the direction.
# The reference is cvxpy + Clarabel (native cone); the polygon backends are compared with it
# too, so their error includes the polygon's conservatism.

# %%
u_plan, _ = first_plan(problem.T + 3 * facts.drill_cost)
x_plan = dynamics.rollout(facts.start, u_plan)
F = np.zeros((problem.T + 1, 4, 2))
F[:, 0, 0], F[:, 1, 1], F[:, 2, 0], F[:, 3, 1] = 1, 1, -1, -1
step = 1.0  # the step at which the limits must hold (optimize uses its line-search step)
constrained = descent_problem(
    step * problem.q, step * problem.r, problem.A, problem.B,
    v_min=np.full((problem.T, 2), -0.08), v_max=np.full((problem.T, 2), 0.08),
    F=F, f=np.maximum(np.concatenate((1 - x_plan, x_plan), axis=1), 0),
    ball_center=-u_plan, ball_radius=np.full(problem.T, facts.max_speed),
)  # fmt: skip
print("constraint kinds:", sorted(constrained.constraint_kinds))
try:
    solve_lq(constrained, solver="riccati")
except CapabilityError as exc:
    print("riccati:", exc)

ref_c = solve_lq(constrained, solver="cvxpy")
rows, constrained_solutions = [], {}
candidates = [(s, {}) for s in SOLVERS if s != "riccati"] + [("casadi", {"plugin": "hpipm"})]
for name, opts in candidates:
    solve_lq(constrained, solver=name, **opts)  # set-up
    t0 = time.perf_counter()
    sol = solve_lq(constrained, solver=name, **opts)
    elapsed = time.perf_counter() - t0
    label = name + (f" ({opts['plugin']})" if opts else "")
    constrained_solutions[label] = sol
    speeds = np.linalg.norm(u_plan + sol.v, axis=1)
    rows.append(
        {
            "solver": label,
            "ball": solver_info(name).soc,
            "status": sol.status.value,
            "time [ms]": 1e3 * elapsed,
            "max |v - v_cvxpy|": np.abs(sol.v - ref_c.v).max(),
            "max violation": constrained.max_violation(sol.z, sol.v),
            "speeds at the limit": int(np.sum(speeds > facts.max_speed * (1 - 1e-6))),
            "max speed / limit": speeds.max() / facts.max_speed,
        }
    )
pd.DataFrame(rows).set_index("solver")

# %% [markdown]
# Every backend keeps every constraint; the native-cone backends reach the speed limit, the
# polygon backends stop at most $1 - \cos(\pi/16)$ short of it (where the speed ball is
# active their direction differs from the reference by up to that much). HPIPM through
# CasADi runs at its residual tolerance of 1e-6, so it agrees less closely. One call each
# here; BENCHMARKS.md times every backend on such QPs at $T = 30, 60, 91$ (cached and cold,
# ratios in one run).
#
# ## 6. The constrained descent: a unicycle round a keep-out disc
#
# A unicycle (state $[p_x, p_y, \theta]$, controls speed $\le 0.08$ and turn rate
# $\le 0.3$) starts heading almost straight at the goal through a disc of radius 0.15. The
# disc is a hard constraint, `ConstraintTerm(g)` with $g(x) = 0.15^2 - \lVert p -
# c\rVert^2 \le 0$, linearised at every iteration into rows of the descent QP; the speed
# and turn-rate limits enter as a box on the direction. The unconstrained descent (the
# default) has no way to take the disc; it is shown for comparison.

# %%
center, radius = np.array([0.5, 0.5]), 0.15
keep_out = ConstraintTerm(
    lambda x: radius**2 - (x[0] - center[0]) ** 2 - (x[1] - center[1]) ** 2, name="keep_out"
)
car = Unicycle(max_speed=0.08, max_turn_rate=0.3)
x0_car = np.array([0.1, 0.1, np.pi / 4 + 0.05])
u0_car = np.tile([0.04, 0.0], (30, 1))
J_car = GoalTerm((0.9, 0.9), Q_f=100.0) + ControlTerm(0.1)
runs, rows = {}, []
for label, settings, cons in [
    ("unconstrained (riccati)", PTOSettings(max_iters=60, stall_term=None), ()),
    *[
        (f"constrained ({name})",
         PTOSettings(max_iters=60, solver=name, descent="constrained", stall_term=None),
         [keep_out])
        for name in ("clarabel", "piqp", "osqp")
    ],
]:  # fmt: skip
    t0 = time.perf_counter()
    res = optimize(car, J_car, x0_car, u0_car, settings, constraints=cons)
    runs[label] = res
    rows.append(
        {
            "run": label,
            "status": str(res.status),
            "iterations": res.iterations,
            "closest to the disc centre": np.linalg.norm(res.x[:, :2] - center, axis=1).min(),
            "max |speed|": np.abs(res.u[:, 0]).max(),
            "max |turn rate|": np.abs(res.u[:, 1]).max(),
            "active": dict(res.active_constraints),
            "stationarity": res.stationarity,
            "wall [s]": time.perf_counter() - t0,
        }
    )
pd.DataFrame(rows).set_index("run")

# %%
fig, ax = plt.subplots(figsize=(5.5, 5.5), constrained_layout=True)
ax.add_patch(plt.Circle(center, radius, color="C3", alpha=0.25, label="keep-out disc"))
start_path = car.rollout(x0_car, u0_car)
ax.plot(start_path[:, 0], start_path[:, 1], ":", color="0.5", label="initial plan")
for (label, res), style in zip(runs.items(), ["--", "-", "-.", ":"], strict=False):
    ax.plot(res.x[:, 0], res.x[:, 1], style, lw=2, label=label)
ax.plot(*x0_car[:2], "ko")
ax.plot(0.9, 0.9, "k*", ms=12)
ax.set_aspect("equal")
ax.set_xlim(0, 1)
ax.set_ylim(0, 1)
ax.set_title("unicycle, speed <= 0.08, turn rate <= 0.3")
ax.legend(fontsize=8, loc="upper left")
plt.show()

# %% [markdown]
# The constrained runs end outside the disc with every speed and turn rate within its limit,
# and the result names the constraints that are active at the plan. The same setting drives
# GP-PTO and Ergodic-GP: `aippms run gp-pto -O descent=constrained -O solver=piqp` (or
# `GPPTOPlanner(descent="constrained", solver="piqp")`): there it removes the line-search
# failures that end most replans of the paper's method, at the price of a QP per iteration
# (BENCHMARKS.md has the measured share of failures, variance reduction and plan times).
#
# **Summary.** All backends return the same unconstrained direction and the same optimisation
# run; Riccati is the fastest at every horizon here and stays the default. The QP backends are
# the way to put inequality constraints in the descent problem: box, linear rows and the speed
# ball (native in Clarabel and cvxpy, a polygon in OSQP, CasADi and PIQP), and with them the
# constrained descent of section 6.
