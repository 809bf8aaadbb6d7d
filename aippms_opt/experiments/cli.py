"""``aippms bench``, ``aippms plot`` and ``aippms report`` (hooked into :mod:`aippms_opt.cli`).

Examples::

    aippms bench --out runs/paper --workers 2                      # the paper's 2700 runs
    aippms bench --methods random,mcts-dpw --budgets 30 --sigmas 0.5 --trials 5 --out runs/try \\
        -O mcts-dpw:n_iterations=20
    aippms bench --out runs/paper --scheduler tcp://10.0.0.5:8786  # on a Dask cluster
    aippms plot runs/paper                                         # figures + runs/paper/report.md
    aippms report runs/paper --out runs/paper/REPORT.md
    aippms bench --methods gp-pto,ergodic --seeds 101-150 --out runs/unseen   # unseen worlds
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from aippms_opt.cli_options import (
    add_field_args,
    belief_options,
    field_world,
    parse_formats,
    parse_options,
    register_planners,
)
from aippms_opt.errors import AippmsError, PlannerError, ProblemError, UsageError

if TYPE_CHECKING:  # pragma: no cover
    from aippms_opt.experiments.table import FolderAudit, SweepTables

__all__ = [
    "add_parsers",
    "parse_method_options",
    "parse_list",
    "parse_example",
    "parse_seeds",
    "refuse_overwrite",
    "check_scheduler_address",
    "FIGURE_MARKER",
]


def parse_list(text: str, label: str, kind: type = float) -> tuple:
    """``"30,60,100"`` -> ``(30.0, 60.0, 100.0)`` (``kind`` float or str)."""
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise ProblemError(f"--{label} needs a comma-separated list, got {text!r}.")
    if kind is str:
        return tuple(items)
    try:
        return tuple(kind(t) for t in items)
    except ValueError as exc:
        raise ProblemError(f"--{label} must be numbers separated by commas, got {text!r}.") from exc


def parse_method_options(items: list[str] | None, methods: tuple[str, ...]) -> dict[str, dict]:
    """``["mcts-dpw:n_iterations=20", ...]`` -> ``{"mcts-dpw": {"n_iterations": 20}}``."""
    raw: dict[str, list[str]] = {}
    for item in items or ():
        method, sep, rest = item.partition(":")
        if not sep or "=" not in rest or "=" in method:
            raise PlannerError(
                f"--option takes METHOD:KEY=VALUE (e.g. mcts-dpw:n_iterations=20), got {item!r}."
            )
        method = method.strip()
        if method not in methods:
            raise PlannerError(
                f"--option {item!r} names method {method!r}, which is not in --methods "
                f"{','.join(methods)}."
            )
        raw.setdefault(method, []).append(rest)
    # one parse per method, so that dotted keys (solver_options.eps_abs=...) merge
    return {method: parse_options(rest) for method, rest in raw.items()}


def parse_example(text: str | None) -> tuple[float, float, int] | None:
    """``"b60_s1.0:3"`` -> ``(60.0, 1.0, 3)``; ``"b60_s1.0"`` means seed 0."""
    if text is None:
        return None
    import re

    m = re.fullmatch(r"b([0-9.]+)_s([0-9.]+)(?::([0-9]+))?", text.strip())
    if m is None:
        raise ProblemError(f"--example takes CASE[:SEED], e.g. b60_s1.0:0, got {text!r}.")
    try:
        return float(m[1]), float(m[2]), int(m[3] or 0)
    except ValueError as exc:
        raise ProblemError(f"--example {text!r}: {exc}.") from exc


_PARTIAL_HELP = (
    "report on the valid runs of a folder with missing, corrupt, duplicated or foreign runs (or a "
    "sweep still running); every table then states its n (default: refuse, listing them)"
)


_FORCE_HELP = (
    "overwrite an existing output that this command did not write (default: refuse; outputs in "
    "the sweep folder and reports/figure folders written by aippms are always overwritten)"
)
#: Left in a figure folder by ``aippms plot``: the folder's figures are its own to overwrite.
FIGURE_MARKER = ".aippms-figures"


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"101-150"`` -> ``(101, ..., 150)``; ``"1-3,7"`` -> ``(1, 2, 3, 7)`` (``--seeds``)."""
    import re

    seeds: list[int] = []
    for item in (t.strip() for t in text.split(",")):
        m = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", item)
        if m is None or len(item) > 40:
            raise UsageError(
                f"--seeds takes seeds >= 0 as ranges and lists, e.g. 101-150 or 1-3,7; got "
                f"{text!r}."
            )
        lo, hi = int(m[1]), int(m[2] or m[1])
        if hi < lo or hi - lo >= 1_000_000:
            raise UsageError(f"--seeds range {item!r} must run upwards (e.g. 101-150).")
        seeds.extend(range(lo, hi + 1))
    if len(set(seeds)) != len(seeds):
        raise UsageError(f"--seeds {text!r} names a seed twice.")
    return tuple(seeds)


