"""The ``aippms`` command line.

``aippms run``      one episode: ``DIR/episode.json`` (record), ``DIR/episode.png`` (picture)
``aippms methods``  the registered planners
``aippms bench``    the benchmark sweep (see :mod:`aippms_opt.experiments`)
``aippms plot``     the paper's figures from a sweep folder
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections.abc import Sequence
from pathlib import Path

from aippms_opt.errors import AippmsError

__all__ = ["main", "build_parser", "parse_options"]


_WORDS = {"true": True, "false": False, "none": None, "null": None}


def parse_options(items: Sequence[str] | None) -> dict[str, object]:
    """Parse ``KEY=VALUE`` planner options.

    Values are Python literals when they parse as one (``20``, ``0.5``, ``(0.3, 0.6)``), the words
    true/false/none in any case, and plain strings otherwise (``solver=osqp``).
    """
    out: dict[str, object] = {}
    for item in items or ():
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise AippmsError(f"planner options are KEY=VALUE, got {item!r}.")
        lowered = raw.strip().lower()
        if lowered in _WORDS:
            value: object = _WORDS[lowered]
        else:
            try:
                value = ast.literal_eval(raw)
            except (ValueError, SyntaxError):
                value = raw
        out[key.strip().replace("-", "_")] = value
    return out


def _add_world_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--budget", type=float, default=60.0, help="energy budget b (default 60)")
    p.add_argument("--sigma", type=float, default=0.5, help="spectrometer noise sigma_s (0.5)")
    p.add_argument("--seed", type=int, default=0, help="world seed: map, start, noise (0)")
    p.add_argument("--n", type=int, default=11, help="lattice size n (11)")
    p.add_argument(
        "--map-family", default="paper", help="'paper' (method §1), 'gp' (smooth) or 'jacksboro'"
    )
    add_field_args(p)


def add_field_args(p: argparse.ArgumentParser) -> None:
    """``--field FILE [--field-key K] [--bounds ...] [--start x,y] [--goal x,y]`` and the belief
    settings ``--hyperparameters fixed|learn``, ``--refit-every``, ``--belief-length-scale``."""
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


def _numbers(text: str | None, count: int, flag: str) -> list[float] | None:
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != count:
        raise AippmsError(f"{flag} takes {count} comma-separated numbers, got {text!r}.")
    return values


def field_world(args: argparse.Namespace) -> dict[str, object]:
    """The RoverProblem settings of ``--field``, ``--bounds``, ``--start`` and ``--goal``."""
    world: dict[str, object] = {}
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
    return world


def belief_options(args: argparse.Namespace) -> dict[str, object]:
    """The belief-layer planner settings of ``--hyperparameters`` and friends."""
    out: dict[str, object] = {}
    if args.hyperparameters is not None:
        out["hyperparameters"] = args.hyperparameters
    if args.refit_every is not None:
        out["refit_every"] = args.refit_every
    if args.belief_length_scale is not None:
        out["belief_length_scale"] = args.belief_length_scale
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="aippms",
        description="Adaptive informative path planning with multimodal sensing (GP-PTO and "
        "baselines on the Rover Exploration benchmark).",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run one episode and save its record and picture")
    run.add_argument("--method", default="gp-pto", help="planner name (see 'aippms methods')")
    _add_world_args(run)
    run.add_argument("--out", default="out", help="output folder (default ./out)")
    run.add_argument(
        "--option",
        "-O",
        action="append",
        metavar="KEY=VALUE",
        help="planner setting, repeatable (e.g. -O max_iters=20)",
    )
    run.add_argument("--no-plot", action="store_true", help="skip the PNG")
    run.set_defaults(func=_cmd_run)

    methods = sub.add_parser("methods", help="list the registered planners")
    methods.set_defaults(func=_cmd_methods)

    try:
        from aippms_opt.experiments import cli as exp_cli
    except ImportError:  # pragma: no cover - experiments are part of the package
        exp_cli = None
    if exp_cli is not None:
        exp_cli.add_parsers(sub)
    return parser


def _writable_folder(out: Path) -> None:
    """Create ``out`` and check that files can be written there (before any work is done)."""
    import tempfile

    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryFile(dir=out):
        pass


def _cmd_run(args: argparse.Namespace) -> int:
    from aippms_opt.planners import make_planner
    from aippms_opt.problems import RoverProblem
    from aippms_opt.simulate import HyperparameterSettings, run_episode

    problem = RoverProblem(
        budget=args.budget,
        sigma_s=args.sigma,
        seed=args.seed,
        n=args.n,
        map_family=args.map_family,
        **field_world(args),
    )
    settings = parse_options(args.option)
    settings.update(belief_options(args))
    # fail on a bad method, setting or output folder before the episode, not after it
    _, planner_settings = HyperparameterSettings.split(settings)
    make_planner(args.method, **planner_settings).reset(problem.make_facts(), problem.planner_rng())
    out = Path(args.out)
    _writable_folder(out)
    record = run_episode(problem, args.method, planner_settings=settings)
    record.save(out / "episode.json")
    m = record.metrics
    print(f"method {record.method}  b={args.budget:g}  sigma_s={args.sigma:g}  seed={args.seed}")
    print(
        f"final Tr(Sigma) {m['final_trace']:.1f} (prior {m['trace'][0]:.0f})  "
        f"final RMSE {m['final_rmse']:.4f}  variance reduction {100 * m['variance_reduction']:.1f}%"
    )
    times = record.plan_times
    print(
        f"drills {m['n_drills']}  energy spent {m['budget_spent']:.2f}/{args.budget:g}  "
        f"goal reached {record.goal_reached}  planning calls {len(times)}  "
        f"median plan time {m['plan_time_median'] * 1e3:.1f} ms"
    )
    if not record.goal_reached:
        print(
            f"aippms: warning: the rover ended {m['goal_distance']:.3f} from the goal, outside "
            f"the 0.05 goal region (status {record.status}; goal_reached is false in the "
            "record). Grid planners need 10 sqrt(2) = 14.14 energy units from corner to corner.",
            file=sys.stderr,
        )
    print(f"wrote {out / 'episode.json'}")
    if not args.no_plot:
        from aippms_opt.plotting import plot_episode

        plot_episode(record, out / "episode.png")
        print(f"wrote {out / 'episode.png'}")
    return 0


def _cmd_methods(args: argparse.Namespace) -> int:
    from aippms_opt.planners import PLANNERS, available_planners

    ok = set(available_planners())
    for name in PLANNERS:
        print(f"{name:16s} {'available' if name in ok else 'not importable'}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except AippmsError as exc:
        print(f"aippms: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # an output folder that cannot be made or written, a full disk, ...
        print(f"aippms: error: {exc}; check the path and its permissions.", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("aippms: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
