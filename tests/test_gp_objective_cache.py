"""TraceObjective reuses the forward pass of the inputs it valued last, and only of those."""

from __future__ import annotations

import numpy as np
import pytest

from aippms_opt.gp import GPBelief, TraceObjective
from aippms_opt.problems import lattice_points


@pytest.fixture
def setting():
    rng = np.random.default_rng(3)
    belief = GPBelief()
    belief.add_many(rng.uniform(0, 1, (12, 2)), rng.normal(size=12), np.full(12, 0.25))
    X1 = rng.uniform(0, 1, (20, 2))
    X2 = rng.uniform(0, 1, (20, 2))
    noise = np.full(20, 0.25)
    noise[[3, 9]] = 1e-9
    return belief, lattice_points(11), X1, X2, noise


def _fresh(belief, Xq, X, noise):
    return TraceObjective(belief, Xq).value_and_grad(X, noise)


def _same(a, b):
    assert a.value == b.value
    np.testing.assert_array_equal(a.d_x, b.d_x)
    np.testing.assert_array_equal(a.d_noise, b.d_noise)


def test_gradient_after_value_of_the_same_inputs_equals_a_fresh_one(setting):
    belief, Xq, X1, _, noise = setting
    obj = TraceObjective(belief, Xq)
    v = obj.value(X1, noise)
    g = obj.value_and_grad(X1.copy(), noise.copy())
    assert g.value == v
    _same(g, _fresh(belief, Xq, X1, noise))


def test_other_inputs_in_between_are_recomputed(setting):
    belief, Xq, X1, X2, noise = setting
    obj = TraceObjective(belief, Xq)
    obj.value(X1, noise)
    obj.value(X2, noise)  # same size: overwrites the scratch arrays
    _same(obj.value_and_grad(X1, noise), _fresh(belief, Xq, X1, noise))
    other_noise = noise.copy()
    other_noise[0] = 1e-9  # a drill moved: same points, other noise
    _same(obj.value_and_grad(X1, other_noise), _fresh(belief, Xq, X1, other_noise))


def test_inputs_changed_in_place_are_not_mistaken_for_the_cached_ones(setting):
    belief, Xq, X1, _, noise = setting
    obj = TraceObjective(belief, Xq)
    X = X1.copy()
    obj.value(X, noise)
    X[5] += 0.01  # the caller mutates its array after the call
    _same(obj.value_and_grad(X, noise), _fresh(belief, Xq, X, noise))
    assert obj.value(X, noise) == _fresh(belief, Xq, X, noise).value


def test_same_points_other_noises_reuse_the_kernels_bit_for_bit(setting):
    """Only the noise changed (a drill moved): the cached kernel rows and posterior covariances
    give exactly the numbers of a fresh objective, also after a weighted gradient (which takes
    over a scratch array) and back to the first noise."""
    belief, Xq, X1, _, noise = setting
    obj = TraceObjective(belief, Xq)
    moved = noise.copy()
    moved[[3, 9]] = 0.25
    moved[[4, 15]] = 1e-9
    obj.value(X1, noise)
    assert obj.value(X1, moved) == _fresh(belief, Xq, X1, moved).value
    _same(obj.value_and_grad(X1, moved), _fresh(belief, Xq, X1, moved))
    w = np.linspace(0.5, 2.0, len(Xq))
    weighted = obj.value_and_grad(X1, moved, weights=w)
    ref = TraceObjective(belief, Xq).value_and_grad(X1, moved, weights=w)
    _same(weighted, ref)
    _same(obj.value_and_grad(X1, noise), _fresh(belief, Xq, X1, noise))


def test_integrated_objective_same_points_other_noises_bit_for_bit(setting):
    from aippms_opt.gp_integrated import IntegratedVarianceObjective

    belief, _, X1, X2, noise = setting
    box = ((0.0, 0.0), (1.0, 1.0))
    obj = IntegratedVarianceObjective(belief, box)
    moved = noise.copy()
    moved[[3, 9]] = 0.25
    moved[[0, 7]] = 1e-9
    for X, n in ((X1, noise), (X1, moved), (X2, moved), (X1, noise), (X1, moved)):
        got = obj.value_and_grad(X, n)
        _same(got, IntegratedVarianceObjective(belief, box).value_and_grad(X, n))
        assert obj.value(X, n) == got.value
