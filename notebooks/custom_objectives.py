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
# # Custom objectives and dynamics
#
# GP-PTO minimises a sum of objective terms over the trajectories of a dynamics model, with
# `aippms_opt.optim.optimize`. Both are open: a term is anything with a value and a gradient,
# a model anything with a transition and Jacobians. This notebook builds
#
# 1. a **hazard region** to avoid, as a new `ObjectiveTerm` with an analytic gradient (and
#    the same term as a one-line CasADi expression, differentiated automatically);
# 2. a **weighting of cells**: a region of interest whose uncertainty counts six times as
#    much;
# 3. a **new dynamics model**: a car-like rover that steers instead of moving sideways;
# 4. a **full episode** with them, through a short `Planner` subclass that replans after
#    every step the way GP-PTO does,
#
# and shows the trajectories.

# %%
import os

import casadi as ca
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.patches import Circle, Rectangle

from aippms_opt.optim import (
    BoundaryTerm,
    CasadiTerm,
    ControlTerm,
    Dynamics,
    GoalTerm,
    GPVarianceTerm,
    ObjectiveTerm,
    PTOSettings,
    SingleIntegrator,
    WeightedTerm,
    central_difference,
    optimize,
)
from aippms_opt.planners import Plan, Planner
from aippms_opt.planners.gp_pto import initial_plan
from aippms_opt.plotting import draw_field, draw_path, plot_episode
from aippms_opt.problems import RoverProblem, lattice_points
from aippms_opt.simulate import make_belief, run_episode

# %matplotlib inline

# AIPPMS_NOTEBOOK_SMALL=1 (set by the test suite) shrinks every size below; the defaults
# run in about a minute on a laptop.
SMALL = os.environ.get("AIPPMS_NOTEBOOK_SMALL", "0") == "1"

ITERS = 40 if SMALL else 100  # optimiser iterations of the single plans below
BUDGET = 30 if SMALL else 40
world = RoverProblem(budget=BUDGET, sigma_s=0.5, seed=1)
facts = world.make_world().facts
belief = make_belief()  # the prior: no reading yet
rover = SingleIntegrator(max_speed=facts.max_speed)


def gp_pto_terms(facts, belief, drills=()):
    """GP-PTO's objective (paper weights) in a world: variance, goal, control, boundary."""
    return (
        GPVarianceTerm(
            belief,
            facts.lattice,
            noise_var=facts.spectrometer.noise_var,
            drills=drills,
            drill_var=facts.drill.noise_var,
        )
        + GoalTerm(facts.goal, Q_f=1000.0)
        + ControlTerm(R=0.1)
        + BoundaryTerm(*facts.bounds, c=1e5)
    )


u_init, drills = initial_plan(
    facts.start,
    facts.goal,
    facts.budget,
    (0.25, 0.5, 0.75),
    step_cost=facts.step_cost,
    drill_cost=facts.drill_cost,
    max_speed=facts.max_speed,
)
print(
    f"start {np.round(facts.start, 3)}, goal {facts.goal}, horizon {len(u_init)}, "
    f"drills at states {drills}"
)


# %% [markdown]
# ## 1. A new term: a hazard region
#
# A disc of radius $r$ around $c$ that the rover should stay out of, as a smooth penalty on
# every state inside it:
#
# $$J_{\text{hazard}} = w \sum_t \max\big(0,\ r^2 - \lVert p_t - c\rVert^2\big)^2 .$$
#
# An `ObjectiveTerm` subclass sets a unique `name` (the optimiser's history is keyed by it),
# optionally a `lower_bound` (lets the line search skip expensive terms), and implements
# `value` and `gradient` for states `x [T+1, n]` and controls `u [T, m]`. Positions are
# the first two state entries, so the same term works for any model below.


