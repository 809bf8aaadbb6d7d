"""Source of the notebooks in this folder: ``python notebooks/_build.py`` rewrites them.

Every ``*.ipynb`` here is written from the cells below, with no outputs and stable cell ids, so that
a review reads this file and the committed notebooks carry no stale results. Edit the cells here,
not in Jupyter: ``tests/test_notebooks.py`` checks that the committed notebooks are exactly what
this script writes, that they hold no outputs, and that each one executes.

Each notebook is a list of ``(kind, text)`` cells, ``kind`` being ``"md"`` or ``"code"``.
"""

from __future__ import annotations

import sys
from pathlib import Path
from textwrap import dedent

import nbformat

HERE = Path(__file__).resolve().parent
KERNELSPEC = {"name": "python3", "display_name": "Python 3 (ipykernel)", "language": "python"}

# indented like the cell texts it is appended to (each cell is dedented as a whole)
SMALL_SWITCH = """
        # AIPPMS_NOTEBOOK_SMALL=1 (set by the test suite) shrinks every size below; the defaults
        # run in about a minute on a laptop.
        SMALL = os.environ.get("AIPPMS_NOTEBOOK_SMALL", "0") == "1"
"""

# =================================================================================================
# solver_comparison.ipynb
# =================================================================================================

SOLVER_COMPARISON = [
    (
        "md",
        r"""
        # Solver comparison: one descent-direction problem, five backends

        Every iteration of GP-PTO's trajectory optimiser (`aippms_opt.optim.optimize`) finds a
        descent direction $(z, v)$ by solving a time-varying linear-quadratic (LQ) problem

        $$\min_{z, v}\ \sum_{t=0}^{T} \big(a_t^\top z_t + \tfrac12 \lVert z_t\rVert^2\big)
          + \sum_{t=0}^{T-1} \big(b_t^\top v_t + \tfrac12 \lVert v_t\rVert^2\big)
          \quad\text{s.t.}\quad z_{t+1} = A_t z_t + B_t v_t,\ z_0 = 0,$$

        where $a_t = \partial J/\partial x_t$ and $b_t = \partial J/\partial u_t$ are the
        objective's gradients and $A_t, B_t$ the linearised dynamics.
        `aippms_opt.solvers.solve_lq(problem, solver=...)` solves it with any of five backends
        behind one signature: a Riccati recursion, OSQP, Clarabel, cvxpy and CasADi.

        This notebook

        1. builds real GP-PTO descent problems and checks that every backend returns the same
           direction;
        2. times one solve against the horizon $T$ (a plot);
        3. runs a whole optimisation, and a whole GP-PTO episode, with each backend;
        4. shows what the QP backends add: box bounds on the direction, which the Riccati
           recursion cannot take.

        Timings come from whatever machine runs the notebook; compare the backends with each
        other (same run), not with numbers from elsewhere.
        """,
    ),
    (
        "code",
        """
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
            ControlTerm,
            GoalTerm,
            GPVarianceTerm,
            PTOSettings,
            SingleIntegrator,
            optimize,
        )
        from aippms_opt.planners.gp_pto import initial_plan
        from aippms_opt.problems import RoverProblem
        from aippms_opt.simulate import make_belief, run_episode
        from aippms_opt.solvers import available_solvers, descent_problem, solve_lq, solver_info

        %matplotlib inline
        """
        + SMALL_SWITCH,
    ),
    (
        "md",
        """
        `available_solvers()` lists the backends whose packages import here; `solver_info` says
        what each one can do. Only the QP backends take bounds; only Riccati produces the feedback
        gains $K_t$ itself (for the others the gains come from a Riccati pass on the same
        $A, B, Q, R$: the optimiser's projection step needs them).
        """,
    ),
    (
        "code",
        """
        SOLVERS = available_solvers()
        pd.DataFrame([dataclasses.asdict(solver_info(s)) for s in SOLVERS]).set_index("name")
        """,
    ),
    (
        "md",
        """
        ## The problems: GP-PTO's first plan on a benchmark world

        We take the world of case $b = 60$, $\\sigma_s = 0.5$, seed 0, the planner's belief before
        any reading (the SE prior of the paper), and GP-PTO's objective: the posterior variance
        summed over the 121 lattice points, the goal penalty ($Q_f = 1000$), the control effort
        ($R = 0.1$) and the boundary penalty. For a horizon $T$ the trajectory is GP-PTO's initial
        plan, the constant-speed straight line to the goal with drills at 1/4, 1/2 and 3/4 of it
        (`initial_plan`). The gradients there and the rover's Jacobians (single integrator:
        $A_t = I$, $B_t = I$) define the descent problem (`descent_problem`).
        """,
    ),
    (
        "code",
        """
        facts = RoverProblem(budget=60, sigma_s=0.5, seed=0).make_world().facts
        belief = make_belief()
        dynamics = SingleIntegrator(max_speed=facts.max_speed)


        def gp_pto_objective(drills):
            \"\"\"GP-PTO's objective with the paper's weights (what GPPTOPlanner builds).\"\"\"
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
            \"\"\"GP-PTO's initial controls [T, 2] and drills for this much energy.\"\"\"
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
            \"\"\"The descent problem at the initial plan of horizon T (energy T + 3 drills).\"\"\"
            u, drills = first_plan(T + 3 * facts.drill_cost)
            x = dynamics.rollout(facts.start, u)
            _, a, b = gp_pto_objective(drills).term_values_and_gradient(x, u)
            A, B = dynamics.jacobians(x[:-1], u)
            return descent_problem(a, b, A, B)


        problem = descent_problem_at(51)  # the b = 60 plan: 51 steps and 3 drills
        print(f"T = {problem.T}, n = {problem.n}, m = {problem.m}, bounds: {problem.has_bounds}")
        """,
    ),
    (
        "md",
        """
        ## 1. Agreement

        Solve that problem with every backend and compare with the Riccati solution (a backward
        sweep and a forward rollout: direct, exact up to round-off). Two further checks need no
        reference: the directional derivative $D = \\sum a^\\top z + b^\\top v$ must be negative
        (a descent direction), and because the constraints are homogeneous ($z_0 = 0$), the optimal
        LQ objective equals $D/2$ exactly.
        """,
    ),
    (
        "code",
        """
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
        """,
    ),
    (
        "md",
        """
        ## 2. Time per solve against the horizon

        Each backend caches its set-up per problem shape: OSQP and Clarabel set up the sparse QP
        once and update its vectors, cvxpy builds a DPP-parametrised problem once, CasADi builds a
        `qpsol` Function once. So the first call at a new horizon costs more than the calls after
        it. We time both: the first call, and the median of repeated calls on the same problem,
        which is what the optimiser sees (tens of iterations at one horizon). Wall-clock around
        `solve_lq`, single-threaded BLAS as in the planners.
        """,
    ),
    (
        "code",
        """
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
        """,
    ),
    (
        "code",
        """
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
        """,
    ),
    (
        "md",
        """
        Riccati, the default of every planner, is the cheapest: at these horizons its time is
        mostly fixed per-call overhead. The sparse QP backends grow with $T$ and pay more per
        call; cvxpy adds its canonicalisation layer. The first-call panel shows why the backends
        cache their set-up: building a problem costs several solves.

        ## 3. Effect on a whole optimisation run

        The descent direction is one part of an iteration: the gradient of the GP variance term and
        the Armijo line search (each trial a projection and an objective evaluation) are the same
        for every backend. Run the optimiser on GP-PTO's first plan of the $b = 60$ world with each
        backend, and compare the objective per iteration and the time spent.
        """,
    ),
    (
        "code",
        """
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
        """,
    ),
    (
        "code",
        """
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
        """,
    ),
    (
        "md",
        """
        The runs agree to round-off as long as the directions do. The optimiser's decisions
        (Armijo acceptances, drill proposals) are discrete, so a difference at the level of a
        solver's accuracy could change a step and the runs would part; the column
        `max |x - x_riccati|` shows whether that happened here. The `descent share` column is the
        fraction of the wall time spent building and solving the descent problem: where it is
        small, the backend barely changes the cost of an iteration.

        The same holds for a whole GP-PTO episode: `GPPTOPlanner` takes the backend as a setting
        (`solver=`). A short episode ($b = 30$, 10 iterations per plan) with each one:
        """,
    ),
    (
        "code",
        """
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
        """,
    ),
    (
        "md",
        """
        ## 4. What the QP backends add: box bounds on the direction

        The Riccati recursion solves the equality-constrained problem only. The QP backends also
        take box bounds $v_{\\min} \\le v_t \\le v_{\\max}$ (`descent_problem(..., v_min=,
        v_max=)`), for instance a trust region on the change of the controls. Riccati refuses a
        bounded problem with a `CapabilityError` instead of dropping the bounds silently:
        """,
    ),
    (
        "code",
        """
        delta = float(np.quantile(np.abs(reference.v), 0.8))  # a box that ~20% of the entries exceed
        v_lo = np.full((problem.T, problem.m), -delta)
        v_hi = np.full((problem.T, problem.m), delta)
        bounded = descent_problem(problem.q, problem.r, problem.A, problem.B, v_min=v_lo, v_max=v_hi)
        try:
            solve_lq(bounded, solver="riccati")
        except CapabilityError as exc:
            print("riccati:", exc)
        """,
    ),
    (
        "md",
        """
        Every backend that declares `bounds` solves it. The answers agree to the backends'
        tolerances (OSQP is a first-order method, its default accuracy looser than the interior
        point methods'; CasADi runs OSQP by default, `plugin="osqp"`), every bound holds, and the
        direction is still a descent direction ($D < 0$).

        Clipping the unbounded Riccati direction into the box is feasible too, but it is not the
        bounded optimum: its LQ objective is higher, because the other entries are not re-optimised.
        """,
    ),
    (
        "code",
        """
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
        table["max |v - v_clarabel|"] = [
            np.abs(bounded_solutions[s].v - clarabel.v).max() for s in capable
        ]

        # the naive alternative: clip the unbounded direction, then roll the states out
        v_clip = np.clip(reference.v, v_lo, v_hi)
        z_clip = np.zeros_like(reference.z)
        for t in range(problem.T):
            z_clip[t + 1] = problem.A[t] @ z_clip[t] + problem.B[t] @ v_clip[t]
        print(f"unbounded optimum (Riccati):          {reference.objective:.6f}")
        print(f"clipped Riccati direction:            {bounded.objective(z_clip, v_clip):.6f}")
        print(f"bounded optimum (clarabel):           {clarabel.objective:.6f}")
        table
        """,
    ),
    (
        "code",
        """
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
        """,
    ),
    (
        "md",
        """
        `optimize` itself asks for the unbounded direction (its `PTOSettings` take a backend name
        and options, not bounds); the rover's speed limit enters through the projection's clamp.
        Bounded directions are there for your own iteration through `solve_lq`, with whichever QP
        backend suits: Clarabel for accuracy, OSQP for warm-started repeated solves, CasADi and
        cvxpy to reach their other inner solvers (`solve_lq(..., solver="cvxpy", inner="OSQP")`,
        `solve_lq(..., solver="casadi", plugin="qrqp")`; unknown options are rejected with the list
        of accepted ones).

        **Summary.** All five backends return the same direction and the same optimisation run;
        Riccati is the fastest at every horizon here and stays the default; the QP backends are the
        way to add inequality constraints to the descent problem.
        """,
    ),
]

