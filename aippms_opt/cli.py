"""The ``aippms`` command line.

``aippms run``      one episode: ``DIR/episode.json`` (record), ``DIR/episode.png`` (picture)
``aippms methods``  the registered planners; ``aippms methods NAME``: its settings and defaults
``aippms animate``  an episode as a GIF (or MP4): ``DIR/episode.gif``
``aippms bench``    the benchmark sweep (see :mod:`aippms_opt.experiments`)
``aippms plot``     the paper's figures from a sweep folder

This module imports :mod:`aippms_opt.experiments.cli` (for ``bench``, ``plot``, ``report``) and
both import their shared parsing from :mod:`aippms_opt.cli_options`; nothing imports this module
back.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from aippms_opt.cli_options import (
    add_field_args,
    belief_flags,
    field_world,
    parse_formats,
    parse_options,
    register_planners,
    writable_folder,
)
from aippms_opt.errors import AippmsError, PlannerError, RecordError, UsageError

__all__ = ["main", "build_parser", "parse_options", "version"]


def version() -> str:
    """The installed version of aippms_opt (the package's own when not installed)."""
    from importlib import metadata

    try:
        return metadata.version("aippms_opt")
    except metadata.PackageNotFoundError:  # pragma: no cover - running from a source tree
        from aippms_opt import __version__

        return __version__


def _add_world_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--budget", type=float, default=60.0, help="energy budget b (default 60)")
    p.add_argument(
        "--sigma", type=float, default=0.5, help="spectrometer noise std deviation sigma_s (0.5)"
    )
    p.add_argument("--seed", type=int, default=0, help="world seed: map, start, noise (0)")
    p.add_argument("--n", type=int, default=11, help="lattice size n (11)")
    p.add_argument(
        "--map-family",
        default="paper",
        help="'paper' (docs/method.md §1), 'gp' (smooth) or 'jacksboro' (terrain)",
    )
    add_field_args(p)


def _add_register_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--register",
        action="append",
        metavar="NAME=MODULE:CLASS",
        help="register your own planner class (a module, not a file; PYTHONPATH=. for one in "
        "the current folder), repeatable",
    )


def _add_format_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--format",
        default=None,
        metavar="FMT[,FMT]",
        help="figure formats, comma-separated: png, svg, pdf (default png)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="aippms",
        description="Adaptive informative path planning with multimodal sensing (GP-PTO and "
        "baselines on the Rover Exploration benchmark).",
    )
    parser.add_argument("--version", action="version", version=f"aippms {version()}")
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
        help="planner setting, repeatable (e.g. -O max_iters=20, nested: -O "
        "solver_options.eps_abs=1e-6; see 'aippms methods NAME')",
    )
    _add_register_arg(run)
    _add_format_arg(run)
    run.add_argument("--no-plot", action="store_true", help="skip the picture")
    run.add_argument(
        "--keep-plans",
        action="store_true",
        help="keep every replan's planned trajectory in the record ('planned'; for animate)",
    )
    run.add_argument(
        "--dry-run",
        action="store_true",
        help="check the method, its settings, the world and the output folder, then stop",
    )
    run.add_argument(
        "--force",
        action="store_true",
        help="overwrite episode files in --out that aippms did not write (default: refuse)",
    )
    run.set_defaults(func=_cmd_run)

    methods = sub.add_parser(
        "methods", help="list the registered planners, or one planner's settings"
    )
    methods.add_argument("name", nargs="?", default=None, help="a planner: list its settings")
    _add_register_arg(methods)
    methods.set_defaults(func=_cmd_methods)

    animate = sub.add_parser("animate", help="an episode as a GIF (or MP4)")
    animate.add_argument("dir", help="folder of an episode.json (the --out of 'aippms run')")
    animate.add_argument("--out", default=None, help="output file (default DIR/episode.gif)")
    animate.add_argument("--fps", type=float, default=4.0, help="frames per second (4)")
    animate.add_argument("--dpi", type=int, default=80, help="frame resolution (80)")
    animate.set_defaults(func=_cmd_animate)

    from aippms_opt.experiments import cli as exp_cli

    exp_cli.add_parsers(sub)
    return parser


def _run_conflicts(args: argparse.Namespace) -> list[str]:
    """Option combinations ``aippms run`` refuses."""
    out = []
    if args.no_plot and args.format is not None:
        out.append("--format names picture formats, but --no-plot skips the picture; drop one.")
    return out


