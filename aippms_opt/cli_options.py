"""What every ``aippms`` subcommand parses the same way: planner options, ``--register``,
``--format``, output folders.

Both :mod:`aippms_opt.cli` (``run``, ``methods``, ``animate``) and
:mod:`aippms_opt.experiments.cli` (``bench``, ``plot``, ``report``) import from here, so that the
command line's modules depend on each other one way only (``cli`` -> ``experiments.cli`` -> this
module).
"""

from __future__ import annotations

import argparse
import ast
import importlib
import tempfile
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from aippms_opt.errors import PlannerError, UsageError

if TYPE_CHECKING:  # pragma: no cover
    from aippms_opt.belief import BeliefSettings

__all__ = [
    "FIGURE_FORMATS",
    "add_field_args",
    "field_world",
    "belief_options",
    "belief_flags",
    "parse_options",
    "parse_formats",
    "register_planners",
    "writable_folder",
]

_WORDS = {"true": True, "false": False, "none": None, "null": None}

FIGURE_FORMATS = ("png", "svg", "pdf")


def parse_options(items: Sequence[str] | None) -> dict[str, Any]:
    """Parse ``KEY=VALUE`` planner options.

    Values are Python literals when they parse as one (``20``, ``0.5``, ``(0.3, 0.6)``,
    ``{"eps_abs": 1e-6}``), the words true/false/none in any case, and plain strings otherwise
    (``solver=osqp``). A dotted key reaches into nested settings: ``solver_options.eps_abs=1e-6``
    is ``solver_options={"eps_abs": 1e-6}``, and several dotted keys (or a dict and dotted keys)
    under one name merge into one dict. Dashes in keys become underscores.
    """
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, raw = item.partition("=")
        path = [part.strip().replace("-", "_") for part in key.split(".")]
        if not sep or not all(path):
            raise UsageError(
                f"planner options are KEY=VALUE or GROUP.KEY=VALUE (e.g. max_iters=20, "
                f"solver_options.eps_abs=1e-6), got {item!r}."
            )
        lowered = raw.strip().lower()
        if lowered in _WORDS:
            value: object = _WORDS[lowered]
        else:
            try:
                value = ast.literal_eval(raw)
            except (ValueError, SyntaxError):
                value = raw
        _put(out, path, value, item)
    return out


def _put(out: dict[str, object], path: list[str], value: object, item: str) -> None:
    """Set ``out[path[0]][path[1]]... = value``, merging dicts along the way."""
    where = out
    for depth, part in enumerate(path[:-1]):
        inner = where.get(part)
        if inner is None:
            inner = where[part] = {}
        elif not isinstance(inner, dict):
            raise UsageError(
                f"planner option {item!r}: {'.'.join(path[: depth + 1])} is already set to "
                f"{inner!r}, not a group of settings; give it once, as a dict or by dotted keys."
            )
        where = inner
    last = path[-1]
    if isinstance(value, dict) and isinstance(where.get(last), dict):
        where[last] = {**where[last], **value}  # type: ignore[dict-item]
    else:
        where[last] = dict(value) if isinstance(value, dict) else value


def parse_formats(text: str | None) -> tuple[str, ...]:
    """``"png,svg"`` -> ``("png", "svg")``: figure file formats, each one of :data:`FIGURE_FORMATS`
    (default ``("png",)``)."""
    if text is None:
        return ("png",)
    items = [t.strip().lower().lstrip(".") for t in text.split(",") if t.strip()]
    bad = [t for t in items if t not in FIGURE_FORMATS]
    if not items or bad:
        raise UsageError(
            f"--format takes a comma-separated list of {', '.join(FIGURE_FORMATS)}, got {text!r}."
        )
    return tuple(dict.fromkeys(items))


def _looks_like_a_file(module: str) -> bool:
    return module.endswith(".py") or "/" in module or "\\" in module


def _as_module(path: str) -> str:
    stem = path[:-3] if path.endswith(".py") else path
    return ".".join(p for p in stem.replace("\\", "/").split("/") if p not in ("", "."))