def refuse_overwrite(path: Path, *, force: bool, ours: bool, what: str, flag: str) -> None:
    """Refuse to overwrite the existing ``path`` that this command did not write (``ours``)
    unless ``force``; the message names the file and the two ways forward."""
    if force or ours or not (path.exists() or path.is_symlink()):
        return
    raise UsageError(
        f"{path} exists and was not written by aippms; refusing to overwrite it with {what}. "
        f"Choose another {flag}, or add --force to overwrite it."
    )


def _report_is_ours(path: Path, folder: Path) -> bool:
    """A report path is ours to overwrite when it is inside the sweep folder or ends with the
    marker line of a report written by aippms."""
    from aippms_opt.experiments.report import REPORT_MARKER

    if _inside(path, folder):
        return True
    try:
        with open(path, "rb") as fh:
            fh.seek(max(0, path.stat().st_size - 4096))
            tail = fh.read(4096)
    except OSError:
        return False
    return path.is_file() and REPORT_MARKER.encode() in tail


def _figures_are_ours(fig_dir: Path, folder: Path) -> bool:
    if not fig_dir.exists() or _inside(fig_dir, folder) or (fig_dir / FIGURE_MARKER).exists():
        return True
    return fig_dir.is_dir() and not any(fig_dir.iterdir())


