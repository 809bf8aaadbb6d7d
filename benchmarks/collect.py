"""Assemble BENCHMARKS.md from the per-area result files in benchmarks/results/.

Each ``benchmarks/bench_*.py`` script prints its own Markdown (with the exact command and the
machine it measured, ``benchmarks/machine.py``), kept as ``benchmarks/results/<area>.md``; this
script stitches them together in a fixed order under the summary table
(``benchmarks/results/summary.md``)::

    .venv/bin/python benchmarks/collect.py            # rewrite BENCHMARKS.md
    .venv/bin/python benchmarks/collect.py --check    # exit 1 if BENCHMARKS.md is out of date
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
ORDER = [
    "gp",
    "sensing",
    "solvers",
    "constrained",
    "optim",
    "gp_pto",
    "baselines",
    "coverage",
    "belief",
    "problems",
    "experiments",
    "reliability",
    "blas_spread",
    "performance",
    "realtime",
    "performance_horizon",
]

HEADER = """# Benchmarks

The current figures by area, each with its command and the machine it ran on (most: a 2-core Intel
Xeon shared with other jobs, so compare the ratios of one run, not absolute times). Planning runs
single-threaded BLAS (docs/method.md §7). What changed is in CHANGELOG.md. Regenerate with
`.venv/bin/python benchmarks/collect.py` from `benchmarks/results/<area>.md`.

## Summary

| what | figure | paper / aim |
| --- | --- | --- |
{summary}

"""


def render(results: Path = RESULTS) -> str:
    """The text of BENCHMARKS.md from the result files in ``results``.

    Raises
    ------
    FileNotFoundError
        When a file of :data:`ORDER` or ``summary.md`` is missing.
    """
    parts = []
    for name in ORDER:
        lines = (results / f"{name}.md").read_text().strip().splitlines()
        if lines and lines[0].startswith("# "):
            lines[0] = "#" + lines[0]  # the section's title one level below the page title
        parts.append("\n".join(lines))
    summary = (results / "summary.md").read_text().strip()
    return HEADER.format(summary=summary) + "\n\n".join(parts) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only check BENCHMARKS.md")
    args = parser.parse_args(argv)
    try:
        text = render()
    except FileNotFoundError as exc:
        print(f"collect.py: {exc.filename} is missing; add it or remove it from ORDER.")
        return 2
    target = ROOT / "BENCHMARKS.md"
    if args.check:
        current = target.read_text() if target.exists() else ""
        print("BENCHMARKS.md is up to date" if current == text else "BENCHMARKS.md is out of date")
        return 0 if current == text else 1
    target.write_text(text)
    print(f"wrote {target} ({len(ORDER)} sections, {text.count(chr(10))} lines)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