# %%
class HazardTerm(ObjectiveTerm):
    """w * sum_t max(0, r^2 - |p_t - c|^2)^2 over the positions p_t = x[t, :2]."""

    lower_bound = 0.0

    def __init__(self, centre, radius, weight=1e5, name="hazard"):
        self.c = np.asarray(centre, dtype=float)
        self.r2, self.w, self.name = float(radius) ** 2, float(weight), name

    def _depth(self, x):
        diff = x[:, :2] - self.c
        return diff, np.maximum(0.0, self.r2 - np.sum(diff**2, axis=1))

    def value(self, x, u):
        _, s = self._depth(x)
        return float(self.w * np.sum(s**2))

    def gradient(self, x, u):
        diff, s = self._depth(x)
        gx = np.zeros_like(x)
        gx[:, :2] = -4.0 * self.w * s[:, None] * diff
        return gx, np.zeros_like(u)


CENTRE, RADIUS = (0.5, 0.56), 0.16
hazard = HazardTerm(CENTRE, RADIUS)


# the same term as a CasADi expression: exact gradient by automatic differentiation
def hazard_expression(x, u):
    d2 = (x[:, 0] - CENTRE[0]) ** 2 + (x[:, 1] - CENTRE[1]) ** 2
    return 1e5 * ca.sumsqr(ca.fmax(0, RADIUS**2 - d2))


hazard_ad = CasadiTerm(hazard_expression, name="hazard")

# check both on the initial straight line, which crosses the disc
x_line = rover.rollout(facts.start, u_init)
gx, gu = hazard.gradient(x_line, u_init)
fx, fu = central_difference(hazard.value, x_line, u_init, eps=1e-7)
v_ad, gx_ad, _ = hazard_ad.value_and_gradient(x_line, u_init)
print(f"value {hazard.value(x_line, u_init):.4f} (CasADi {v_ad:.4f})")
print(
    f"max |analytic - central difference| = {np.abs(gx - fx).max():.2e} "
    f"(largest entry {np.abs(gx).max():.2f})"
)
print(f"max |analytic - CasADi AD|          = {np.abs(gx - gx_ad).max():.2e}")

# %% [markdown]
# Terms add with `+` into an `Objective`. Optimise GP-PTO's first plan with and without the
# hazard (same start, drills fixed at the initial plan's):

# %%
# "expand" starts each line search near the last accepted step: fewer evaluations
settings = PTOSettings(max_iters=ITERS, line_search="expand")
plain = optimize(rover, gp_pto_terms(facts, belief, drills), facts.start, u_init, settings)
avoid = optimize(rover, gp_pto_terms(facts, belief, drills) + hazard, facts.start, u_init, settings)


def closest_approach(x):
    return float(np.min(np.linalg.norm(x[:, :2] - np.asarray(CENTRE), axis=1)))


for label, res in (("GP-PTO objective", plain), ("+ hazard", avoid)):
    terms = ", ".join(f"{k} {v:.2f}" for k, v in res.terms.items())
    print(f"{label:17s} closest approach {closest_approach(res.x):.3f} (radius {RADIUS}); {terms}")

# %% [markdown]
# ## 2. A weighting of cells: a region of interest
#
# `GPVarianceTerm` sums the posterior variance over any set of query points. To weight some
# cells more, add a second variance term over just those cells, scaled with `WeightedTerm`
# (renamed, since names are unique): the objective then sums $w_j \operatorname{var}_j$ with
# $w_j = 1 + 5$ inside the region and $1$ outside. Here the region is the lower-right
# corner, away from the straight path.

# %%
ROI = (0.6, 1.0, 0.0, 0.4)  # x from, x to, y from, y to


def region_cells(facts):
    x, y = facts.lattice.T
    return facts.lattice[(x >= ROI[0]) & (x <= ROI[1]) & (y >= ROI[2]) & (y <= ROI[3])]


def region_term(facts, belief, drills=()):
    """Five times more weight on the variance of the cells in ROI: a second variance term."""
    variance = GPVarianceTerm(
        belief,
        region_cells(facts),
        drills=drills,
        noise_var=facts.spectrometer.noise_var,
        drill_var=facts.drill.noise_var,
    )
    return WeightedTerm(variance, 5.0, name="roi")


