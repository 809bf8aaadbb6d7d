"""Benchmark of GP-PTO's trace objective with its exact gradient (docs/method.md §7).

For m candidates (a noisy straight-line trajectory, noise 0.25) and the 121 lattice query points,
with 0 and 40 prior observations: the median time of ``TraceObjective.value_and_grad`` under
``threadpool_limits(1)`` and with OpenBLAS's default threading, the relative error of the gradient
against central finite differences, and the ratio to a naive implementation (a refit from scratch
with ``np.linalg.inv`` and a Python loop over candidates for the gradient), measured in the same
run. A second table times one incremental ``GPBelief.add`` against a refit.

Run: ``.venv/bin/python benchmarks/bench_gp.py`` (about 25 s; prints Markdown).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from functools import partial

import numpy as np
from machine import describe_machine
from scipy.linalg import cholesky, solve_triangular
from threadpoolctl import threadpool_limits

from aippms_opt.gp import GPBelief, SquaredExponential, TraceObjective, se_kernel

KERNEL = SquaredExponential()  # docs/method.md §2: l = 0.1, variance 1
NOISE = 0.25


def lattice(n: int = 11) -> np.ndarray:
    g = np.linspace(0.0, 1.0, n)
    return np.array([[x, y] for x in g for y in g])


def interleaved_medians(
    fns: dict[str, tuple[Callable[[], object], int | None]], budget: float = 0.2, repeats: int = 15
) -> dict[str, float]:
    """Median time per call of each function, batches of all functions interleaved so that load
    from other users of the machine hits them alike; each entry is ``(fn, BLAS thread limit)``."""
    numbers = {}
    for name, (fn, threads) in fns.items():
        with threadpool_limits(threads):
            fn()
            t0 = time.perf_counter()
            fn()
            once = max(time.perf_counter() - t0, 1e-6)
        numbers[name] = max(1, int(budget / repeats / once))
    samples: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, (fn, threads) in fns.items():
            with threadpool_limits(threads):
                t0 = time.perf_counter()
                for _ in range(numbers[name]):
                    fn()
                samples[name].append((time.perf_counter() - t0) / numbers[name])
    return {name: statistics.median(v) for name, v in samples.items()}


def naive_value_and_grad(belief: GPBelief, Xq: np.ndarray, Xc: np.ndarray, nc: np.ndarray):
    """Textbook version: refit on [X; Xc] with an explicit inverse, gradient by a loop over points.

    J = tr K_qq - tr(K_qa S K_aq) with S = (K_aa + D)^{-1}, so dJ = -2 <S K_aq, dK_aq> + <R, dK_aa>
    with R = S K_aq K_qa S; for one coordinate of one candidate, dK_aq has one non-zero row and
    dK_aa one row and its column, built explicitly.
    """
    k, m, ls2 = belief.n_obs, len(Xc), KERNEL.length_scale**2
    Xa = np.vstack([belief.X, Xc])
    D = np.r_[belief.noise_var, nc] + belief.jitter
    Kaa = KERNEL(Xa, Xa) + np.diag(D)
    Kaq = KERNEL(Xa, Xq)
    S = np.linalg.inv(Kaa)
    SK = S @ Kaq
    value = KERNEL.variance * len(Xq) - float(np.sum(Kaq * SK))
    R = SK @ SK.T
    d_x = np.zeros((m, 2))
    for i in range(m):
        a = k + i
        for j in range(2):
            dkq = -Kaq[a] * (Xa[a, j] - Xq[:, j]) / ls2  # row a of dK_aq
            dka = -Kaa[a] * (Xa[a, j] - Xa[:, j]) / ls2  # row a of dK_aa (0 on the diagonal)
            d_x[i, j] = -2.0 * SK[a] @ dkq + 2.0 * R[a] @ dka
    d_noise = np.diag(R)[k:].copy()
    return value, d_x, d_noise


def reference_value_and_grad(Xq: np.ndarray, Xc: np.ndarray, nc: np.ndarray, jitter: float):
    """The docs/method.md §7 calibration recipe with no prior data: kernel matrices, one Cholesky,
    two triangular solves (scipy), matrix products for the gradient; fresh arrays every call."""
    ls2 = KERNEL.length_scale**2
    Kcq = se_kernel(Xc, Xq, KERNEL.length_scale, KERNEL.variance)
    Kcc = se_kernel(Xc, Xc, KERNEL.length_scale, KERNEL.variance)
    L = cholesky(Kcc + np.diag(nc + jitter), lower=True, check_finite=False)
    V = solve_triangular(L, Kcq, lower=True, check_finite=False)
    value = KERNEL.variance * len(Xq) - float(np.sum(V * V))
    W = solve_triangular(L, V, lower=True, trans="T", check_finite=False)
    P = W @ W.T
    E, Ec = -W * Kcq, P * Kcc
    d_x = 2.0 / ls2 * (E @ Xq + Ec @ Xc - (E.sum(1) + Ec.sum(1))[:, None] * Xc)
    return value, d_x, np.diag(P).copy()


def fd_error(obj: TraceObjective, Xc: np.ndarray, nc: np.ndarray, h: float = 1e-6) -> float:
    """Max |analytic - central difference| / max |gradient| over all locations and noises."""
    g = obj.value_and_grad(Xc, nc)
    fd = np.zeros_like(Xc)
    for i, j in np.ndindex(*Xc.shape):
        E = np.zeros_like(Xc)
        E[i, j] = h
        fd[i, j] = (obj.value(Xc + E, nc) - obj.value(Xc - E, nc)) / (2 * h)
    fdn = np.zeros_like(nc)
    for i in range(len(nc)):
        e = np.zeros_like(nc)
        e[i] = h
        fdn[i] = (obj.value(Xc, nc + e) - obj.value(Xc, nc - e)) / (2 * h)
    err_x = np.abs(g.d_x - fd).max() / np.abs(fd).max()
    err_n = np.abs(g.d_noise - fdn).max() / np.abs(fdn).max()
    return float(max(err_x, err_n))


def candidates(m: int, rng: np.random.Generator) -> np.ndarray:
    t = np.linspace(0.0, 1.0, m)[:, None]
    return np.clip(np.hstack([t, t]) + 0.05 * rng.normal(size=(m, 2)), 0.0, 1.0)


def ours_dx(obj: TraceObjective, Xc: np.ndarray, nc: np.ndarray) -> np.ndarray:
    return obj.value_and_grad(Xc, nc).d_x


def objective_table(ms: tuple[int, ...], ks: tuple[int, ...], fd: bool) -> list[str]:
    rows = [
        "| prior obs k | candidates m | value+grad 1 thread (ms) | default threads (ms) | "
        "docs/method.md §7 recipe (ms) | recipe / ours | naive inv + loop (ms) | naive / ours | "
        "value only (ms) | FD rel. error | max diff naive |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    Xq = lattice()
    for k in ks:
        rng = np.random.default_rng(k)
        belief = GPBelief(KERNEL)
        if k:
            belief.add_many(rng.random((k, 2)), rng.normal(size=k), NOISE)
        obj = TraceObjective(belief, Xq)
        for m in ms:
            Xc, nc = candidates(m, rng), np.full(m, NOISE)
            fns = {
                "single": (partial(obj.value_and_grad, Xc, nc), 1),
                "value": (partial(obj.value, Xc, nc), 1),
                "naive": (partial(naive_value_and_grad, belief, Xq, Xc, nc), 1),
            }
            if k == 0:
                ref_fn = partial(reference_value_and_grad, Xq, Xc, nc, belief.jitter)
                fns["reference"] = (ref_fn, 1)
                v, dx, _ = ref_fn()
                ref_diff = max(abs(v - obj.value(Xc, nc)), np.abs(dx - ours_dx(obj, Xc, nc)).max())
                assert ref_diff < 1e-9, ref_diff
            t = interleaved_medians(fns)
            # Measured apart: OpenBLAS threads spin after each call and would slow the others.
            t |= interleaved_medians({"threaded": (partial(obj.value_and_grad, Xc, nc), None)})
            with threadpool_limits(1):
                ours = obj.value_and_grad(Xc, nc)
                v, dx, dn = naive_value_and_grad(belief, Xq, Xc, nc)
                diff = max(abs(v - ours.value), np.abs(dx - ours.d_x).max())
                diff = max(diff, np.abs(dn - ours.d_noise).max())
                err = f"{fd_error(obj, Xc, nc):.1e}" if fd else "-"
            recipe = (
                f"{1e3 * t['reference']:.3f} | {t['reference'] / t['single']:.2f}"
                if "reference" in t
                else "- | -"
            )
            rows.append(
                f"| {k} | {m} | {1e3 * t['single']:.3f} | {1e3 * t['threaded']:.3f} | {recipe} | "
                f"{1e3 * t['naive']:.3f} | {t['naive'] / t['single']:.1f} | "
                f"{1e3 * t['value']:.3f} | {err} | {diff:.1e} |"
            )
    return rows


def add_table(ks: tuple[int, ...], n_add: int = 16) -> list[str]:
    """Mean time of ``add`` over ``n_add`` points appended to a copy of a belief with ``k``
    observations (within the copy's headroom, so no regrowth), vs one refit on ``k + 1``."""
    rows = [
        "| observations k | incremental add (ms, mean of 16) | refit on k+1 (ms) | refit / add |",
        "| ---: | ---: | ---: | ---: |",
    ]
    rng = np.random.default_rng(0)
    for k in ks:
        X, y = rng.random((k + n_add, 2)), rng.normal(size=k + n_add)
        base = GPBelief(KERNEL)
        base.add_many(X[:k], y[:k], NOISE)
        beliefs = [base.copy() for _ in range(10)]  # fresh ones, so timing never re-adds

        def grow(X=X, y=y, k=k, beliefs=beliefs) -> None:
            b = beliefs.pop()
            for i in range(k, k + n_add):
                b.add(X[i], y[i], NOISE)

        def refit(X=X, y=y, k=k) -> None:
            GPBelief(KERNEL).add_many(X[: k + 1], y[: k + 1], NOISE)

        with threadpool_limits(1):
            t_add = min(timeit_once(grow) for _ in range(10)) / n_add
            t_refit = min(timeit_once(refit) for _ in range(10))
        rows.append(f"| {k} | {1e3 * t_add:.3f} | {1e3 * t_refit:.3f} | {t_refit / t_add:.0f} |")
    return rows


def timeit_once(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="m in (21, 91), no FD check")
    args = parser.parse_args()
    ms = (21, 91) if args.quick else (21, 51, 91, 181)
    print(describe_machine() + "\n")
    print("### Trace objective with exact gradient (121 query points, noise 0.25)\n")
    print("\n".join(objective_table(ms, (0, 40), fd=not args.quick)))
    print("\n### Conditioning on one more observation\n")
    print("\n".join(add_table((100, 300, 800) if not args.quick else (100,))))


if __name__ == "__main__":
    main()
