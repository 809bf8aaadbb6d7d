"""What a sweep runs: the methods, the cases, the trials, and the tasks they expand into.

A sweep is the product (method x budget x sigma_s x seed). Each element is a :class:`Task` whose
record lives at a stable path, ``DIR/records/<method>/b<budget>_s<sigma>/seed<k>.json``, so that a
rerun of the same command finds what is already done. Trial ``k`` uses seed ``k`` for every method:
all methods run on identical worlds.

A task carries its planner as a ``"module:Class"`` path (the registry entry at the time the sweep
was built), so a planner registered with :func:`aippms_opt.planners.register_planner` in the parent
process reaches worker processes and Dask workers too, as long as its module is importable there.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from aippms_opt.errors import AippmsError, PlannerError, ProblemError
from aippms_opt.problems import BUDGETS, SIGMAS, TRIALS, BenchmarkCase, RoverProblem

__all__ = [
    "PAPER_METHODS",
    "SweepSpec",
    "Task",
    "case_name",
    "record_path",
    "planner_target",
    "check_solver_setting",
]

#: The six methods of the paper, in the order of its tables.
PAPER_METHODS: tuple[str, ...] = (
    "gp-pto",
    "gp-pto-offline",
    "mcts-dpw",
    "ergodic",
    "ergodic-gp",
    "random",
)

_SAFE_NAME = re.compile(r"^[a-z0-9][a-z0-9._+-]*$")


def case_name(budget: float, sigma_s: float) -> str:
    """The folder name of a case, e.g. ``"b60_s0.5"`` (the name of :class:`BenchmarkCase`)."""
    return BenchmarkCase(budget, sigma_s, 1).name


def planner_target(name: str) -> str:
    """The ``"module:Class"`` registry path of planner ``name``; raises for unknown names."""
    from aippms_opt.planners import PLANNERS

    try:
        target = PLANNERS[name]
    except KeyError:
        raise PlannerError(
            f"unknown method {name!r}; known methods: {', '.join(sorted(PLANNERS))} "
            "(register your own with aippms_opt.planners.register_planner)."
        ) from None
    module, _, _ = target.partition(":")
    if module == "__main__" or "<locals>" in target:
        raise PlannerError(
            f"planner {name!r} is defined at {target!r}, which worker processes cannot import; "
            "move the class into an importable module and register it from there."
        )
    return target


def check_solver_setting(method: str, planner: object) -> None:
    """Refuse a planner whose ``settings.solver`` names no installed LQ backend, before any run
    (the planner itself would find out only at its first plan)."""
    from aippms_opt.solvers import available_solvers

    name = getattr(getattr(planner, "settings", None), "solver", None)
    if not isinstance(name, str):
        return
    installed = available_solvers()
    if name.lower() not in installed:
        raise PlannerError(
            f"method {method!r}: solver {name!r} is not an installed LQ backend; installed: "
            f"{', '.join(installed)} (see solver_info and 'aippms methods {method}')."
        )


def _freeze(d: Mapping[str, Any] | None) -> tuple[tuple[str, Any], ...]:
    items = dict(d or {})
    for key, value in items.items():
        try:
            json.dumps(value, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise AippmsError(
                f"setting {key}={value!r} is not a plain JSON value (number, string, bool, list); "
                "sweep settings are stored in sweep.json and must be."
            ) from exc
    return tuple(sorted(items.items()))


@dataclass(frozen=True)
class Task:
    """One run: ``method`` on world ``(budget, sigma_s, seed)`` with the given settings.

    Attributes
    ----------
    method, target
        Registry name and ``"module:Class"`` path of the planner.
    options
        Planner settings as sorted ``(key, value)`` pairs.
    budget, sigma_s, seed
        The world.
    world
        Further :class:`~aippms_opt.problems.RoverProblem` settings as sorted pairs (e.g. ``n``).
    """

    method: str
    target: str
    options: tuple[tuple[str, Any], ...]
    budget: float
    sigma_s: float
    seed: int
    world: tuple[tuple[str, Any], ...] = ()

    @property
    def case(self) -> str:
        return case_name(self.budget, self.sigma_s)

    @property
    def key(self) -> str:
        """``"<method>/<case>/seed<k>"``: unique within a sweep, stable across reruns."""
        return f"{self.method}/{self.case}/seed{self.seed}"

    @property
    def relpath(self) -> Path:
        return Path("records") / self.method / self.case / f"seed{self.seed}.json"

    def problem(self) -> RoverProblem:
        """The world settings of this run."""
        return RoverProblem(
            budget=self.budget, sigma_s=self.sigma_s, seed=self.seed, **dict(self.world)
        )


def record_path(out: str | Path, task: Task) -> Path:
    """Where the record of ``task`` lives under sweep folder ``out``."""
    return Path(out) / task.relpath


def _numbers(label: str, values: Sequence[float], minimum: float, strict: bool) -> tuple:
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ProblemError(f"{label} must be finite numbers, got {v!r}.")
        if v < minimum or (strict and v == minimum):
            raise ProblemError(f"{label} must be {'>' if strict else '>='} {minimum:g}, got {v!r}.")
        out.append(float(v))
    if not out:
        raise ProblemError(f"{label} must not be empty.")
    if len(set(out)) != len(out):
        raise ProblemError(f"{label} contain duplicates: {values!r}.")
    return tuple(out)


@dataclass(frozen=True)
class SweepSpec:
    """A benchmark sweep: every method on every (budget, sigma_s) case for seeds ``0..trials-1``
    (or the given ``seeds``).

    Parameters
    ----------
    methods
        Registry names (see ``aippms methods``), unique, in the order tables and figures show them.
    budgets, sigmas
        The case grid (paper defaults: b in {30, 60, 100}, sigma_s in {0.1, 0.5, 1.0}).
    trials
        Number of seeds per case (>= 1; paper: 50): seeds ``0..trials-1``.
    seeds
        The seeds themselves instead (e.g. ``range(101, 151)``, worlds the methods were not tuned
        on); ``trials`` is then their count. Seeds ``0..k-1`` are stored as ``trials = k``.
    options
        Per-method planner settings ``{method: {key: value}}`` (e.g. fewer iterations).
    world
        Further :class:`~aippms_opt.problems.RoverProblem` settings for every world (e.g.
        ``{"n": 21, "map_family": "gp"}``); budget, sigma_s and seed are the sweep's own.
    """

    methods: tuple[str, ...]
    budgets: tuple[float, ...] = BUDGETS
    sigmas: tuple[float, ...] = SIGMAS
    trials: int = TRIALS
    options: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    world: Mapping[str, Any] = field(default_factory=dict)
    seeds: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        methods = tuple(self.methods)
        if not methods:
            raise PlannerError("a sweep needs at least one method.")
        for m in methods:
            if not isinstance(m, str) or not _SAFE_NAME.match(m):
                raise PlannerError(
                    f"method name {m!r} cannot name a record folder; use lowercase letters, "
                    "digits and . _ + -."
                )
        if len(set(methods)) != len(methods):
            raise PlannerError(f"methods contain duplicates: {list(methods)}.")
        object.__setattr__(self, "methods", methods)
        object.__setattr__(self, "budgets", _numbers("budgets", self.budgets, 0.0, True))
        object.__setattr__(self, "sigmas", _numbers("sigmas", self.sigmas, 0.0, False))
        if self.seeds is not None:
            seeds = tuple(self.seeds)
            bad = [k for k in seeds if isinstance(k, bool) or not isinstance(k, int) or k < 0]
            if bad or not seeds:
                raise ProblemError(
                    f"seeds must be integers >= 0 (e.g. 101-150 or 1-3,7), got {list(seeds)!r}."
                )
            if len(set(seeds)) != len(seeds):
                raise ProblemError(f"seeds contain duplicates: {list(seeds)}.")
            seeds = tuple(sorted(seeds))
            object.__setattr__(self, "trials", len(seeds))
            # seeds 0..k-1 are just trials = k (the same sweep, the same sweep.json)
            object.__setattr__(self, "seeds", None if seeds == tuple(range(len(seeds))) else seeds)
        if isinstance(self.trials, bool) or not isinstance(self.trials, int) or self.trials < 1:
            raise ProblemError(f"trials must be an integer >= 1, got {self.trials!r}.")
        unknown = sorted(set(self.options) - set(methods))
        if unknown:
            raise PlannerError(
                f"options given for methods {unknown} that are not in the sweep {list(methods)}."
            )
        options = {m: dict(_freeze(self.options.get(m))) for m in methods}
        object.__setattr__(self, "options", options)
        world = dict(_freeze(self.world))
        fixed = sorted(set(world) & {"budget", "sigma_s", "seed"})
        if fixed:
            raise ProblemError(
                f"world settings may not set {fixed}: the sweep sets them (--budgets, --sigmas, "
                "--trials)."
            )
        allowed = sorted(
            {f.name for f in fields(RoverProblem) if f.init} - {"budget", "sigma_s", "seed"}
        )
        unknown = sorted(set(world) - set(allowed))
        if unknown:
            raise ProblemError(f"unknown world settings {unknown}; allowed are {allowed}.")
        object.__setattr__(self, "world", world)
        # build one world of every case now, so a bad setting fails before any run starts
        for b in self.budgets:
            for s in self.sigmas:
                RoverProblem(budget=b, sigma_s=s, seed=0, **world)

    @property
    def seed_list(self) -> tuple[int, ...]:
        """The seeds of every case: ``seeds`` when given, else ``0..trials-1``."""
        return self.seeds if self.seeds is not None else tuple(range(self.trials))

    @property
    def n_tasks(self) -> int:
        return len(self.methods) * len(self.budgets) * len(self.sigmas) * self.trials

    def check_planners(self) -> dict[str, str]:
        """Import every planner, build it with its options and reset it on the world of every
        case (seed 0), so a bad setting or a world a planner cannot run on (e.g. a grid planner on
        a lattice coarser than the speed limit) fails here, before any run.

        Returns ``{method: "module:Class"}``.
        """
        import numpy as np

        from aippms_opt.planners import make_planner

        facts = [
            RoverProblem(budget=b, sigma_s=s, seed=0, **self.world).make_facts()
            for b in self.budgets
            for s in self.sigmas
        ]
        targets = {}
        for m in self.methods:
            targets[m] = planner_target(m)
            try:
                from aippms_opt.simulate import HyperparameterSettings

                # the belief-layer settings (hyperparameters=..., every planner) are the simulator's
                _, planner_options = HyperparameterSettings.split(dict(self.options[m]))
                planner = make_planner(m, **planner_options)
            except ImportError as exc:
                raise PlannerError(
                    f"method {m!r} is registered as {targets[m]!r} but does not import ({exc}); "
                    "drop it from --methods or install what it needs."
                ) from exc
            except TypeError as exc:
                raise PlannerError(f"bad settings for method {m!r}: {exc}.") from exc
            except AippmsError:
                raise
            except Exception as exc:  # a plug-in whose constructor fails: one line, not a trace
                raise PlannerError(
                    f"method {m!r} ({targets[m]}) failed to build: {type(exc).__name__}: {exc}."
                ) from exc
            check_solver_setting(m, planner)
            for f in facts:
                try:
                    planner.reset(f, np.random.default_rng(0))
                except Exception as exc:  # noqa: BLE001 - a plug-in's reset may raise anything
                    raise PlannerError(
                        f"method {m!r} cannot run on the worlds of this sweep (b = {f.budget:g}, "
                        f"sigma_s = {f.sigma_s:g}, n = {f.n}): "
                        + (
                            str(exc)
                            if isinstance(exc, AippmsError)
                            else f"{type(exc).__name__}: {exc}"
                        )
                    ) from exc
        return targets

    def tasks(self, targets: Mapping[str, str] | None = None) -> Iterator[Task]:
        """Every task, seed-major (all methods and cases of seed 0, then seed 1, ...).

        Seed-major order means an interrupted sweep already holds complete, paired comparisons.
        """
        targets = (
            dict(targets) if targets is not None else {m: planner_target(m) for m in self.methods}
        )
        world = _freeze(self.world)
        for seed in self.seed_list:
            for b in self.budgets:
                for s in self.sigmas:
                    for m in self.methods:
                        yield Task(m, targets[m], _freeze(self.options[m]), b, s, seed, world)

    def to_dict(self) -> dict[str, Any]:
        return {
            "methods": list(self.methods),
            "budgets": list(self.budgets),
            "sigmas": list(self.sigmas),
            "trials": self.trials,
            "options": {m: dict(v) for m, v in self.options.items()},
            "world": dict(self.world),
        } | ({} if self.seeds is None else {"seeds": list(self.seeds)})

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SweepSpec:
        try:
            return cls(
                methods=tuple(d["methods"]),
                budgets=tuple(d["budgets"]),
                sigmas=tuple(d["sigmas"]),
                trials=int(d["trials"]),
                options=dict(d.get("options", {})),
                world=dict(d.get("world", {})),
                seeds=None if d.get("seeds") is None else tuple(d["seeds"]),
            )
        except KeyError as exc:
            raise AippmsError(f"sweep description is missing {exc}; is this a sweep.json?") from exc
