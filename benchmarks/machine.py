"""The machine a benchmark ran on, read from the system, for the scripts' result headers.

Every ``benchmarks/bench_*.py`` script prints :func:`describe_machine` with its figures, so a
result says which CPU (model from ``/proc/cpuinfo``, else :func:`platform.processor`, as a
sweep's ``sweep.json`` records it), how many cores the process may use, which BLAS libraries
numpy and scipy loaded (from ``threadpoolctl``: library, version, kernel and threads) and which
Python, numpy and scipy measured it.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

from aippms_opt.experiments.store import machine_info


def cpu_model() -> str:
    """The CPU's model name as the sweep records it (``/proc/cpuinfo``, else :mod:`platform`)."""
    return str(machine_info()["processor"])


def cores() -> int:
    """The number of cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def blas() -> list[str]:
    """One line per BLAS library loaded: which package bundles it, version, kernel, threads."""
    import numpy  # noqa: F401  (load the libraries threadpoolctl is to report)
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_info

    rows = []
    for info in threadpool_info():
        if info.get("user_api") != "blas":
            continue
        owner = Path(info["filepath"]).parent.name.split(".")[0]
        kernel = info.get("architecture") or "?"
        rows.append(
            f"{owner}: {info.get('internal_api')} {info.get('version')} ({kernel}, "
            f"{info.get('num_threads')} threads by default)"
        )
    return rows or ["no BLAS reported by threadpoolctl"]


def memory_gib() -> float | None:
    """Total memory in GiB from ``/proc/meminfo``, or None where it cannot be read."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return int(line.split()[1]) / 2**20
    except (OSError, ValueError, IndexError):
        pass
    return None


def describe_machine() -> str:
    """A one-paragraph Markdown description of this machine for a result file."""
    import numpy
    import scipy

    mem = memory_gib()
    parts = [f"`{cpu_model()}`", f"{cores()} cores"]
    if mem is not None:
        parts.append(f"{mem:.0f} GiB")
    parts.append(
        f"Python {platform.python_version()}, numpy {numpy.__version__}, scipy {scipy.__version__}"
    )
    variables = ("OPENBLAS_CORETYPE", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")
    env = [f"{k}={os.environ[k]}" for k in variables if os.environ.get(k)]
    text = "Machine: " + ", ".join(parts) + "; BLAS: " + "; ".join(blas())
    if env:
        text += " (" + ", ".join(env) + ")"
    return text + "."


if __name__ == "__main__":
    print(describe_machine())
