"""Assemble BENCHMARKS.md from the per-area result files in benchmarks/results/.

Each ``benchmarks/bench_*.py`` script writes its own Markdown (with the exact command and the
machine) to ``benchmarks/results/<area>.md``; this script stitches them together in a fixed order:

    .venv/bin/python benchmarks/collect.py
"""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ORDER = [
    "gp",
    "sensing",
    "solvers",
    "constrained",
    "optim",
    "gp_pto",
    "baselines",
    "problems",
    "experiments",
    "reliability",
    "performance",
    "performance_horizon",
    "performance_ergodic",
    "performance_descent",
]

HEADER = """# Benchmarks

Every figure below was measured on this project's machine (2 cores, `Intel(R) Xeon(R) Processor`,
24 GiB, Python 3.11, numpy 2.4 with OpenBLAS, single-threaded BLAS unless a row says otherwise) by
the command given in its section. The cores were shared with other jobs during most runs, so
absolute times are inflated and noisy; the ratios, always measured in the same run, are the figures
to compare. Small matrices run single-threaded on purpose (docs/method.md §7: OpenBLAS threading
makes the GP objective 10-400x slower at these sizes). Regenerate this file with
`.venv/bin/python benchmarks/collect.py` after rerunning the scripts.

## Summary

| what | figure | paper / target |
| --- | --- | --- |
{summary}

"""


def main() -> None:
    parts = []
    for name in ORDER:
        path = ROOT / "benchmarks" / "results" / f"{name}.md"
        if path.exists():
            text = path.read_text().strip()
            # demote the section's own title one level below the page title
            lines = text.splitlines()
            if lines and lines[0].startswith("# "):
                lines[0] = "#" + lines[0]
            parts.append("\n".join(lines))
    summary_path = ROOT / "benchmarks" / "results" / "summary.md"
    summary = summary_path.read_text().strip() if summary_path.exists() else ""
    out = HEADER.format(summary=summary) + "\n\n".join(parts) + "\n"
    (ROOT / "BENCHMARKS.md").write_text(out)
    print(f"wrote {ROOT / 'BENCHMARKS.md'} ({len(parts)} sections)")


if __name__ == "__main__":
    main()