def check_scheduler_address(address: str) -> None:
    """Refuse a ``--scheduler`` that is not ``[PROTOCOL://]HOST:PORT`` before connecting."""
    import re

    if re.fullmatch(r"inproc://\S+", address):  # a scheduler in this process (tests, notebooks)
        return
    m = re.fullmatch(r"(?:(tcp|tls|ucx|ws|wss)://)?([^\s:/]+|\[[0-9a-fA-F:]+\]):(\d{1,5})", address)
    if m is None or not 0 < int(m[3]) < 65536:
        raise UsageError(
            f"--scheduler takes a Dask scheduler address PROTOCOL://HOST:PORT (e.g. "
            f"tcp://10.0.0.5:8786), got {address!r}."
        )


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add the ``bench``, ``plot`` and ``report`` subcommands to the ``aippms`` parser."""
    from aippms_opt.experiments.spec import PAPER_METHODS

    bench = sub.add_parser(
        "bench",
        help="run the benchmark sweep (resumable, parallel)",
        description="Run every (method, case, seed) on identical worlds; one record per run under "
        "OUT/records, a table per run in OUT/table.csv and OUT/table.parquet. Rerunning the same "
        "command skips finished runs.",
    )
    bench.add_argument(
        "--methods",
        default=",".join(PAPER_METHODS),
        help=f"comma-separated planner names (default {','.join(PAPER_METHODS)})",
    )
    bench.add_argument("--budgets", default="30,60,100", help="budgets b (default 30,60,100)")
    bench.add_argument("--sigmas", default="0.1,0.5,1.0", help="sigma_s values (0.1,0.5,1.0)")
    bench.add_argument("--trials", type=int, default=50, help="seeds 0..trials-1 per case (50)")
    bench.add_argument(
        "--seeds",
        default=None,
        metavar="LIST",
        help="the seeds instead of --trials: ranges and lists, e.g. 101-150 or 1-3,7 (worlds "
        "the methods were not tuned on)",
    )
    bench.add_argument("--out", required=True, help="sweep folder (created or resumed)")
    bench.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    bench.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="Dask scheduler address (tcp://host:port); needs aippms_opt[dask]",
    )
    bench.add_argument(
        "--retry-failed",
        action="store_true",
        help="rerun runs that ended in an error (default: keep them)",
    )
    bench.add_argument(
        "--option",
        "-O",
        action="append",
        metavar="METHOD:KEY=VALUE",
        help="planner setting, repeatable (e.g. -O mcts-dpw:n_iterations=20, nested: -O "
        "gp-pto:solver_options.eps_abs=1e-6)",
    )
    bench.add_argument(
        "--family",
        default="paper",
        metavar="FAMILY[:CASE,...]",
        help="case family: 'paper' (default: --budgets x --sigmas) or 'unknown' (worlds the "
        "prior does not know, one sweep per case in OUT/CASE; its cases set budget, sigma_s and "
        "map); e.g. unknown:ls0.05,jacksboro",
    )
    bench.add_argument("--n", type=int, default=None, help="lattice size n of every world (11)")
    bench.add_argument("--map-family", default=None, help="'paper' (default), 'gp' or 'jacksboro'")
    add_field_args(bench)
    bench.add_argument(
        "--world",
        action="append",
        metavar="KEY=VALUE",
        help="other RoverProblem setting, repeatable (e.g. --world p_g=0.9)",
    )
    bench.add_argument(
        "--register",
        action="append",
        metavar="NAME=MODULE:CLASS",
        help="register your own planner class for this sweep (a module, not a file; "
        "PYTHONPATH=. for one in the current folder), repeatable",
    )
    bench.add_argument("--no-progress", action="store_true", help="no progress bar")
    bench.add_argument(
        "--dry-run",
        action="store_true",
        help="print what would run and what is already done, and every option conflict the "
        "real run would refuse, then stop",
    )
    bench.set_defaults(func=cmd_bench)

    plot = sub.add_parser("plot", help="the paper's figures and a Markdown report of a sweep")
    plot.add_argument("dir", help="sweep folder (the --out of 'aippms bench')")
    plot.add_argument("--figures", default=None, help="figure folder (default DIR/figures)")
    plot.add_argument("--report", default=None, help="report path (default DIR/report.md)")
    plot.add_argument(
        "--example",
        default=None,
        metavar="CASE[:SEED]",
        help="world of the example-trajectory figure (default b60_s1.0:0)",
    )
    plot.add_argument(
        "--reference", default=None, help="method the paired comparison is against (default gp-pto)"
    )
    plot.add_argument("--dpi", type=int, default=110, help="PNG resolution (110)")
    plot.add_argument(
        "--format",
        default=None,
        metavar="FMT[,FMT]",
        help="figure formats, comma-separated: png, svg, pdf (default png)",
    )
    plot.add_argument("--allow-partial", action="store_true", help=_PARTIAL_HELP)
    plot.add_argument("--force", action="store_true", help=_FORCE_HELP)
    plot.set_defaults(func=cmd_plot)

    report = sub.add_parser("report", help="only the Markdown report (links existing figures)")
    report.add_argument("dir", help="sweep folder")
    report.add_argument("--out", default=None, help="report path (default DIR/report.md)")
    report.add_argument("--reference", default=None, help="paired-comparison reference method")
    report.add_argument("--title", default="Benchmark sweep", help="report title")
    report.add_argument("--allow-partial", action="store_true", help=_PARTIAL_HELP)
    report.add_argument("--force", action="store_true", help=_FORCE_HELP)
    report.set_defaults(func=cmd_report)


def _world(args: argparse.Namespace) -> dict[str, Any]:
    world = parse_options(args.world)
    world.update(field_world(args))
    if args.n is not None:
        world["n"] = args.n
    if args.map_family is not None:
        world["map_family"] = args.map_family
    return world


def _with_belief_options(options: dict, methods: tuple[str, ...], args: argparse.Namespace) -> dict:
    """Every method gets the belief-layer settings of ``--hyperparameters`` and friends."""
    extra = belief_options(args)
    if extra:
        for m in methods:
            options[m] = {**extra, **options.get(m, {})}
    return options


def bench_conflicts(args: argparse.Namespace, spec: Any, targets: dict[str, str]) -> list[str]:
    """What ``aippms bench`` would refuse for these options, checked without running or writing
    anything: the worker count, dask installed for --scheduler, and a sweep folder
    made with other world settings, options or planner classes."""
    from aippms_opt.experiments.store import check_folder

    found = []
    if args.workers < 1:
        found.append(f"--workers must be an integer >= 1, got {args.workers}.")
    out = Path(args.out)
    probe = out
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        found.append(
            f"cannot write into {probe}{'' if probe == out else f' (to create {out})'}: check "
            "the path and its permissions, or choose another --out."
        )
    elif out.is_dir() and (out / "records").is_dir():
        for sub_dir in [out / "records", *sorted((out / "records").glob("*/*"))]:
            if not os.access(sub_dir, os.W_OK | os.X_OK):
                found.append(f"cannot write into {sub_dir}: check its permissions.")
                break
    if args.scheduler is not None:
        try:
            import dask.distributed  # noqa: F401
        except ImportError as exc:
            found.append(
                f"--scheduler needs dask.distributed, which is not installed ({exc}); install it "
                'with pip install "aippms_opt[dask]".'
            )
    try:
        check_folder(Path(args.out), spec, targets)
    except AippmsError as exc:
        found.append(str(exc))
    return found


def _bench_family(args: argparse.Namespace) -> int:
    """``aippms bench --family F``: one sweep per case of F, in ``OUT/<case>``."""
    from aippms_opt.problems import family_cases

    code = 0
    for case in family_cases(args.family):
        world = dict(case.world)
        sub = argparse.Namespace(**vars(args))
        sub.family = "paper"
        sub.budgets, sub.sigmas = f"{case.budget:g}", f"{case.sigma_s:g}"
        sub.out = str(Path(args.out) / case.name)
        sub.map_family = world.pop("map_family", args.map_family)
        sub.n = world.pop("n", args.n)
        sub.world = [f"{k}={v!r}" for k, v in world.items()] + list(args.world or [])
        print(f"case {case.name}: {case.description}")
        code = max(code, cmd_bench(sub))
    return code


def cmd_bench(args: argparse.Namespace) -> int:
    """``aippms bench``: build the sweep, run what is missing, report where things are."""
    if getattr(args, "family", "paper") != "paper":
        return _bench_family(args)
    from aippms_opt.experiments.spec import SweepSpec
    from aippms_opt.experiments.store import record_state
    from aippms_opt.experiments.sweep import run_sweep

    if args.scheduler is not None:
        check_scheduler_address(args.scheduler)
    register_planners(args.register)
    methods = parse_list(args.methods, "methods", str)
    seeds = None if args.seeds is None else parse_seeds(args.seeds)
    spec = SweepSpec(
        methods=methods,
        budgets=parse_list(args.budgets, "budgets"),
        sigmas=parse_list(args.sigmas, "sigmas"),
        trials=args.trials if seeds is None else len(seeds),
        options=_with_belief_options(parse_method_options(args.option, methods), methods, args),
        world=_world(args),
        seeds=seeds,
    )
    out = Path(args.out)
    if args.dry_run:
        targets = spec.check_planners()
        conflicts = bench_conflicts(args, spec, targets)
        if conflicts:
            raise UsageError(
                f"the sweep would refuse to run ({len(conflicts)} problem"
                f"{'s' if len(conflicts) > 1 else ''}):\n  " + "\n  ".join(conflicts)
            )
        states = [record_state(out, t) for t in spec.tasks(targets)]
        done, failed = states.count("done"), states.count("failed")
        corrupt = states.count("corrupt")
        todo = states.count("missing") + corrupt + (failed if args.retry_failed else 0)
        print(
            f"{spec.n_tasks} runs: {done} done, {failed} failed, {todo} to run"
            + (f" ({corrupt} of them corrupt records, to be redone)" if corrupt else "")
            + f" ({len(methods)} methods x {len(spec.budgets)} budgets x {len(spec.sigmas)} sigmas "
            f"x {spec.trials} seeds)."
        )
        return 0
    try:
        summary = run_sweep(
            spec,
            out,
            workers=args.workers,
            scheduler=args.scheduler,
            retry_failed=args.retry_failed,
            progress=not args.no_progress,
        )
    except KeyboardInterrupt:
        states = [record_state(out, t) for t in spec.tasks()]
        saved = states.count("done") + states.count("failed")
        print(
            f"\naippms: interrupted; {saved} of {spec.n_tasks} runs are saved in {out}. Rerun the "
            "same command to finish the rest."
        )
        return 130
    print(bench_summary(summary))
    return 0 if summary.succeeded > 0 or summary.total == 0 else 1


def bench_summary(summary: Any) -> str:
    """What ``aippms bench`` prints at the end of a sweep (a :class:`SweepSummary`)."""
    out = summary.out
    kept = ""
    if summary.skipped_failed:
        kept = (
            f" ({summary.skipped_failed} of them recorded as failed; rerun with --retry-failed "
            "to run them again)"
        )
    lines = [
        f"{summary.ran} runs done in {summary.elapsed:.1f} s ({len(summary.failed)} failed), "
        f"{summary.skipped} already there{kept}; {summary.total} in the sweep."
    ]
    if summary.corrupt:
        lines.append(
            f"{len(summary.corrupt)} corrupt record(s) found and run again: "
            + ", ".join(k for k, _ in summary.corrupt[:5])
            + (" ..." if len(summary.corrupt) > 5 else "")
        )
    if summary.worker_deaths:
        lines.append(
            f"{len(summary.worker_deaths)} run(s) were in flight when a worker process died and "
            "were run again one at a time."
        )
    if summary.failed:
        shown = ", ".join(summary.failed[:5]) + (" ..." if len(summary.failed) > 5 else "")
        lines.append(
            f"failed: {shown}\n  (errors in table.csv and each record; after a fix, rerun with "
            "--retry-failed)"
        )
    if summary.total and summary.succeeded == 0:
        counts: dict[str, int] = {}
        for message in summary.errors.values():
            counts[message] = counts.get(message, 0) + 1
        top = sorted(counts.items(), key=lambda kv: -kv[1])[:3]
        lines.append(
            f"aippms: error: every run of the sweep failed ({len(summary.errors)} error records):"
        )
        lines += [f"  {n} x {message}" for message, n in top]
        lines.append(
            "  fix the cause (see the tracebacks in the records), then rerun with --retry-failed."
        )
        return "\n".join(lines)
    lines.append(f"table: {out / 'table.csv'}  (and table.parquet); figures: aippms plot {out}")
    return "\n".join(lines)


def _sweep_dir(text: str) -> Path:
    path = Path(text)
    if not path.is_dir():
        raise AippmsError(f"no sweep folder at {text}; run 'aippms bench --out {text}'.")
    return path


def _inside(path: Path, folder: Path) -> bool:
    try:
        path.resolve().relative_to(folder.resolve())
    except ValueError:
        return False
    return True


def _audited_tables(
    folder: Path, allow_partial: bool, outputs: list[Path]
) -> tuple[SweepTables, FolderAudit]:
    """The checked tables of ``folder`` (refusing a partial folder unless ``allow_partial``);
    ``table.csv`` and the Parquet tables are rewritten only when every output goes into the
    folder anyway (so a read-only folder works with outputs elsewhere)."""
    import sys

    from aippms_opt.experiments.table import checked_tables, write_tables

    tables, audit = checked_tables(folder, allow_partial=allow_partial)
    for line in audit.problems():
        print(f"aippms: warning: {line}", file=sys.stderr)
    if audit.complete and all(_inside(p, folder) for p in outputs):
        write_tables(folder, tables)
    return tables, audit


def cmd_plot(args: argparse.Namespace) -> int:
    """``aippms plot``: every figure as PNG and the Markdown report that embeds them."""
    from aippms_opt.experiments.figures import plot_sweep
    from aippms_opt.experiments.report import write_report

    formats = parse_formats(args.format)
    folder = _sweep_dir(args.dir)
    fig_dir = Path(args.figures) if args.figures else folder / "figures"
    report_path = Path(args.report) if args.report else folder / "report.md"
    refuse_overwrite(
        fig_dir,
        force=args.force,
        ours=_figures_are_ours(fig_dir, folder),
        what="the sweep's figures",
        flag="--figures folder",
    )
    refuse_overwrite(
        report_path,
        force=args.force,
        ours=_report_is_ours(report_path, folder),
        what="the report",
        flag="--report path",
    )
    tables, audit = _audited_tables(folder, args.allow_partial, [fig_dir, report_path])
    paths = plot_sweep(
        folder,
        fig_dir,
        tables=tables,
        example=parse_example(args.example),
        dpi=args.dpi,
        formats=formats,
    )
    if not _inside(fig_dir, folder):
        (fig_dir / FIGURE_MARKER).write_text(f"figures of the sweep {folder.resolve()}\n")
    report = write_report(
        folder, report_path, tables=tables, figures=paths, reference=args.reference, audit=audit
    )
    for p in paths.values():
        print("wrote " + ", ".join(str(p.with_suffix("." + f)) for f in formats))
    print(f"wrote {report}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    """``aippms report``: the Markdown report alone (tables, and links to existing figures)."""
    from aippms_opt.experiments.report import write_report
    from aippms_opt.experiments.store import SweepFolderError

    folder = _sweep_dir(args.dir)
    report_path = Path(args.out) if args.out else folder / "report.md"
    refuse_overwrite(
        report_path,
        force=args.force,
        ours=_report_is_ours(report_path, folder),
        what="the report",
        flag="--out path",
    )
    tables, audit = _audited_tables(folder, args.allow_partial, [report_path])
    if not len(tables.runs):
        raise SweepFolderError(
            f"{folder} has no valid runs to report on (even with --allow-partial); run "
            f"'aippms bench --out {folder}' first."
        )
    path = write_report(
        folder,
        report_path,
        tables=tables,
        reference=args.reference,
        title=args.title,
        audit=audit,
    )
    print(f"wrote {path}")
    return 0