print(f"{len(region_cells(facts))} of {len(facts.lattice)} cells in the region")
objective = gp_pto_terms(facts, belief, drills) + hazard + region_term(facts, belief, drills)
both = optimize(rover, objective, facts.start, u_init, settings)

# %%
GRID = lattice_points(61)


def planned_variance(x, drills):
    """Posterior variance on GRID after the plan's readings (x[1:]; drills exact)."""
    noise = np.full(len(x) - 1, facts.spectrometer.noise_var)
    noise[[d - 1 for d in drills]] = facts.drill.noise_var
    _, var = belief.conditioned(x[1:, :2], np.zeros(len(x) - 1), noise).predict(GRID)
    return var


def decorate(ax, roi=False):
    ax.add_patch(Circle(CENTRE, RADIUS, fill=False, ec="red", lw=2, ls="--"))
    if roi:
        ax.add_patch(
            Rectangle(
                (ROI[0], ROI[2]), ROI[1] - ROI[0], ROI[3] - ROI[2], fill=False, ec="cyan", lw=2
            )
        )
    ax.plot(*facts.goal, "*", color="gold", mec="k", ms=14)


plans = {"GP-PTO objective": plain, "+ hazard": avoid, "+ hazard + region x6": both}
fig, axes = plt.subplots(1, 3, figsize=(12, 4), constrained_layout=True)
for ax, (label, res) in zip(axes, plans.items(), strict=True):
    d = res.objective["variance"].drills
    im = draw_field(ax, planned_variance(res.x, d), 61, title=label, cmap="magma", vmin=0, vmax=1)
    ax.plot(*res.x[:, :2].T, "-", color="#ff3fa4", lw=2)
    ax.plot(*res.x[list(d), :2].T, "o", color="#1fbf3f", mec="k", ms=8)
    decorate(ax, roi=label.endswith("x6"))
fig.colorbar(im, ax=axes, shrink=0.8, label="posterior variance after the plan")
fig.suptitle("planned trajectories (red: hazard, cyan: region of interest, green: drills)")
plt.show()


# %% [markdown]
# ## 3. A new dynamics model: a car-like rover
#
# The paper's rover is a single integrator (it moves in any direction up to 0.1 per step).
# A car-like rover has a heading $\theta$ and steers: state $[p_x, p_y, \theta]$, control
# $[s, \delta]$ (speed and steering angle), wheelbase $L$,
#
# $$p^+ = p + h s\,[\cos\theta, \sin\theta],\qquad \theta^+ = \theta + h \frac{s}{L}\tan\delta,$$
#
# with $0 \le s \le 0.1$ (forward only, the benchmark's speed limit) and
# $|\delta| \le 0.6$. A `Dynamics` subclass implements `transition` (batched numpy),
# `clamp_control` (the actuator limits) and either `jacobians` or `symbolic`: a CasADi
# expression of the same map, from which the Jacobians come by automatic differentiation.
# (`CasadiDynamics(builder, n, m)` builds a model from the expression alone; it is shorter
# but slower in the projection, which calls the map once per step.)


# %%
class CarRover(Dynamics):
    """Kinematic bicycle: state [px, py, heading], control [speed, steering angle]."""

    n, m = 3, 2

    def __init__(self, wheelbase=0.15, max_speed=0.1, max_steer=0.6, h=1.0):
        self.L, self.h = wheelbase, h
        self.lo, self.hi = np.array([0.0, -max_steer]), np.array([max_speed, max_steer])

    def transition(self, x, u):
        th, s, steer = x[..., 2], u[..., 0], u[..., 1]
        return np.stack(
            [
                x[..., 0] + self.h * s * np.cos(th),
                x[..., 1] + self.h * s * np.sin(th),
                th + self.h * s / self.L * np.tan(steer),
            ],
            axis=-1,
        )

    def clamp_control(self, u):
        return np.clip(np.asarray(u, dtype=float), self.lo, self.hi)

    def symbolic(self, x, u):
        return ca.vertcat(
            x[0] + self.h * u[0] * ca.cos(x[2]),
            x[1] + self.h * u[0] * ca.sin(x[2]),
            x[2] + self.h * u[0] / self.L * ca.tan(u[1]),
        )