def _cmd_run(args: argparse.Namespace) -> int:
    from aippms_opt.belief import split_belief_options
    from aippms_opt.problems import RoverProblem
    from aippms_opt.simulate import EpisodeInterrupted, run_episode

    conflicts = _run_conflicts(args)
    if conflicts:
        raise UsageError(" ".join(conflicts))
    formats = parse_formats(args.format)
    register_planners(args.register)
    problem = RoverProblem(
        budget=args.budget,
        sigma_s=args.sigma,
        seed=args.seed,
        n=args.n,
        map_family=args.map_family,
        **field_world(args),
    )
    settings = parse_options(args.option)
    # the belief settings, typed and validated once: -O keys (deprecated) under the flags
    hyper, planner_settings = split_belief_options(settings)
    hyper = belief_flags(args, hyper)
    settings = {**planner_settings, **hyper.to_options()}
    # fail on a bad method, setting or output folder before the episode, not after it
    _check_planner(args.method, planner_settings, problem)
    out = Path(args.out)
    _refuse_foreign_outputs(out, () if args.no_plot else formats, args.force)
    writable_folder(out)
    if args.dry_run:
        print(
            f"dry run: method {args.method} with settings {settings or 'default'} on b="
            f"{args.budget:g} sigma_s={args.sigma:g} seed={args.seed}; would write "
            f"{out / 'episode.json'}"
            + ("" if args.no_plot else " and " + ", ".join(f"episode.{f}" for f in formats))
        )
        return 0
    try:
        record = run_episode(
            problem,
            args.method,
            planner_settings=planner_settings,
            belief_settings=hyper,
            progress=sys.stderr.isatty(),
            keep_plans=args.keep_plans,
        )
    except EpisodeInterrupted as stop:  # Ctrl-C: keep what was run, marked as partial
        stop.record.save(out / "episode.json")
        print(
            f"aippms: interrupted after {len(stop.record.observations)} steps; the partial record "
            f"(status 'interrupted') is in {out / 'episode.json'}.",
            file=sys.stderr,
        )
        return 130
    except AippmsError:
        raise
    except Exception as exc:  # a plug-in's bug (plan() returning None, ...): one line, exit 2
        hint = " (does its plan() return a Plan?)" if "NoneType" in str(exc) else ""
        raise PlannerError(
            f"method {args.method!r} failed during the episode: {type(exc).__name__}: {exc}{hint}."
        ) from None
    invalid = _record_problem(record)
    if invalid:
        record.status, record.error = "error", f"InvalidRecord: {invalid}"
        record.save(out / "episode.json")
        raise RecordError(
            f"the episode finished but its record fails the record checks ({invalid}); it is "
            f"saved as an error record in {out / 'episode.json'}. Rescale the field if its values "
            "are huge."
        )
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
            "record).",
            file=sys.stderr,
        )
    if record.goal_guard:
        first = record.goal_guard[0]
        print(
            f"aippms: note: the planner's plan would have missed the goal region (first at step "
            f"{first['step']}, {first['action']}); the goal guard walked the rover to it "
            f"{len(record.goal_guard)} time(s) ('goal_guard' in the record).",
            file=sys.stderr,
        )
    print(f"wrote {out / 'episode.json'}")
    if not args.no_plot:
        from aippms_opt.plotting import plot_episode, save_figure

        for path in save_figure(plot_episode(record), out / "episode", formats=formats):
            print(f"wrote {path}")
    return 0


def _check_planner(method: str, settings: dict, problem: object) -> None:
    """Build ``method`` with ``settings`` and reset it on the world, every failure (a plug-in that
    needs constructor arguments, raises in ``reset``, or names no installed solver) one line."""
    from aippms_opt.experiments.spec import check_solver_setting
    from aippms_opt.planners import make_planner

    try:
        planner = make_planner(method, **settings)
    except AippmsError:
        raise
    except TypeError as exc:
        raise PlannerError(f"bad settings for method {method!r}: {exc}.") from None
    except Exception as exc:  # noqa: BLE001 - a plug-in's constructor may raise anything
        raise PlannerError(
            f"method {method!r} failed to build: {type(exc).__name__}: {exc}."
        ) from None
    check_solver_setting(method, planner)
    try:
        planner.reset(problem.make_facts(), problem.planner_rng())  # type: ignore[attr-defined]
    except AippmsError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise PlannerError(
            f"method {method!r} failed in reset on this world: {type(exc).__name__}: {exc}."
        ) from None