# =================================================================================================
# sensor_selection.ipynb
# =================================================================================================

SENSOR_SELECTION = [
    (
        "md",
        r"""
        # Sensor selection: greedy perturbation, relaxed MIP, exact enumeration

        The rover reads every point of its path with the spectrometer (noise variance
        $\sigma_s^2$) unless it drills there (an exact reading that costs 3 energy units on top of
        the step). Which points of a fixed path should get the drill so that the summed posterior
        variance at the 121 lattice points,

        $$F(S) = \operatorname{tr}\Sigma_{qq}
                 - \operatorname{tr}\big(\Sigma_{qO}(\Sigma_{OO} + D_S)^{-1}\Sigma_{Oq}\big),$$

        is smallest within the energy budget? `aippms_opt.sensing` states this as one problem type,
        `DrillProblem`, and solves it three ways with `select_drills(problem, method)`:

        * `"greedy"`: the paper's random perturbation (propose a drill at a random point, keep it
          if $F$ drops), followed by a short neighbour refinement;
        * `"relaxed"`: the convex relaxation of the mixed-integer problem, rounded and repaired,
          with a **certified lower bound** on the optimum (`DrillSelection.bound`);
        * `"exact"`: enumeration of every feasible subset, for small instances.

        Two budget rules: a *fixed path* pays its drills from spare energy; the *GP-PTO coupling*
        (`shorten=True`) keeps the longest prefix of the path that the energy left after the
        drills pays for, so once the spare energy is used up each drill costs the last 3 points
        of the path: the trade GP-PTO makes. We compare the achieved trace, the relaxation's bound, the gap and the time
        on small cases against the exact optimum, and then on the path of a GP-PTO episode.
        """,
    ),
    (
        "code",
        """
        import os

        import matplotlib.pyplot as plt
        import numpy as np
        import pandas as pd

        from aippms_opt.errors import ProblemError
        from aippms_opt.plotting import draw_field
        from aippms_opt.problems import RoverProblem, lattice_points
        from aippms_opt.sensing import DrillProblem, count_selections, select_drills, selection_trace
        from aippms_opt.simulate import run_episode

        %matplotlib inline
        """
        + SMALL_SWITCH
        + """
        LATTICE = lattice_points(11)  # the 121 query points
        METHODS = ("greedy", "relaxed", "exact")


        def rover_path(n_points, rng, step=0.08):
            \"\"\"A rover-like path from near (0.1, 0.1) towards (1, 1), its heading wandering.\"\"\"
            p, out = np.array([0.1, 0.1]), []
            for _ in range(n_points):
                to_goal = np.arctan2(*(np.array([1.0, 1.0]) - p)[::-1])
                heading = to_goal + rng.normal(scale=0.7)
                p = np.clip(p + step * np.array([np.cos(heading), np.sin(heading)]), 0.0, 1.0)
                out.append(p)
            return np.array(out)


        def select(problem, method, seed=1, **options):
            \"\"\"select_drills with a fixed generator for the (random) greedy method.\"\"\"
            if method == "greedy":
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
        """,
    ),
    (
        "md",
        """
        ## 1. One instance in detail

        A 14-point path, $\\sigma_s = 0.5$, a fixed path with energy for three drills. Exact
        enumeration visits all feasible subsets (`count_selections`); its `bound` is the optimum
        itself. The relaxation reports two lower bounds in `info` (the convex relaxation's
        Frank-Wolfe certificate and a spectral bound) and keeps the larger.
        """,
    ),
    (
        "code",
        """
        points = rover_path(14, np.random.default_rng(0))
        problem = DrillProblem(points, LATTICE, spec_var=0.5**2, budget=14 + 3 * 3.0)
        print(f"{problem.n_points} points, up to {problem.max_drills} drills, "
              f"{count_selections(problem)} feasible selections, prior trace {problem.prior_trace:.2f}")

        chosen = {m: select(problem, m) for m in METHODS}
        relaxed_info = chosen["relaxed"].info
        print(f"relaxation bound {relaxed_info['bound_relaxation']:.3f}, "
              f"spectral bound {relaxed_info['bound_spectral']:.3f}")
        pd.DataFrame([as_row(s) for s in chosen.values()]).set_index("method")
        """,
    ),
    (
        "md",
        """
        The picture: the posterior variance after the readings each selection plans (a GP's
        variance does not depend on the values read, so this is known before the rover moves).
        """,
    ),
    (
        "code",
        """
        GRID = lattice_points(61)


        def planned_variance(problem, drills):
            \"\"\"Posterior variance on GRID after a selection's readings (a drill replaces one).\"\"\"
            noise = np.full(problem.n_keep(len(drills)), problem.spec_var)
            noise[list(drills)] = problem.drill_var
            X = problem.points[: len(noise)]
            _, var = problem.belief.conditioned(X, np.zeros(len(X)), noise).predict(GRID)
            return var


        def show_selections(problem, selections, title=""):
            fig, axes = plt.subplots(1, len(selections), figsize=(3.3 * len(selections), 3.5),
                                     constrained_layout=True)
            for ax, (label, drills) in zip(np.atleast_1d(axes), selections.items(), strict=True):
                im = draw_field(ax, planned_variance(problem, drills), 61, cmap="magma", vmin=0, vmax=1,
                                title=f"{label}: F = {selection_trace(problem, drills):.3f}")
                kept = problem.points[: problem.n_keep(len(drills))]
                ax.plot(*problem.points.T, ":", color="0.7")
                ax.plot(*kept.T, "-", color="#ff3fa4", lw=2)
                if drills:
                    ax.plot(*problem.points[list(drills)].T, "o", color="#1fbf3f", mec="k", ms=8)
            fig.colorbar(im, ax=axes, shrink=0.8, label="posterior variance")
            fig.suptitle(title)
            plt.show()


        show_selections(problem, {m: s.drills for m, s in chosen.items()},
                        "fixed 14-point path, sigma_s = 0.5 (green: drills)")
        """,
    ),
    (
        "md",
        """
        ## 2. Small cases against the exact optimum

        Paths of several lengths, three noise levels, both budget rules. With the exact optimum
        known, the *true* excess of a method is its trace minus the optimum; the relaxation's
        *certified* gap (its trace minus its bound) is what it can prove without enumeration.
        """,
    ),
    (
        "code",
        """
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
                    p = DrillProblem(path, LATTICE, spec_var=sigma**2, budget=budget, shorten=shorten)
                    keys = {"rule": rule, "N": n_points, "sigma_s": sigma, "subsets": count_selections(p)}
                    rows += [as_row(select(p, m), **keys) for m in METHODS]
        cases = pd.DataFrame(rows)
        optimum = cases[cases["method"] == "exact"].set_index(["rule", "N", "sigma_s"])["trace"]
        cases["excess over optimum"] = cases["trace"].to_numpy() - optimum.loc[
            list(zip(cases["rule"], cases["N"], cases["sigma_s"], strict=True))
        ].to_numpy()
        relaxed = cases[cases["method"] == "relaxed"]
        print(f"{len(optimum)} cases")
        print("relaxed bound <= exact optimum in every case:",
              bool((relaxed["bound"].to_numpy() <= optimum.to_numpy() + 1e-9).all()))
        print("certified gap >= true excess in every case:",
              bool((relaxed["certified gap"] >= relaxed["excess over optimum"] - 1e-9).all()))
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
        """,
    ),
    (
        "code",
        """
        fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
        for i, m in enumerate(METHODS):
            rows = cases[cases["method"] == m]
            jitter = np.random.default_rng(i).uniform(-0.15, 0.15, len(rows))
            axes[0].plot(i + jitter, rows["excess over optimum"], "o", mfc="none", label=m)
            axes[1].loglog(rows["subsets"], rows["time [ms]"], "o", mfc="none", label=m)
        rows = cases[cases["method"] == "relaxed"]
        axes[0].plot(1.35 + 0 * rows["certified gap"], rows["certified gap"], "k_", ms=10,
                     label="relaxed: certified gap")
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
        excess = cases.pivot_table(index=["rule", "N", "sigma_s"], columns="method",
                                   values="excess over optimum")
        excess["optimal drills"] = cases[cases["method"] == "exact"].set_index(
            ["rule", "N", "sigma_s"])["drills"]
        excess.round(4)
        """,
    ),
    (
        "md",
        """
        What to read here. The `optimal` column counts the cases where a method found the
        optimum; where it did not, the excess is what it lost, to be set against traces near
        100. The relaxation's certified gap is an upper bound on its true excess (checked
        above) and is loose where the drill's exactness makes the relaxation weak (see the module
        docstring of `aippms_opt.sensing.relaxed`): a bound that is honest rather than tight.
        The `optimal drills` column shows the structure of good selections: they often sit at or
        near the ends of a path, which have the fewest neighbouring readings; and with the GP-PTO
        coupling a drill beyond the free ones costs three spectrometer readings, a trade that
        rarely pays on short paths. In time, the relaxation
        pays a conic solve per selection, and exact enumeration grows with the number of subsets:
        cheap while that number is small, impossible soon after.

        ## 3. Beyond enumeration

        A 40-point fixed path with energy for five drills has more selections than
        `select_exact` will enumerate by default; it says so, and names the alternatives. The
        relaxation still gives a proven bound, so the greedy answer can be judged without the
        optimum.
        """,
    ),
    (
        "code",
        """
        big = DrillProblem(rover_path(40, np.random.default_rng(3)), LATTICE, spec_var=1.0,
                           budget=40 + 5 * 3.0)
        print(f"{count_selections(big)} feasible selections")
        try:
            select_drills(big, "exact")
        except ProblemError as exc:
            print("exact:", exc)
        greedy_big = select(big, "greedy")
        relaxed_big = select(big, "relaxed", solver="frank-wolfe")
        print(f"greedy trace {greedy_big.trace:.3f}, relaxed trace {relaxed_big.trace:.3f}, "
              f"proven optimum >= {relaxed_big.bound:.3f}: greedy is within "
              f"{greedy_big.trace - relaxed_big.bound:.3f} of the best possible selection")
        """,
    ),
    (
        "md",
        """
        `solver="frank-wolfe"` solves the same relaxation with numpy and an LP per step instead of
        a conic solver (cvxpy with Clarabel, the default); its bound is certified the same way. On
        long paths it is far faster: the conic problem has a semidefinite cone of side about twice
        the path length, and on a 51-point path (the longer episode below) it takes minutes where
        Frank-Wolfe takes about a second.

        ## 4. On a full GP-PTO episode

        GP-PTO chooses its drills online, by the same random perturbation inside its trajectory
        optimiser, against the belief it has at each step. Afterwards, on the path it actually
        drove, we can ask what the best drill placement would have been. Because a GP's variance
        does not depend on the values read, $F$ of the executed readings is known exactly, and the
        hindsight problem is the GP-PTO coupling on that path with the episode's budget.

        (One bias to keep in mind: a selection with fewer drills than GP-PTO used could have
        driven further than the executed path, which this problem cannot know; it favours
        drilling slightly.)
        """,
    ),
    (
        "code",
        """
        BUDGETS = (30,) if SMALL else (30, 60)
        rows, paths = [], {}
        for budget in BUDGETS:
            world = RoverProblem(budget=budget, sigma_s=1.0, seed=0)
            facts = world.make_world().facts
            record = run_episode(world, "gp-pto", planner_settings={"max_iters": 10})
            path = record.trajectory[1:]  # row 0 is the start, which is not read
            online = tuple(d - 1 for d in record.drills)
            p = DrillProblem(path, facts.lattice, spec_var=facts.spectrometer.noise_var,
                             budget=budget, shorten=True)
            keys = {"budget": budget, "N": p.n_points, "subsets": count_selections(p)}
            rows.append({**keys, "method": "no drill", "drills": (), "trace": selection_trace(p, ())})
            rows.append({**keys, "method": "GP-PTO online", "drills": online,
                         "trace": selection_trace(p, online)})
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
        """,
    ),
    (
        "code",
        """
        p, picks = paths[BUDGETS[0]]
        show_selections(p, picks, f"GP-PTO's executed path, b = {BUDGETS[0]}, sigma_s = 1 "
                        "(dotted: points a selection cannot afford)")
        """,
    ),
    (
        "md",
        """
        GP-PTO's online drills are compared here with selections made in hindsight on the same
        path: the online choice had to be made before the rest of the path was known, so matching
        the hindsight optimum is not expected. Where enumeration is out of reach (the longer
        episode), the relaxation's bound still tells how much any placement could gain.
        """,
    ),
]