car = CarRover(max_speed=facts.max_speed)

# the AD Jacobians against central differences of the numpy transition
xt, ut = np.array([0.3, 0.4, 0.7]), np.array([0.08, 0.2])
A, B = car.jacobians(xt[None], ut[None])
eps = 1e-6
A_fd = np.column_stack(
    [
        (car.transition(xt + eps * e, ut) - car.transition(xt - eps * e, ut)) / (2 * eps)
        for e in np.eye(3)
    ]
)
B_fd = np.column_stack(
    [
        (car.transition(xt, ut + eps * e) - car.transition(xt, ut - eps * e)) / (2 * eps)
        for e in np.eye(2)
    ]
)
print(
    f"max |A - A_fd| = {np.abs(A[0] - A_fd).max():.1e}, "
    f"max |B - B_fd| = {np.abs(B[0] - B_fd).max():.1e}"
)

# %% [markdown]
# Every term above reads positions from state entries 0 and 1 (`GoalTerm`, `BoundaryTerm`,
# `GPVarianceTerm` by default, `HazardTerm` by construction), so the objective carries over
# unchanged. The car starts facing the goal, driving straight at constant speed.

# %%
heading = float(np.arctan2(*(facts.goal - facts.start)[::-1]))
x0_car = np.r_[facts.start, heading]
T = len(u_init)
speed = min(facts.max_speed, float(np.linalg.norm(facts.goal - facts.start)) / T)
u_car = np.tile([speed, 0.0], (T, 1))
car_plan = optimize(car, gp_pto_terms(facts, belief, drills) + hazard, x0_car, u_car, settings)

fig, ax = plt.subplots(figsize=(5, 5))
d = car_plan.objective["variance"].drills
draw_field(
    ax,
    planned_variance(car_plan.x, d),
    61,
    title="car-like rover + hazard",
    cmap="magma",
    vmin=0,
    vmax=1,
)
ax.plot(*avoid.x.T, "-", color="0.8", lw=1.5, label="single integrator + hazard")
x = car_plan.x
ax.plot(x[:, 0], x[:, 1], "-", color="#ff3fa4", lw=2, label="car + hazard")
ax.quiver(
    x[::3, 0], x[::3, 1], np.cos(x[::3, 2]), np.sin(x[::3, 2]), color="white", scale=25, width=0.006
)
ax.plot(*x[list(d), :2].T, "o", color="#1fbf3f", mec="k", ms=8)
decorate(ax)
ax.legend(loc="upper left", fontsize=8)
plt.show()
print(
    f"closest approach {closest_approach(x):.3f}; largest steering "
    f"{np.abs(car_plan.u[:, 1]).max():.2f} rad; slowest step {car_plan.u[:, 0].min():.3f}"
)


# %% [markdown]
# ## 4. A full episode with the custom objective and dynamics
#
# `GPPTOPlanner` builds its own objective, so to replan with other terms or another model we
# write a small `Planner`: `reset(facts, rng)` at the start of an episode, and
# `plan(state, belief)` after every step, returning a `Plan` of positions and sensors. This
# one does what GP-PTO does, minus the drill perturbation (to stay short): optimise from the
# rest of the last plan over the horizon the energy left pays for, on the current belief.
# The simulator executes the first step, reads the true map, updates the belief, and asks
# again; it enforces the budget and the speed limit whatever the planner does.


