"""MCTS-DPW on the grid belief MDP (Ott et al. 2022; docs/method.md §4).

The belief MDP
    A state is (the GP belief over the n x n lattice as posterior mean ``mu [N]`` and covariance
    ``Sigma [N, N]`` with N = n^2, the rover's cell, the energy spent). Actions are the feasible
    grid actions (:mod:`~aippms_opt.planners.grid_common`). Taking one reads at lattice point
    ``k`` (the next cell for a move, the current cell for wait and drill) with noise ``s``
    (sigma_s^2 or the drill's 1e-9); the reading ``y`` is drawn from the belief,
    ``y ~ N(mu_k, Sigma_kk + s)``, never from the true map, and conditions the belief by the
    rank-one update (Sigma_k = Sigma[:, k])::

        mu'    = mu + Sigma_k (y - mu_k) / (Sigma_kk + s)
        Sigma' = Sigma - Sigma_k Sigma_k^T / (Sigma_kk + s)

    The reward is the drop of the summed lattice variance, ``|Sigma_k|^2 / (Sigma_kk + s)``
    (paper eq. 2, Tr Sigma before minus after), which does not depend on ``y``; ``y`` is still part
    of the state (it moves the mean), so progressive widening over readings is meaningful.

The search (MCTS.jl's DPW, the authors' solver), rebuilt from the current belief at every step
    ``n_iterations`` simulations of depth ``depth``. In a state node visited N times a new action is
    added while ``#children <= k_action N^alpha_action`` (k_action = 10000: every feasible action
    is tried, in a random order); the action is chosen by UCB ``Q + c sqrt(log N / n)``; after an
    action visited n times a new reading is sampled while ``#outcomes <= k_state n^alpha_state``,
    otherwise a stored outcome is revisited uniformly at random. A new state is valued by a
    uniformly random rollout over feasible actions to the remaining depth (discount 1).
    The executed action is the root's most visited one (ties: higher Q; docs/method.md §4);
    MCTS.jl returns the highest-Q action by default (``final_action="q"``).

Representation
    Node covariances are kept low-rank relative to the root, ``Sigma = Sigma_root - V V^T`` with
    ``V [N, depth]`` (one column ``Sigma_k / sqrt(Sigma_kk + s)`` per reading), so an update costs
    O(N depth) instead of O(N^2). The root belief comes from ``GPBelief.predict(lattice,
    full_cov=True)``. The jittered start is modelled as its lattice cell (readings there are
    attributed to the cell's lattice point) and, below the root, moves cost their grid cost; the
    root's own actions use the actual step costs, so the executed step is always feasible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from aippms_opt.errors import PlannerError
from aippms_opt.planners.base import Plan, Planner, RoverState, check_rng, noise_variances
from aippms_opt.planners.grid_common import (
    GridStep,
    GridWorld,
    build_settings,
)
from aippms_opt.problems import GRID_ACTIONS, MOVES
from aippms_opt.settings import Choice, Integer, Number, setting, validate

if TYPE_CHECKING:  # pragma: no cover
    from aippms_opt.gp import GPBelief
    from aippms_opt.problems import WorldFacts

__all__ = ["MCTSSettings", "MCTSDPWPlanner", "rank_one_update", "FINAL_ACTIONS"]

FINAL_ACTIONS = ("visits", "q")
_TOL = 1e-9
_MIN_DENOM = 1e-15  # a reading whose predictive variance is below this teaches nothing


def rank_one_update(
    mean: np.ndarray, cov: np.ndarray, k: int, y: float, noise_var: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """Condition a lattice posterior on ``y`` read at point ``k`` with noise ``noise_var``.

    Returns new ``(mean [N], cov [N, N], trace_drop)``; the inputs are not modified. This is the
    dense reference form of the update the planner applies in low-rank form.
    """
    c = cov[:, k].copy()
    denom = float(c[k]) + noise_var
    if denom <= _MIN_DENOM:
        return mean.copy(), cov.copy(), 0.0
    return mean + c * ((y - mean[k]) / denom), cov - np.outer(c, c / denom), float(c @ c) / denom


@dataclass(frozen=True)
class MCTSSettings:
    """Settings of MCTS-DPW; defaults are the paper's (docs/method.md §4).

    Attributes
    ----------
    depth
        Search depth in steps, tree and rollout together (>= 1; 5).
    n_iterations
        Simulations per planning call (>= 1; 100).
    exploration_constant
        UCB constant c (>= 0; 1.0).
    k_state, alpha_state
        Progressive widening over readings: a new outcome while ``#outcomes <= k n^alpha``
        (k > 0, alpha in [0, 1]; 0.5, 0.5).
    k_action, alpha_action
        Progressive widening over actions (k > 0, alpha in [0, 1]; 10000 tries every action, 0.5).
    discount
        Discount per step in (0, 1] (1).
    final_action
        "visits" (most visited root action, default) or "q" (highest mean return, MCTS.jl's rule).
    """

    depth: int = setting(5, Integer(1))
    n_iterations: int = setting(100, Integer(1))
    exploration_constant: float = setting(1.0, Number(0.0))
    k_state: float = setting(0.5, Number(0.0, strict_min=True))
    alpha_state: float = setting(0.5, Number(0.0, 1.0))
    k_action: float = setting(10000.0, Number(0.0, strict_min=True))
    alpha_action: float = setting(0.5, Number(0.0, 1.0))
    discount: float = setting(1.0, Number(0.0, 1.0, strict_min=True))
    final_action: str = setting("visits", Choice(FINAL_ACTIONS))

    def __post_init__(self) -> None:
        validate(self)


# ----------------------------------------------------------------------------------------------
# the tree


class _State:
    """A belief-MDP state node: lattice cell, energy spent, low-rank posterior, the last reading.

    ``reading`` is ``(lattice index, value, noise variance)`` of the reading that led here
    (``None`` at the root); ``mean`` and ``Sigma_root - V V^T`` are the posterior after it.
    """

    __slots__ = ("cell", "spent", "mean", "V", "reading", "total_n", "children", "untried")

    def __init__(
        self,
        cell: int,
        spent: float,
        mean: np.ndarray,
        V: np.ndarray,
        reading: tuple[int, float, float] | None = None,
    ) -> None:
        self.cell, self.spent, self.mean, self.V, self.reading = cell, spent, mean, V, reading
        self.total_n = 0
        self.children: list[_Action] = []
        self.untried: list[tuple] | None = None  # lazily: shuffled feasible transitions


class _Action:
    """An action node: transition (action, next cell, cost, read cell, noise), n, Q, outcomes."""

    __slots__ = ("move", "n", "q", "outcomes")

    def __init__(self, move: tuple) -> None:
        self.move = move
        self.n = 0
        self.q = 0.0
        self.outcomes: list[tuple[_State, float]] = []


class MCTSDPWPlanner(Planner):
    """Monte Carlo tree search with double progressive widening over the grid belief MDP.

    Parameters
    ----------
    settings
        An :class:`MCTSSettings` (default: the paper's).
    **overrides
        Individual settings, e.g. ``MCTSDPWPlanner(n_iterations=200)``.

    Attributes
    ----------
    last_root
        The root of the last search tree (for inspection and tests).
    """

    name = "mcts-dpw"

    def __init__(self, settings: MCTSSettings | None = None, **overrides: object) -> None:
        self.settings = build_settings(MCTSSettings, settings, overrides)
        self._grid: GridWorld | None = None
        self._rng: np.random.Generator | None = None
        self.last_root: _State | None = None

    # -- episode ------------------------------------------------------------------------------

    def reset(self, facts: WorldFacts, rng: np.random.Generator) -> None:
        check_rng(rng)
        grid = GridWorld(facts)
        self._grid, self._rng, self._budget = grid, rng, float(facts.budget)
        self._facts = facts
        model, n = grid.model, grid.n
        self._ctg = np.array([model.cost_to_goal((i, j)) for i in range(n) for j in range(n)])
        self._build_moves(grid, facts.spectrometer.noise_var, facts.drill.noise_var)

    def _build_moves(self, grid: GridWorld, spec_var: float, drill_var: float) -> None:
        """The lattice transitions per cell, (action, next cell, cost, read cell, noise), for
        readings of these noise variances."""
        model, n = grid.model, grid.n
        self._noise = {"spectrometer": spec_var, "drill": drill_var}
        self._moves: list[list[tuple]] = []
        for i in range(n):
            for j in range(n):
                here = grid.index((i, j))
                row = []
                for a in GRID_ACTIONS:
                    ni, nj = i + MOVES[a][0], j + MOVES[a][1]
                    if 0 <= ni < n and 0 <= nj < n:
                        nxt = grid.index((ni, nj))
                        noise = self._noise["drill" if a == "drill" else "spectrometer"]
                        read = here if a in ("wait", "drill") else nxt
                        row.append((a, nxt, model.cost(a), read, noise))
                self._moves.append(row)

    def plan(self, state: RoverState, belief: GPBelief) -> Plan:
        if self._grid is None or self._rng is None:
            raise PlannerError("call reset(facts, rng) before plan(); the planner has no world.")
        grid, st = self._grid, self.settings
        noise = noise_variances(self._facts, belief)  # the belief's learned noise, if any
        if noise != (self._noise["spectrometer"], self._noise["drill"]):
            self._build_moves(grid, *noise)
        cell = grid.model.cell_of(state.position)
        options = grid.feasible(state.position, cell, state.budget_left)
        if not options:
            return grid.stop_or_head_home(state.position, cell, state.budget_left)
        mean, cov = belief.predict(grid.lattice, full_cov=True)
        self._cov, self._budget = cov, float(state.budget)
        N = len(mean)
        root = _State(grid.index(cell), float(state.budget_spent), mean, np.zeros((N, 0)))
        root.untried = [self._root_move(gs, cell) for gs in options]
        self._rng.shuffle(root.untried)
        for _ in range(st.n_iterations):
            self._simulate(root, st.depth)
        self.last_root = root
        key = (lambda a: (a.n, a.q)) if st.final_action == "visits" else (lambda a: (a.q, a.n))
        best = max(root.children, key=key)
        gs: GridStep = best.move[5]
        return Plan(
            (gs.step,),
            info={
                "action": gs.action,
                "visits": {a.move[0]: a.n for a in root.children},
                "q": {a.move[0]: a.q for a in root.children},
                "goal_reachable": True,
            },
        )

    def _root_move(self, gs: GridStep, cell: tuple[int, int]) -> tuple:
        grid: GridWorld = self._grid  # type: ignore[assignment]  # set by reset
        here, nxt = grid.index(cell), grid.index(gs.cell)
        read = here if gs.action in ("wait", "drill") else nxt
        return (gs.action, nxt, gs.step.cost, read, self._noise[gs.step.sensor], gs)

    # -- search -------------------------------------------------------------------------------

    def _feasible(self, cell: int, spent: float) -> list[tuple]:
        left = self._budget - spent
        ctg = self._ctg
        return [m for m in self._moves[cell] if m[2] + ctg[m[1]] <= left + _TOL]

    def _column(self, V: np.ndarray, k: int) -> np.ndarray:
        """``Sigma[:, k]`` of the node covariance ``Sigma_root - V V^T``."""
        return self._cov[:, k] - V @ V[k] if V.shape[1] else self._cov[:, k].copy()

    def _simulate(self, node: _State, d: int) -> float:
        if d == 0:
            return 0.0
        st, rng = self.settings, self._rng
        if node.untried is None:
            node.untried = self._feasible(node.cell, node.spent)
            rng.shuffle(node.untried)  # type: ignore[union-attr]
        if not node.children and not node.untried:
            return 0.0  # terminal: no feasible action (the goal cell with < 1 unit left)
        if node.untried and len(node.children) <= st.k_action * node.total_n**st.alpha_action:
            node.children.append(_Action(node.untried.pop()))
        sa = self._ucb(node)
        if not sa.outcomes or len(sa.outcomes) <= st.k_state * sa.n**st.alpha_state:
            child, r = self._step(node, sa.move)
            sa.outcomes.append((child, r))
            q = r + st.discount * self._rollout(child, d - 1)
        else:
            child, r = sa.outcomes[int(rng.integers(len(sa.outcomes)))]  # type: ignore[union-attr]
            q = r + st.discount * self._simulate(child, d - 1)
        sa.n += 1
        node.total_n += 1
        sa.q += (q - sa.q) / sa.n
        return q

    def _ucb(self, node: _State) -> _Action:
        """MCTS.jl's UCB choice: untried children first once log N > 0; first maximum wins."""
        c = self.settings.exploration_constant
        ltn = math.log(node.total_n) if node.total_n > 0 else -math.inf
        best, best_val = node.children[0], -math.inf
        for sa in node.children:
            if (ltn <= 0 and sa.n == 0) or c == 0:
                val = sa.q
            elif sa.n == 0:
                val = math.inf
            else:
                val = sa.q + c * math.sqrt(ltn / sa.n)
            if val > best_val:
                best, best_val = sa, val
        return best

    def _step(self, node: _State, move: tuple) -> tuple[_State, float]:
        """The next state after ``move`` with a reading drawn from the node's belief."""
        _, nxt, cost, k, noise = move[:5]
        col = self._column(node.V, k)
        denom = float(col[k]) + noise
        assert self._rng is not None  # set by reset()
        y = float(node.mean[k]) + math.sqrt(max(denom, 0.0)) * float(self._rng.standard_normal())
        if denom <= _MIN_DENOM:
            return _State(nxt, node.spent + cost, node.mean, node.V, (k, y, noise)), 0.0
        mean = node.mean + col * ((y - node.mean[k]) / denom)
        v = col / math.sqrt(denom)
        child = _State(nxt, node.spent + cost, mean, np.column_stack([node.V, v]), (k, y, noise))
        return child, float(v @ v)

    def _rollout(self, node: _State, d: int) -> float:
        """Random feasible actions for ``d`` steps; the summed (discounted) trace drops."""
        rng, gamma = self._rng, self.settings.discount
        cell, spent, V = node.cell, node.spent, node.V
        total, scale = 0.0, 1.0
        for _ in range(d):
            options = self._feasible(cell, spent)
            if not options:
                break
            _, cell, cost, k, noise = options[int(rng.integers(len(options)))]  # type: ignore
            spent += cost
            col = self._column(V, k)
            denom = float(col[k]) + noise
            if denom > _MIN_DENOM:
                v = col / math.sqrt(denom)
                total += scale * float(v @ v)
                V = np.column_stack([V, v])
            scale *= gamma
        return total