# =================================================================================================
# custom_objectives.ipynb
# =================================================================================================

CUSTOM_OBJECTIVES = [
    (
        "md",
        r"""
        # Custom objectives and dynamics

        GP-PTO minimises a sum of objective terms over the trajectories of a dynamics model, with
        `aippms_opt.optim.optimize`. Both are open: a term is anything with a value and a gradient,
        a model anything with a transition and Jacobians. This notebook builds

        1. a **hazard region** to avoid, as a new `ObjectiveTerm` with an analytic gradient (and
           the same term as a one-line CasADi expression, differentiated automatically);
        2. a **weighting of cells**: a region of interest whose uncertainty counts six times as
           much;
        3. a **new dynamics model**: a car-like rover that steers instead of moving sideways;
        4. a **full episode** with them, through a short `Planner` subclass that replans after
           every step the way GP-PTO does,

        and shows the trajectories.
        """,
    ),
    (
        "code",
        """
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

        %matplotlib inline
        """
        + SMALL_SWITCH
        + """
        ITERS = 40 if SMALL else 100  # optimiser iterations of the single plans below
        BUDGET = 30 if SMALL else 40
        world = RoverProblem(budget=BUDGET, sigma_s=0.5, seed=1)
        facts = world.make_world().facts
        belief = make_belief()  # the prior: no reading yet
        rover = SingleIntegrator(max_speed=facts.max_speed)


        def gp_pto_terms(facts, belief, drills=()):
            \"\"\"GP-PTO's objective (paper weights) in a world: variance, goal, control, boundary.\"\"\"
            return (
                GPVarianceTerm(belief, facts.lattice, noise_var=facts.spectrometer.noise_var,
                               drills=drills, drill_var=facts.drill.noise_var)
                + GoalTerm(facts.goal, Q_f=1000.0)
                + ControlTerm(R=0.1)
                + BoundaryTerm(*facts.bounds, c=1e5)
            )


        u_init, drills = initial_plan(facts.start, facts.goal, facts.budget, (0.25, 0.5, 0.75),
                                      step_cost=facts.step_cost, drill_cost=facts.drill_cost,
                                      max_speed=facts.max_speed)
        print(f"start {np.round(facts.start, 3)}, goal {facts.goal}, horizon {len(u_init)}, "
              f"drills at states {drills}")
        """,
    ),
    (
        "md",
        r"""
        ## 1. A new term: a hazard region

        A disc of radius $r$ around $c$ that the rover should stay out of, as a smooth penalty on
        every state inside it:

        $$J_{\text{hazard}} = w \sum_t \max\big(0,\ r^2 - \lVert p_t - c\rVert^2\big)^2 .$$

        An `ObjectiveTerm` subclass sets a unique `name` (the optimiser's history is keyed by it),
        optionally a `lower_bound` (lets the line search skip expensive terms), and implements
        `value` and `gradient` for states `x [T+1, n]` and controls `u [T, m]`. Positions are
        the first two state entries, so the same term works for any model below.
        """,
    ),
    (
        "code",
        """
        class HazardTerm(ObjectiveTerm):
            \"\"\"w * sum_t max(0, r^2 - |p_t - c|^2)^2 over the positions p_t = x[t, :2].\"\"\"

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
        print(f"max |analytic - central difference| = {np.abs(gx - fx).max():.2e} "
              f"(largest entry {np.abs(gx).max():.2f})")
        print(f"max |analytic - CasADi AD|          = {np.abs(gx - gx_ad).max():.2e}")
        """,
    ),
    (
        "md",
        """
        Terms add with `+` into an `Objective`. Optimise GP-PTO's first plan with and without the
        hazard (same start, drills fixed at the initial plan's):
        """,
    ),
    (
        "code",
        """
        # "expand" starts each line search near the last accepted step: fewer evaluations
        settings = PTOSettings(max_iters=ITERS, line_search="expand")
        plain = optimize(rover, gp_pto_terms(facts, belief, drills), facts.start, u_init, settings)
        avoid = optimize(rover, gp_pto_terms(facts, belief, drills) + hazard, facts.start, u_init, settings)


        def closest_approach(x):
            return float(np.min(np.linalg.norm(x[:, :2] - np.asarray(CENTRE), axis=1)))


        for label, res in (("GP-PTO objective", plain), ("+ hazard", avoid)):
            terms = ", ".join(f"{k} {v:.2f}" for k, v in res.terms.items())
            print(f"{label:17s} closest approach {closest_approach(res.x):.3f} (radius {RADIUS}); {terms}")
        """,
    ),
    (
        "md",
        """
        ## 2. A weighting of cells: a region of interest

        `GPVarianceTerm` sums the posterior variance over any set of query points. To weight some
        cells more, add a second variance term over just those cells, scaled with `WeightedTerm`
        (renamed, since names are unique): the objective then sums $w_j \\operatorname{var}_j$ with
        $w_j = 1 + 5$ inside the region and $1$ outside. Here the region is the lower-right
        corner, away from the straight path.
        """,
    ),
    (
        "code",
        """
        ROI = (0.6, 1.0, 0.0, 0.4)  # x from, x to, y from, y to


        def region_cells(facts):
            x, y = facts.lattice.T
            return facts.lattice[(x >= ROI[0]) & (x <= ROI[1]) & (y >= ROI[2]) & (y <= ROI[3])]


        def region_term(facts, belief, drills=()):
            \"\"\"Five times more weight on the variance of the cells in ROI: a second variance term.\"\"\"
            variance = GPVarianceTerm(belief, region_cells(facts), drills=drills,
                                      noise_var=facts.spectrometer.noise_var,
                                      drill_var=facts.drill.noise_var)
            return WeightedTerm(variance, 5.0, name="roi")


        print(f"{len(region_cells(facts))} of {len(facts.lattice)} cells in the region")
        objective = gp_pto_terms(facts, belief, drills) + hazard + region_term(facts, belief, drills)
        both = optimize(rover, objective, facts.start, u_init, settings)
        """,
    ),
    (
        "code",
        """
        GRID = lattice_points(61)


        def planned_variance(x, drills):
            \"\"\"Posterior variance on GRID after the plan's readings (x[1:]; drills exact).\"\"\"
            noise = np.full(len(x) - 1, facts.spectrometer.noise_var)
            noise[[d - 1 for d in drills]] = facts.drill.noise_var
            _, var = belief.conditioned(x[1:, :2], np.zeros(len(x) - 1), noise).predict(GRID)
            return var


        def decorate(ax, roi=False):
            ax.add_patch(Circle(CENTRE, RADIUS, fill=False, ec="red", lw=2, ls="--"))
            if roi:
                ax.add_patch(Rectangle((ROI[0], ROI[2]), ROI[1] - ROI[0], ROI[3] - ROI[2],
                                       fill=False, ec="cyan", lw=2))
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
        """,
    ),
    (
        "md",
        r"""
        ## 3. A new dynamics model: a car-like rover

        The paper's rover is a single integrator (it moves in any direction up to 0.1 per step).
        A car-like rover has a heading $\theta$ and steers: state $[p_x, p_y, \theta]$, control
        $[s, \delta]$ (speed and steering angle), wheelbase $L$,

        $$p^+ = p + h s\,[\cos\theta, \sin\theta],\qquad \theta^+ = \theta + h \frac{s}{L}\tan\delta,$$

        with $0 \le s \le 0.1$ (forward only, the benchmark's speed limit) and
        $|\delta| \le 0.6$. A `Dynamics` subclass implements `transition` (batched numpy),
        `clamp_control` (the actuator limits) and either `jacobians` or `symbolic`: a CasADi
        expression of the same map, from which the Jacobians come by automatic differentiation.
        (`CasadiDynamics(builder, n, m)` builds a model from the expression alone; it is shorter
        but slower in the projection, which calls the map once per step.)
        """,
    ),
    (
        "code",
        """
        class CarRover(Dynamics):
            \"\"\"Kinematic bicycle: state [px, py, heading], control [speed, steering angle].\"\"\"

            n, m = 3, 2

            def __init__(self, wheelbase=0.15, max_speed=0.1, max_steer=0.6, h=1.0):
                self.L, self.h = wheelbase, h
                self.lo, self.hi = np.array([0.0, -max_steer]), np.array([max_speed, max_steer])

            def transition(self, x, u):
                th, s, steer = x[..., 2], u[..., 0], u[..., 1]
                return np.stack([x[..., 0] + self.h * s * np.cos(th),
                                 x[..., 1] + self.h * s * np.sin(th),
                                 th + self.h * s / self.L * np.tan(steer)], axis=-1)

            def clamp_control(self, u):
                return np.clip(np.asarray(u, dtype=float), self.lo, self.hi)

            def symbolic(self, x, u):
                return ca.vertcat(x[0] + self.h * u[0] * ca.cos(x[2]),
                                  x[1] + self.h * u[0] * ca.sin(x[2]),
                                  x[2] + self.h * u[0] / self.L * ca.tan(u[1]))


        car = CarRover(max_speed=facts.max_speed)

        # the AD Jacobians against central differences of the numpy transition
        xt, ut = np.array([0.3, 0.4, 0.7]), np.array([0.08, 0.2])
        A, B = car.jacobians(xt[None], ut[None])
        eps = 1e-6
        A_fd = np.column_stack([(car.transition(xt + eps * e, ut) - car.transition(xt - eps * e, ut))
                                / (2 * eps) for e in np.eye(3)])
        B_fd = np.column_stack([(car.transition(xt, ut + eps * e) - car.transition(xt, ut - eps * e))
                                / (2 * eps) for e in np.eye(2)])
        print(f"max |A - A_fd| = {np.abs(A[0] - A_fd).max():.1e}, "
              f"max |B - B_fd| = {np.abs(B[0] - B_fd).max():.1e}")
        """,
    ),
    (
        "md",
        """
        Every term above reads positions from state entries 0 and 1 (`GoalTerm`, `BoundaryTerm`,
        `GPVarianceTerm` by default, `HazardTerm` by construction), so the objective carries over
        unchanged. The car starts facing the goal, driving straight at constant speed.
        """,
    ),
    (
        "code",
        """
        heading = float(np.arctan2(*(facts.goal - facts.start)[::-1]))
        x0_car = np.r_[facts.start, heading]
        T = len(u_init)
        speed = min(facts.max_speed, float(np.linalg.norm(facts.goal - facts.start)) / T)
        u_car = np.tile([speed, 0.0], (T, 1))
        car_plan = optimize(car, gp_pto_terms(facts, belief, drills) + hazard, x0_car, u_car, settings)

        fig, ax = plt.subplots(figsize=(5, 5))
        d = car_plan.objective["variance"].drills
        draw_field(ax, planned_variance(car_plan.x, d), 61, title="car-like rover + hazard",
                   cmap="magma", vmin=0, vmax=1)
        ax.plot(*avoid.x.T, "-", color="0.8", lw=1.5, label="single integrator + hazard")
        x = car_plan.x
        ax.plot(x[:, 0], x[:, 1], "-", color="#ff3fa4", lw=2, label="car + hazard")
        ax.quiver(x[::3, 0], x[::3, 1], np.cos(x[::3, 2]), np.sin(x[::3, 2]), color="white",
                  scale=25, width=0.006)
        ax.plot(*x[list(d), :2].T, "o", color="#1fbf3f", mec="k", ms=8)
        decorate(ax)
        ax.legend(loc="upper left", fontsize=8)
        plt.show()
        print(f"closest approach {closest_approach(x):.3f}; largest steering "
              f"{np.abs(car_plan.u[:, 1]).max():.2f} rad; slowest step {car_plan.u[:, 0].min():.3f}")
        """,
    ),
    (
        "md",
        """
        ## 4. A full episode with the custom objective and dynamics

        `GPPTOPlanner` builds its own objective, so to replan with other terms or another model we
        write a small `Planner`: `reset(facts, rng)` at the start of an episode, and
        `plan(state, belief)` after every step, returning a `Plan` of positions and sensors. This
        one does what GP-PTO does, minus the drill perturbation (to stay short): optimise from the
        rest of the last plan over the horizon the energy left pays for, on the current belief.
        The simulator executes the first step, reads the true map, updates the belief, and asks
        again; it enforces the budget and the speed limit whatever the planner does.
        """,
    ),
    (
        "code",
        """
        class CustomPTOPlanner(Planner):
            \"\"\"Replanning trajectory optimisation with extra terms and any position-first model.

            ``extra_terms(facts, belief)`` returns the terms added to GP-PTO's objective at each
            plan, for the world's public facts and the current belief.
            \"\"\"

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
                res = optimize(self.dyn, objective, x0, u0,
                               PTOSettings(max_iters=self.max_iters, line_search="expand"))
                self.u = res.u
                if self.dyn.n > 2:
                    self.heading = float(res.x[1, 2])  # the heading after the step that will run
                return Plan.from_trajectory(res.x[:, :2], step_cost=f.step_cost,
                                            drill_cost=f.drill_cost)
        """,
    ),
    (
        "code",
        """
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
            rows.append({
                "planner": label,
                "steps": len(rec.trajectory) - 1,
                "steps inside hazard": int(inside.sum()),
                "closest approach": closest_approach(rec.trajectory),
                "variance reduction [%]": 100 * rec.metrics["variance_reduction"],
                "final RMSE": rec.metrics["final_rmse"],
                "goal reached": rec.metrics["goal_reached"],
            })
        pd.DataFrame(rows).set_index("planner").round(3)
        """,
    ),
    (
        "md",
        """
        The planner builds every term from its own world's facts (`reset` receives them), so the
        same class runs on any world of the benchmark; it takes the extra terms as a function of
        the facts and the belief because terms on the belief (the region's variance) must be
        rebuilt on the current belief at every plan. A term that depends on neither (the hazard)
        is simply returned each time.

        The hazard is a soft penalty: a state may graze the edge of the disc where the variance
        gain outweighs it (`closest approach` slightly below the radius). For a hard keep-out,
        raise the weight or penalise a disc with a margin. With 10 iterations per plan from a
        straight start the car, which must turn to go anywhere, stays close to its first line;
        more iterations per plan let it explore further at a higher planning cost.

        The executed trajectories over the true map (the rover never sees it; the simulator
        reads it):
        """,
    ),
    (
        "code",
        """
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
        """,
    ),
    (
        "md",
        """
        To use such a planner from the command line or in a sweep, put the class in an importable
        module and register it: `register_planner("custom-pto", CustomPTOPlanner)`, then
        `aippms bench --register custom-pto=mymodule:CustomPTOPlanner --methods custom-pto,gp-pto
        ...` (see `reproduce_paper.ipynb`).
        """,
    ),
]

