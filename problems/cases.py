"""The 9 benchmark cases of the paper as data (docs/method.md §1), and case families.

Budgets b in {30, 60, 100} times spectrometer noise sigma_s in {0.1, 0.5, 1.0}, 50 trials each;
trial ``i`` uses seed ``i`` (map, start, noise and planner streams) for every method, so all methods
run on identical worlds.

A family (:data:`FAMILIES`) is a set of named cases, each a budget, a noise and world settings:
``"paper"`` is the 9 cases; ``"unknown"`` (:data:`UNKNOWN_CASES`) holds worlds the planner's
prior does not know (length scale 0.05, 0.1 or 0.2 against the belief's 0.1, a mean far from 0,
a variance far from the maps' usual one, the Jacksboro terrain), for ``aippms bench --family``.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass, fields
from typing import Any

from aippms_opt.errors import ProblemError

from ._checks import check_float, check_int
from .rover import RoverProblem

__all__ = [
    "BUDGETS",
    "SIGMAS",
    "TRIALS",
    "BenchmarkCase",
    "BENCHMARK_CASES",
    "get_case",
    "parse_case",
    "case_names",
    "FamilyCase",
    "UNKNOWN_CASES",
    "FAMILIES",
    "family_cases",
]

BUDGETS: tuple[float, ...] = (30.0, 60.0, 100.0)
SIGMAS: tuple[float, ...] = (0.1, 0.5, 1.0)
TRIALS = 50

# Settings a case fixes itself; overrides may change every other RoverProblem field.
_FIXED = ("budget", "sigma_s", "seed")


def _format_number(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else repr(float(value))


@dataclass(frozen=True)
class BenchmarkCase:
    """One benchmark case: a budget, a spectrometer noise and the number of trials.

    Parameters
    ----------
    budget
        Energy budget b (finite, > 0).
    sigma_s
        Spectrometer noise standard deviation (finite, >= 0).
    trials
        Number of trials (>= 1); trial i uses seed i.
    """

    budget: float
    sigma_s: float
    trials: int = TRIALS

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "budget", check_float("budget", self.budget, minimum=0.0, strict_min=True)
        )
        object.__setattr__(self, "sigma_s", check_float("sigma_s", self.sigma_s, minimum=0.0))
        object.__setattr__(self, "trials", check_int("trials", self.trials, minimum=1))

    @property
    def name(self) -> str:
        """E.g. ``"b60_s0.5"`` (budget as an integer when it is one, sigma_s with its decimals)."""
        return f"b{_format_number(self.budget)}_s{float(self.sigma_s)!r}"

    @property
    def seeds(self) -> range:
        """The trial seeds ``0 .. trials-1``."""
        return range(self.trials)

    def problem(self, trial: int, **overrides: Any) -> RoverProblem:
        """The settings of trial ``trial`` (seed = trial); ``overrides`` change other fields.

        Raises
        ------
        ProblemError
            If ``trial`` is outside ``[0, trials-1]``, or an override names a field the case fixes
            (budget, sigma_s, seed) or no field at all.
        """
        trial = check_int("trial", trial, minimum=0)
        if trial >= self.trials:
            raise ProblemError(
                f"trial {trial} is out of range for case {self.name}: trials are 0 .. "
                f"{self.trials - 1}."
            )
        allowed = sorted({f.name for f in fields(RoverProblem) if f.init} - set(_FIXED))
        fixed = sorted(set(overrides) & set(_FIXED))
        if fixed:
            raise ProblemError(
                f"case {self.name} fixes {fixed}; overrides may only change {allowed}."
            )
        unknown = sorted(set(overrides) - set(allowed))
        if unknown:
            raise ProblemError(f"unknown RoverProblem settings {unknown}; allowed are {allowed}.")
        return RoverProblem(budget=self.budget, sigma_s=self.sigma_s, seed=trial, **overrides)

    def problems(self, **overrides: Any) -> Iterator[RoverProblem]:
        """The settings of every trial, in seed order."""
        for trial in self.seeds:
            yield self.problem(trial, **overrides)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dictionary (with the name)."""
        return {
            "name": self.name,
            "budget": self.budget,
            "sigma_s": self.sigma_s,
            "trials": self.trials,
        }


#: The 9 cases, budget-major: b30_s0.1, b30_s0.5, b30_s1.0, b60_s0.1, ..., b100_s1.0.
BENCHMARK_CASES: tuple[BenchmarkCase, ...] = tuple(
    BenchmarkCase(b, s, TRIALS) for b in BUDGETS for s in SIGMAS
)


def case_names() -> tuple[str, ...]:
    """Names of the 9 benchmark cases."""
    return tuple(case.name for case in BENCHMARK_CASES)


_NAME = re.compile(r"^b(?P<b>[0-9]+(?:\.[0-9]*)?)_s(?P<s>[0-9]+(?:\.[0-9]*)?)$")