def _is_aippms_record(path: Path) -> bool:
    from aippms_opt.record import load_record_dict

    try:
        data = load_record_dict(path, check=False)
    except RecordError:
        return False
    return isinstance(data.get("method"), str) and isinstance(data.get("case"), dict)


def _refuse_foreign_outputs(out: Path, formats: Sequence[str], force: bool) -> None:
    """``aippms run --out`` overwrites only its own files: an ``episode.json`` that is an aippms
    record, and the pictures beside one; anything else needs ``--force``."""
    from aippms_opt.experiments.cli import refuse_overwrite

    record = out / "episode.json"
    ours = not record.exists() or _is_aippms_record(record)
    refuse_overwrite(record, force=force, ours=ours, what="the episode record", flag="--out")
    for fmt in formats:
        picture = out / f"episode.{fmt}"
        refuse_overwrite(
            picture,
            force=force,
            ours=record.exists() and ours,
            what="the episode picture",
            flag="--out",
        )


def _record_problem(record: object) -> str:
    """Why a finished episode's record fails the record checks ("" when it passes)."""
    from aippms_opt.record import check_record

    try:
        check_record(record.to_dict())  # type: ignore[attr-defined]
    except RecordError as exc:
        return str(exc)
    return ""


def _cmd_methods(args: argparse.Namespace) -> int:
    from aippms_opt.planners import PLANNERS, available_planners, make_planner

    register_planners(args.register)
    if args.name is None:
        ok = set(available_planners())
        for name in PLANNERS:
            print(f"{name:16s} {'available' if name in ok else 'not importable'}")
        print("('aippms methods NAME' lists a planner's settings and their defaults)")
        return 0
    from aippms_opt.planners.describe import planner_settings

    try:
        make_planner(args.name)
    except (ImportError, AttributeError) as exc:
        raise PlannerError(
            f"method {args.name!r} is registered as {PLANNERS[args.name]!r} but does not import "
            f"({exc})."
        ) from None
    except TypeError as exc:
        raise PlannerError(
            f"method {args.name!r} cannot be built without arguments ({exc}); its settings "
            "cannot be listed."
        ) from None
    rows = planner_settings(args.name)
    print(f"{args.name} ({PLANNERS[args.name]})")
    if not rows:
        print("  no settings dataclass (the planner keeps no 'settings' attribute)")
        return 0
    width = max(len(r.name) for r in rows)
    dwidth = max(len(repr(r.default)) for r in rows)
    for r in rows:
        print(f"  {r.name:{width}s}  {r.default!r:{dwidth}s}  {r.doc}".rstrip())
    print(f"set with: aippms run --method {args.name} -O KEY=VALUE")
    return 0


def _cmd_animate(args: argparse.Namespace) -> int:
    from aippms_opt.animation import animate_episode
    from aippms_opt.record import EpisodeRecord, load_record_dict

    folder = Path(args.dir)
    source = folder if folder.is_file() else folder / "episode.json"
    if not source.exists():
        raise RecordError(
            f"no episode record at {source}; run 'aippms run --out {args.dir}' first."
        )
    if args.dpi < 1:
        raise UsageError(f"--dpi must be an integer >= 1, got {args.dpi}.")
    if not (args.fps > 0 and args.fps < 1000):
        raise UsageError(f"--fps must be a number in (0, 1000), got {args.fps:g}.")
    out = Path(args.out) if args.out else source.with_suffix(".gif")
    record = EpisodeRecord.from_dict(load_record_dict(source))  # checked: no point off the map
    path = animate_episode(record, out, fps=args.fps, dpi=args.dpi)
    print(f"wrote {path}")
    return 0


_COORDINATE_FLAGS = ("--bounds", "--start", "--goal")
_NEGATIVE_LIST = re.compile(r"^-\.?\d")


def _join_negative_coordinates(argv: Sequence[str]) -> list[str]:
    """``--bounds -3,0,-2,0`` as ``--bounds=-3,0,-2,0``: argparse takes a value starting with
    ``-`` (other than a plain negative number) for an option and stops with "expected one
    argument"."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in _COORDINATE_FLAGS and i + 1 < len(argv) and _NEGATIVE_LIST.match(argv[i + 1]):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(_join_negative_coordinates(sys.argv[1:] if argv is None else argv))
    try:
        return int(args.func(args) or 0)
    except AippmsError as exc:
        print(f"aippms: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the output was piped into e.g. head, which stopped reading
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no error at exit
        return 0
    except OSError as exc:  # an output folder that cannot be made or written, a full disk, ...
        print(f"aippms: error: {exc}; check the path and its permissions.", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("aippms: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