# =================================================================================================
# reproduce_paper.ipynb
# =================================================================================================

REPRODUCE_PAPER = [
    (
        "md",
        """
        # Reproducing the paper's experiment (reduced)

        The paper compares six methods (GP-PTO, GP-PTO Offline, MCTS-DPW, Ergodic, Ergodic-GP,
        Random) on the Rover Exploration benchmark: 9 cases (budget $b \\in \\{30, 60, 100\\}$,
        spectrometer noise $\\sigma_s \\in \\{0.1, 0.5, 1.0\\}$) times 50 seeded worlds, and
        reports the variance reduction, RMSE and expected improvement against the budget spent,
        the drill placement, and example trajectories.

        The full sweep is one command (resumable: rerun it after an interruption and it skips the
        finished runs; `--workers` processes, or `--scheduler` for a Dask cluster):

        ```bash
        aippms bench --out runs/paper --workers 8
        aippms plot runs/paper            # figures in runs/paper/figures, runs/paper/report.md
        ```

        REPRODUCTION.md in the repository root describes the full reproduction: commands,
        settings, and what to expect. This notebook runs the same machinery through its Python API
        (`aippms_opt.experiments`) on a reduced sweep: fewer methods with cheap settings, two
        budgets, one noise level, two seeds, into a temporary folder. With two seeds nothing
        below is statistically meaningful; it shows what the full sweep produces and how to read
        it.
        """,
    ),
    (
        "code",
        """
        import os
        import tempfile
        from pathlib import Path

        from IPython.display import Image, Markdown, display

        from aippms_opt.experiments import SweepSpec, load_tables, plot_sweep, run_sweep, write_report

        %matplotlib inline
        """
        + SMALL_SWITCH,
    ),
    (
        "md",
        """
        ## The sweep

        A `SweepSpec` is the product methods x budgets x sigmas x seeds; seed $k$ is the same
        world for every method, so methods are compared on identical maps, starts and sensor
        noise. Per-method `options` are planner settings: here far fewer optimiser iterations and
        tree-search iterations than the paper's, to keep the run to about a minute.
        """,
    ),
    (
        "code",
        """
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
        print(f"ran {summary.ran}, skipped {summary.skipped}, failed {len(summary.failed)}, "
              f"{summary.elapsed:.1f} s")
        """,
    ),
    (
        "md",
        """
        The folder holds one JSON record per run (`records/<method>/<case>/seed<k>.json`, the
        episode-record contract), `sweep.json` (what was asked, and every session that worked on
        it), and tidy tables (`table.csv`, `table.parquet`, and long tables for the figures).
        Running the same spec again finds everything done:
        """,
    ),
    (
        "code",
        """
        again = run_sweep(spec, out, workers=1, progress=False)
        print(f"second call: ran {again.ran}, skipped {again.skipped}")
        print(sorted(p.name for p in out.iterdir()))
        """,
    ),
    (
        "md",
        """
        ## The tables

        `load_tables` gives four pandas tables: one row per run (`runs`), the metric histories per
        budget unit (`histories`), the planning times (`plan_times`) and the drills (`drills`).
        """,
    ),
    (
        "code",
        """
        tables = load_tables(out)
        runs = tables.runs
        columns = ["variance_reduction", "final_rmse", "final_trace", "n_drills", "plan_time_mean"]
        (runs[runs["status"] != "error"]
         .groupby(["method", "case"], sort=False)[columns]
         .mean()
         .round(3))
        """,
    ),
    (
        "md",
        """
        ## The paper's figures

        `plot_sweep` writes every figure as a PNG (the same files `aippms plot` writes).
        The example-trajectory figure uses the world given by `example=(budget, sigma_s, seed)`.
        """,
    ),
    (
        "code",
        """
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
        """,
    ),
    (
        "md",
        """
        ## The report

        `write_report` renders the Markdown report of the folder: runs and failures, mean $\\pm$
        std tables per case, a paired comparison against GP-PTO on identical worlds (Wilcoxon
        signed-rank; with two seeds every comparison is a tie, as it should be), planning times,
        and links to the figures.
        """,
    ),
    (
        "code",
        """
        report = write_report(out)
        text = report.read_text()
        display(Markdown(text.split("## Figures")[0]))
        """,
    ),
    (
        "md",
        """
        ## Going further

        * The full comparison: `aippms bench --out runs/paper --workers N` (all six methods, the
          nine cases, 50 seeds; the paper's settings are the defaults), then
          `aippms plot runs/paper`; see REPRODUCTION.md.
        * Other worlds: `--n 21`, `--map-family gp`, `--world p_g=0.9` (`SweepSpec(world=...)`).
        * Your own planner in the same comparison: `--register name=module:Class` (see
          `custom_objectives.ipynb` for a planner class).
        * A sweep folder is resumable and can be shared: `aippms plot` and `load_tables` work on
          any folder `aippms bench` wrote.

        The temporary folder of this notebook is removed below; skip that cell to keep it.
        """,
    ),
    (
        "code",
        """
        import shutil

        shutil.rmtree(out.parent, ignore_errors=True)
        """,
    ),
]