def register_planners(items: Sequence[str] | None) -> list[str]:
    """Register ``NAME=MODULE:CLASS`` planners (``--register``), importing each one now.

    A module that does not import, a missing class, a class that is not a
    :class:`~aippms_opt.planners.Planner`, or a file path given in place of a module raises a
    :class:`PlannerError` whose one-line message says what to pass instead. Returns the names.
    """
    from aippms_opt.planners import PLANNERS, Planner, register_planner

    names = []
    for item in items or ():
        name, sep, target = (s.strip() for s in item.partition("="))
        module_name, colon, cls_name = (s.strip() for s in target.partition(":"))
        if sep and _looks_like_a_file(module_name):
            raise PlannerError(
                f"--register {item!r}: {module_name!r} is a file path, but --register takes a "
                f"module: pass {name or 'NAME'}={_as_module(module_name)}:{cls_name or 'CLASS'} "
                "(run with PYTHONPATH=. when the file is in the current folder)."
            )
        if not sep or not name or not colon or not module_name or not cls_name:
            raise PlannerError(
                f"--register takes NAME=MODULE:CLASS (e.g. mine=my_planners:MyPlanner), "
                f"got {item!r}."
            )
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            raise PlannerError(
                f"--register {item!r}: cannot import module {module_name!r} ({exc}); check the "
                "name, and run with PYTHONPATH=. when the module is a file in the current folder."
            ) from None
        except (Exception, SystemExit) as exc:  # the module itself is broken: one line
            if isinstance(exc, SystemExit):
                exc = RuntimeError(f"it called sys.exit({exc.code!r}) at import")
            raise PlannerError(
                f"--register {item!r}: importing module {module_name!r} failed with "
                f"{type(exc).__name__}: {exc}."
            ) from None
        cls = getattr(module, cls_name, None)
        if cls is None:
            found = sorted(
                k
                for k, v in vars(module).items()
                if isinstance(v, type) and issubclass(v, Planner) and v is not Planner
            )
            raise PlannerError(
                f"--register {item!r}: module {module_name!r} has no {cls_name!r}"
                + (f"; its planner classes: {', '.join(found)}." if found else ".")
            )
        if not (isinstance(cls, type) and issubclass(cls, Planner)):
            raise PlannerError(
                f"--register {item!r}: {module_name}:{cls_name} is not a subclass of "
                "aippms_opt.planners.Planner."
            )
        taken = PLANNERS.get(name)
        if taken is not None and taken != f"{module_name}:{cls_name}":
            raise PlannerError(
                f"--register {item!r}: the name {name!r} is already taken by {taken}; register "
                "your planner under another name."
            )
        register_planner(name, f"{module_name}:{cls_name}")
        names.append(name)
    return names


def writable_folder(out: Path) -> None:
    """Create ``out`` and check that files can be written there (before any work is done)."""
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryFile(dir=out):
        pass