# %%
class CustomPTOPlanner(Planner):
    """Replanning trajectory optimisation with extra terms and any position-first model.

    ``extra_terms(facts, belief)`` returns the terms added to GP-PTO's objective at each
    plan, for the world's public facts and the current belief.
    """

    name = "custom-pto"

    def __init__(self, extra_terms=lambda facts, belief: [], model=None, max_iters=10):
        self.extra_terms, self.model, self.max_iters = extra_terms, model, max_iters

    def reset(self, facts, rng):
        self.facts, self.u = facts, None
        self.dyn = self.model or SingleIntegrator(max_speed=facts.max_speed)
        self.heading = float(np.arctan2(*(facts.goal - facts.start)[::-1]))

    def plan(self, state, belief):
        f = self.facts
        T = int(np.floor(state.budget_left / f.step_cost + 1e-9))
        if T < 1:
            return Plan(())
        pos = np.asarray(state.position, dtype=float)
        x0 = pos if self.dyn.n == 2 else np.r_[pos, self.heading]
        if self.u is not None and len(self.u) > 1:  # warm start: the rest of the last plan
            u0 = np.vstack([self.u[1:], np.zeros((T, self.dyn.m))])[:T]
        elif self.dyn.n == 2:  # straight to the goal
            u0 = np.tile((f.goal - pos) / T, (T, 1))
        else:
            u0 = np.tile([np.linalg.norm(f.goal - pos) / T, 0.0], (T, 1))
        objective = sum(self.extra_terms(f, belief), gp_pto_terms(f, belief))
        res = optimize(
            self.dyn, objective, x0, u0, PTOSettings(max_iters=self.max_iters, line_search="expand")
        )
        self.u = res.u
        if self.dyn.n > 2:
            self.heading = float(res.x[1, 2])  # the heading after the step that will run
        return Plan.from_trajectory(res.x[:, :2], step_cost=f.step_cost, drill_cost=f.drill_cost)


# %%
runs = {
    "gp-pto (built in)": run_episode(world, "gp-pto", planner_settings={"max_iters": 10}),
    "custom: hazard + region": run_episode(
        world, CustomPTOPlanner(lambda facts, belief: [hazard, region_term(facts, belief)])
    ),
    "custom: car + hazard": run_episode(
        world,
        CustomPTOPlanner(lambda facts, belief: [hazard], model=CarRover()),
    ),
}
rows = []
for label, rec in runs.items():
    inside = np.linalg.norm(rec.trajectory - np.asarray(CENTRE), axis=1) < RADIUS
    rows.append(
        {
            "planner": label,
            "steps": len(rec.trajectory) - 1,
            "steps inside hazard": int(inside.sum()),
            "closest approach": closest_approach(rec.trajectory),
            "variance reduction [%]": 100 * rec.metrics["variance_reduction"],
            "final RMSE": rec.metrics["final_rmse"],
            "goal reached": rec.metrics["goal_reached"],
        }
    )
pd.DataFrame(rows).set_index("planner").round(3)

# %% [markdown]
# The planner builds every term from its own world's facts (`reset` receives them), so the
# same class runs on any world of the benchmark; it takes the extra terms as a function of
# the facts and the belief because terms on the belief (the region's variance) must be
# rebuilt on the current belief at every plan. A term that depends on neither (the hazard)
# is simply returned each time.
#
# The hazard is a soft penalty: a state may graze the edge of the disc where the variance
# gain outweighs it (`closest approach` slightly below the radius). For a hard keep-out,
# raise the weight or penalise a disc with a margin. With 10 iterations per plan from a
# straight start the car, which must turn to go anywhere, stays close to its first line;
# more iterations per plan let it explore further at a higher planning cost.
#
# The executed trajectories over the true map (the rover never sees it; the simulator
# reads it):

# %%
fig, axes = plt.subplots(1, 3, figsize=(12, 4), constrained_layout=True)
for ax, (label, rec) in zip(axes, runs.items(), strict=True):
    n = rec.true_map.shape[0]
    draw_field(ax, rec.true_map.ravel(), n, title=label, cmap="viridis", vmin=0)
    draw_path(ax, rec)
    decorate(ax, roi="region" in label)
plt.show()

fig = plot_episode(runs["custom: hazard + region"])
for ax in fig.axes[1:3]:
    decorate(ax, roi=True)
plt.show()

# %% [markdown]
# To use such a planner from the command line or in a sweep, put the class in an importable
# module and register it: `register_planner("custom-pto", CustomPTOPlanner)`, then
# `aippms bench --register custom-pto=mymodule:CustomPTOPlanner --methods custom-pto,gp-pto
# ...` (see `reproduce_paper.ipynb`).