NOTEBOOKS: dict[str, list[tuple[str, str]]] = {
    "solver_comparison": SOLVER_COMPARISON,
    "sensor_selection": SENSOR_SELECTION,
    "custom_objectives": CUSTOM_OBJECTIVES,
    "reproduce_paper": REPRODUCE_PAPER,
}


def build_notebook(cells: list[tuple[str, str]]) -> nbformat.NotebookNode:
    """A notebook of ``cells`` with stable cell ids, no outputs, the python3 kernel."""
    nb = nbformat.v4.new_notebook()
    nb.metadata = {"kernelspec": dict(KERNELSPEC), "language_info": {"name": "python"}}
    for i, (kind, text) in enumerate(cells):
        source = dedent(text).strip("\n")
        if kind == "md":
            cell = nbformat.v4.new_markdown_cell(source)
        elif kind == "code":
            cell = nbformat.v4.new_code_cell(source)
        else:
            raise ValueError(f"cell kind must be 'md' or 'code', got {kind!r}")
        cell.id = f"cell-{i:02d}"
        nb.cells.append(cell)
    nbformat.validate(nb)
    return nb


def build_all() -> dict[str, nbformat.NotebookNode]:
    """Every notebook, by file stem."""
    return {name: build_notebook(cells) for name, cells in NOTEBOOKS.items()}


def main() -> int:
    for name, nb in build_all().items():
        path = HERE / f"{name}.ipynb"
        nbformat.write(nb, path)
        print(f"wrote {path.name} ({len(nb.cells)} cells)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