def get_case(name: str) -> BenchmarkCase:
    """The benchmark case called ``name`` (e.g. ``"b60_s0.5"``; ``"b60_s0.50"`` also matches).

    Raises
    ------
    ProblemError
        For a name that is not one of the 9 cases; the message lists them.
    """
    match = _NAME.match(name.strip()) if isinstance(name, str) else None
    if match is not None:
        budget, sigma = float(match["b"]), float(match["s"])
        for case in BENCHMARK_CASES:
            if case.budget == budget and abs(case.sigma_s - sigma) < 1e-12:
                return case
    raise ProblemError(f"unknown benchmark case {name!r}; known cases are {list(case_names())}.")


def parse_case(budget: float | str, sigma_s: float | str) -> BenchmarkCase:
    """The case with this budget and sigma_s (numbers or numeric strings, e.g. from a CLI).

    Returns the matching one of the 9 cases when there is one, otherwise a custom
    :class:`BenchmarkCase` with the default 50 trials.
    """
    values = []
    for label, value in (("budget", budget), ("sigma_s", sigma_s)):
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError as exc:
                raise ProblemError(f"{label} must be a number, got {value!r}.") from exc
        values.append(value)
    case = BenchmarkCase(values[0], values[1])
    for known in BENCHMARK_CASES:
        if known.budget == case.budget and abs(known.sigma_s - case.sigma_s) < 1e-12:
            return known
    return case


@dataclass(frozen=True)
class FamilyCase:
    """A named case of a family: a budget, a spectrometer noise and the world's settings.

    ``world`` holds further :class:`RoverProblem` settings (the map family, the GP length scale,
    the lattice size, ``map_offset``, ``map_scale``) as ``(key, value)`` pairs.
    """

    name: str
    budget: float
    sigma_s: float
    world: tuple[tuple[str, object], ...] = ()
    description: str = ""

    def problem(self, seed: int, **overrides: Any) -> RoverProblem:
        """The world of ``seed`` (overrides change other fields)."""
        return RoverProblem(
            budget=self.budget, sigma_s=self.sigma_s, seed=seed, **{**dict(self.world), **overrides}
        )


def _gp(length_scale: float, **extra: object) -> tuple[tuple[str, object], ...]:
    base = {"map_family": "gp", "gp_length_scale": length_scale, "n": 21, **extra}
    return tuple(base.items())


#: Worlds the planner's prior (SE, length scale 0.1, signal variance 1, mean 0) does not know, at
#: b = 60 and sigma_s = 0.1 on a 21 x 21 lattice (spacing 0.05, so a length scale of 0.05 is
#: resolved). The GP maps are rescaled to [0, 0.9] (mean about 0.45, variance about 0.03) before
#: ``map_offset`` and ``map_scale`` apply.
UNKNOWN_CASES: tuple[FamilyCase, ...] = (
    FamilyCase("ls0.05", 60.0, 0.1, _gp(0.05), "GP map, length scale 0.05 (half the prior's)"),
    FamilyCase("ls0.1", 60.0, 0.1, _gp(0.1), "GP map, length scale 0.1 (the prior's)"),
    FamilyCase("ls0.2", 60.0, 0.1, _gp(0.2), "GP map, length scale 0.2 (twice the prior's)"),
    FamilyCase(
        "mean5", 60.0, 0.1, _gp(0.1, map_offset=5.0), "GP map 0.1 shifted by 5 (mean about 5.45)"
    ),
    FamilyCase(
        "var25",
        60.0,
        0.5,
        _gp(0.1, map_scale=5.0),
        "GP map 0.1 times 5 (range [0, 4.5], variance about 0.8), sigma_s 0.5",
    ),
    FamilyCase(
        "jacksboro",
        60.0,
        0.1,
        (("map_family", "jacksboro"), ("n", 21)),
        "a random window of the Jacksboro terrain, rescaled to [0, 0.9]",
    ),
)

#: Case families by name: the paper's 9 cases and the worlds the prior does not know.
FAMILIES: dict[str, tuple[FamilyCase, ...]] = {
    "paper": tuple(FamilyCase(c.name, c.budget, c.sigma_s) for c in BENCHMARK_CASES),
    "unknown": UNKNOWN_CASES,
}


def family_cases(name: str) -> tuple[FamilyCase, ...]:
    """The cases of family ``name`` (``"paper"``, ``"unknown"``), or of ``"family:case,case"``.

    Raises
    ------
    ProblemError
        For an unknown family or case; the message lists the known ones.
    """
    family, _, picked = str(name).partition(":")
    if family not in FAMILIES:
        raise ProblemError(f"unknown case family {family!r}; known families are {list(FAMILIES)}.")
    cases = FAMILIES[family]
    if not picked:
        return cases
    by_name = {c.name: c for c in cases}
    out = []
    for item in picked.split(","):
        if item.strip() not in by_name:
            raise ProblemError(
                f"unknown case {item.strip()!r} of family {family!r}; its cases are "
                f"{list(by_name)}."
            )
        out.append(by_name[item.strip()])
    return tuple(out)