def add_field_args(p: argparse.ArgumentParser) -> None:
    """``--field FILE [--field-key K] [--bounds ...] [--start x,y] [--goal x,y]`` and the belief
    settings ``--hyperparameters fixed|learn``, ``--refit-every``, ``--belief-length-scale``,
    ``--belief-mean``, ``--belief-variance``, ``--belief-kernel``, ``--learn-noise``."""
    p.add_argument(
        "--field", default=None, metavar="FILE", help="your own map: .npy, .npz, .csv or .tif"
    )
    p.add_argument("--field-key", default=None, help="the array of an .npz holding several")
    p.add_argument(
        "--bounds",
        default=None,
        metavar="X_MIN,X_MAX,Y_MIN,Y_MAX",
        help="the domain in the field's units (default the file's own, else the unit square)",
    )
    p.add_argument("--start", default=None, metavar="X,Y", help="start point (default near 0,0)")
    p.add_argument("--goal", default=None, metavar="X,Y", help="goal (default the top-right)")
    p.add_argument(
        "--max-speed",
        type=float,
        default=None,
        help="largest move per step in the domain's units (default 0.1 of its longer side)",
    )
    p.add_argument(
        "--hyperparameters",
        choices=("fixed", "learn"),
        default=None,
        help="the belief's kernel: 'fixed' (default) or 'learn' (type-II ML, every planner)",
    )
    p.add_argument("--refit-every", type=int, default=None, help="readings between refits (5)")
    p.add_argument(
        "--belief-length-scale",
        type=float,
        default=None,
        help="the belief's initial length scale (default 0.1 of the domain's longer side)",
    )
    p.add_argument(
        "--belief-mean",
        choices=("zero", "constant", "linear"),
        default=None,
        help="the belief's mean: 'zero' (default, the paper's), 'constant' or 'linear' (learned)",
    )
    p.add_argument(
        "--belief-variance",
        type=float,
        default=None,
        help="the belief's initial signal variance (default 1; learning: 100 x the noise variance)",
    )
    p.add_argument(
        "--belief-kernel",
        choices=("se", "matern12", "matern32", "matern52"),
        default=None,
        help="the belief's kernel family (default se)",
    )
    p.add_argument(
        "--learn-noise",
        action="store_true",
        help="with --hyperparameters learn, also learn the spectrometer's noise variance",
    )


def _numbers(text: str | None, count: int, flag: str) -> list[float] | None:
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != count:
        raise UsageError(f"{flag} takes {count} comma-separated numbers, got {text!r}.")
    return values


def field_world(args: argparse.Namespace) -> dict[str, Any]:
    """The RoverProblem settings of ``--field``, ``--bounds``, ``--start`` and ``--goal``."""
    world: dict[str, Any] = {}
    bounds = _numbers(args.bounds, 4, "--bounds")
    if args.field is not None:
        path = Path(args.field).resolve()
        world["field"] = str(path) if args.field_key is None else f"{path}::{args.field_key}"
    if bounds is not None:
        world["bounds"] = [bounds[:2], bounds[2:]]
    for name in ("start", "goal"):
        point = _numbers(getattr(args, name), 2, f"--{name}")
        if point is not None:
            world[name] = point
    if args.field is not None and args.goal is None:
        world["goal"] = None  # the domain's top-right corner
    if args.max_speed is not None:
        world["max_speed"] = args.max_speed
    elif args.field is not None or bounds is not None:
        # the benchmark's 0.1 per step on the unit square, in the domain's units
        from aippms_opt.problems import RoverProblem

        probe = RoverProblem(**{**world, "budget": 1e12})
        world["max_speed"] = 0.1 * probe.make_facts().scale
    return world


def belief_options(args: argparse.Namespace) -> dict[str, Any]:
    """The belief flags (``--hyperparameters``, ``--belief-mean``, ...) as flat planner-settings
    keys (:meth:`~aippms_opt.belief.BeliefSettings.to_options`: the names sweeps store), validated
    once as a :class:`~aippms_opt.belief.BeliefSettings`."""
    return belief_flags(args).to_options()


def belief_flags(args: argparse.Namespace, base: object = None) -> BeliefSettings:
    """The :class:`~aippms_opt.belief.BeliefSettings` of the belief flags on top of ``base``
    (default: the defaults); bad values are a one-line :class:`UsageError`."""
    from aippms_opt.belief import BeliefSettings  # lazy, like cli.py's: a fast `aippms --help`

    given = {
        "hyperparameters": args.hyperparameters,
        "refit_every": args.refit_every,
        "length_scale": args.belief_length_scale,
        "mean": getattr(args, "belief_mean", None),
        "variance": getattr(args, "belief_variance", None),
        "kernel": getattr(args, "belief_kernel", None),
        "learn_noise": True if getattr(args, "learn_noise", False) else None,
    }
    given = {k: v for k, v in given.items() if v is not None}
    settings = base if isinstance(base, BeliefSettings) else BeliefSettings()
    try:
        return replace(settings, **given)
    except PlannerError as exc:
        raise UsageError(f"bad belief flag: {exc}") from exc
