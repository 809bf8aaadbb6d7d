"""The episode record: everything one run produced, saved as JSON.

The JSON form is a contract that outside tools read; its keys are fixed:

``method``
    The planner's registry name.
``case``
    ``{"budget": b, "sigma_s": s, "seed": i, ...}`` (extra world parameters may follow).
``true_map``
    A list of nx lists of ny values; ``true_map[i][j]`` is the value at the i-th x and j-th y grid
    point: (x = i/(n-1), y = j/(n-1)) on the unit square; on another domain (``case["bounds"] =
    [[x_min, x_max], [y_min, y_max]]``, with ``case["field_source"]`` saying where a field came
    from) the grid spans the domain.
``observations``
    In order, each ``{"x": [x, y], "value": v, "noise_var": s2, "sensor": "spectrometer" | "drill",
    "budget_spent": e}`` where ``e`` is the energy spent once that reading had been taken.
``trajectory``
    ``[[x, y], ...]``: row 0 is the start, row k the position after step k (a grid drill repeats the
    position), so observation k-1 was taken at row k.
``drills``
    Indices into ``trajectory`` of the rows read with the drill.
``plan_times``
    Seconds per planning call.
``metrics``
    ``{"trace": [...], "rmse": [...], "ei": [...], "variance_reduction": r, ...}``, histories with
    one value per budget unit 0..b (see :mod:`aippms_opt.metrics`).

Further keys (``goal_reached``, ``status``, ``settings``, ``wall_time``, ``error``, ``version``,
``hyperparameters``: the belief's kernel values used at each planning call) are additions that
readers may ignore.
"""

from __future__ import annotations

import json
import math
import os
import stat
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from aippms_opt.errors import RecordError
from aippms_opt.problems import SENSOR_NAMES

__all__ = [
    "Observation",
    "EpisodeRecord",
    "atomic_write_text",
    "RECORD_VERSION",
    "FILE_MODE",
    "STATUSES",
    "check_record",
    "load_record_dict",
    "read_bounded",
    "MAX_RECORD_BYTES",
    "GOAL_TOLERANCE",
]

RECORD_VERSION = 1
#: The largest record file :func:`load_record_dict` reads (256 MiB; a b = 100 record is ~0.1 MiB).
MAX_RECORD_BYTES = 256 * 2**20
#: The goal region of the ``completed`` status: within this fraction of the domain's longer side
#: of the goal (docs/method.md §2, the evaluation's ``goal_tolerance``).
GOAL_TOLERANCE = 0.05
#: Every ``status`` a record may have: ``completed`` (the planner stopped at the goal),
#: ``goal_missed`` (it stopped off the goal), ``budget_stop``, ``obstacle_stop`` (the simulator
#: refused a step into an obstacle; ``error`` says which), ``max_steps``, ``interrupted`` (a
#: partial record written on Ctrl-C) and ``error`` (the run failed; ``error`` holds why).
STATUSES: tuple[str, ...] = (
    "completed",
    "goal_missed",
    "budget_stop",
    "obstacle_stop",
    "max_steps",
    "interrupted",
    "error",
)
#: The types a JSON number parses to (bool, a subclass of int, is not one of them).
_NUMBER = frozenset({int, float})
_UMASK = os.umask(0)
os.umask(_UMASK)
#: The mode of every file the package writes: the usual ``0o666`` less the umask (``mkstemp``
#: alone would leave 0600).
FILE_MODE = 0o666 & ~_UMASK


@dataclass(frozen=True)
class Observation:
    """One reading: where, what, how noisy, with which sensor, and the energy spent by then."""

    x: tuple[float, float]
    value: float
    noise_var: float
    sensor: str
    budget_spent: float

    def __post_init__(self) -> None:
        raw = self.x
        if type(raw) in (list, tuple) and len(raw) == 2 and all(type(v) in _NUMBER for v in raw):
            x: tuple[float, ...] = (float(raw[0]), float(raw[1]))  # the common case, no numpy
        else:
            x = tuple(float(v) for v in np.asarray(raw, dtype=float).reshape(-1))
        if len(x) != 2 or not all(math.isfinite(v) for v in x):
            raise RecordError(f"observation x must be two finite numbers [x, y], got {self.x!r}.")
        if not math.isfinite(self.value):
            raise RecordError(f"observation value must be finite, got {self.value!r}.")
        if not (math.isfinite(self.noise_var) and self.noise_var >= 0):
            raise RecordError(f"noise_var must be finite and >= 0, got {self.noise_var!r}.")
        if self.sensor not in SENSOR_NAMES:
            raise RecordError(f"sensor must be one of {SENSOR_NAMES}, got {self.sensor!r}.")
        if not (math.isfinite(self.budget_spent) and self.budget_spent >= 0):
            raise RecordError(f"budget_spent must be finite and >= 0, got {self.budget_spent!r}.")
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "value", float(self.value))
        object.__setattr__(self, "noise_var", float(self.noise_var))
        object.__setattr__(self, "budget_spent", float(self.budget_spent))

    def to_dict(self) -> dict[str, Any]:
        return {
            "x": list(self.x),
            "value": self.value,
            "noise_var": self.noise_var,
            "sensor": self.sensor,
            "budget_spent": self.budget_spent,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Observation:
        missing = {"x", "value", "noise_var", "sensor", "budget_spent"} - set(d)
        if missing:
            raise RecordError(f"observation is missing keys {sorted(missing)}: {d!r}.")
        return cls(d["x"], d["value"], d["noise_var"], d["sensor"], d["budget_spent"])


@dataclass
class EpisodeRecord:
    """One episode of one method on one world.

    Attributes
    ----------
    method
        Planner name.
    case
        ``{"budget", "sigma_s", "seed"}`` plus optional world parameters.
    true_map
        [nx, ny] with ``true_map[i, j]`` the value at the i-th x and j-th y grid point
        ((i/(n-1), j/(n-1)) on the unit square).
    observations
        Readings in the order taken.
    trajectory
        [k+1, 2] positions; row 0 the start.
    drills
        Indices into ``trajectory`` read with the drill.
    plan_times
        Seconds per planning call.
    metrics
        Histories and statistics from :func:`aippms_opt.metrics.episode_metrics`.
    hyperparameters
        One entry per planning call: ``{"step", "n_obs", "length_scale", "variance", "refit"}``,
        the belief's kernel values the planner was given (refits under
        ``hyperparameters="learn"``).
    planned
        ``None`` (the default), or one entry per planning call when the episode was run with
        ``keep_plans=True``: ``{"step": k, "trajectory": [[x, y], ...], "drills": [i, ...]}``,
        the plan made after ``k`` executed steps as positions from the rover's position then
        (row 0) and the indices of its drilled positions. Saved under the ``planned`` key only
        when kept.
    goal_guard
        Where the goal guard (:class:`aippms_opt.planners.goal.GoalGuard`) changed a plan: one
        ``{"step": k, "action": a}`` per planning call it changed, ``a`` being ``"replaced"`` (a
        step that would have put the goal region out of reach), ``"stopped"`` (the planner
        stopped outside the goal region: walked into it) or ``"extended"`` (an open-loop plan
        ending outside it: walk appended). Saved under the ``goal_guard`` key only when not
        empty.
    """

    method: str
    case: dict[str, Any]
    true_map: np.ndarray
    observations: list[Observation] = field(default_factory=list)
    trajectory: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    drills: list[int] = field(default_factory=list)
    plan_times: list[float] = field(default_factory=list)
    metrics: dict[str, Any] = field(default_factory=dict)
    goal_reached: bool | None = None
    status: str = "completed"
    settings: dict[str, Any] = field(default_factory=dict)
    wall_time: float | None = None
    error: str | None = None
    hyperparameters: list[dict[str, Any]] = field(default_factory=list)
    planned: list[dict[str, Any]] | None = None
    goal_guard: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.true_map = np.asarray(self.true_map, dtype=float)
        if self.true_map.ndim != 2:
            raise RecordError(f"true_map must be a 2-D [nx, ny] array, got {self.true_map.shape}.")
        if min(self.true_map.shape) < 2 or not np.all(np.isfinite(self.true_map)):
            raise RecordError("true_map must be at least 2 x 2 and finite.")
        missing = {"budget", "sigma_s", "seed"} - set(self.case)
        if missing:
            raise RecordError(f"case is missing keys {sorted(missing)}; got {self.case!r}.")
        self.trajectory = np.asarray(self.trajectory, dtype=float).reshape(-1, 2)
        self.drills = [int(d) for d in self.drills]
        bad = [d for d in self.drills if not 0 <= d < len(self.trajectory)]
        if bad:
            raise RecordError(
                f"drill indices {bad} are outside the trajectory (0..{len(self.trajectory) - 1})."
            )
        self.observations = [
            o if isinstance(o, Observation) else Observation.from_dict(o) for o in self.observations
        ]
        if self.planned is not None:
            self.planned = [_planned_entry(p) for p in self.planned]
        if not isinstance(self.goal_guard, list) or not all(
            isinstance(g, dict)
            and isinstance(g.get("step"), int)
            and g.get("action") in ("replaced", "stopped", "extended")
            for g in self.goal_guard
        ):
            raise RecordError(
                "goal_guard must be a list of {'step': k, 'action': 'replaced' | 'stopped' | "
                f"'extended'}}, got {self.goal_guard!r}."
            )

    @property
    def budget(self) -> float:
        return float(self.case["budget"])

    @property
    def budget_spent(self) -> float:
        return self.observations[-1].budget_spent if self.observations else 0.0

    @property
    def n_drills(self) -> int:
        return sum(o.sensor == "drill" for o in self.observations)

    def observation_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(X [k, 2], y [k], noise_var [k], budget_spent [k])`` of the observations."""
        if not self.observations:
            return np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0)
        X = np.array([o.x for o in self.observations], dtype=float)
        y = np.array([o.value for o in self.observations], dtype=float)
        s = np.array([o.noise_var for o in self.observations], dtype=float)
        e = np.array([o.budget_spent for o in self.observations], dtype=float)
        return X, y, s, e

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict[str, Any]:
        return (
            {
                "version": RECORD_VERSION,
                "method": self.method,
                "case": _plain(self.case),
                "true_map": self.true_map.tolist(),
                "observations": [o.to_dict() for o in self.observations],
                "trajectory": self.trajectory.tolist(),
                "drills": list(self.drills),
                "plan_times": [float(t) for t in self.plan_times],
                "metrics": _plain(self.metrics),
                "goal_reached": self.goal_reached,
                "status": self.status,
                "settings": _plain(self.settings),
                "wall_time": self.wall_time,
                "error": self.error,
                "hyperparameters": _plain(self.hyperparameters),
            }
            | ({} if self.planned is None else {"planned": _plain(self.planned)})
            | ({"goal_guard": _plain(self.goal_guard)} if self.goal_guard else {})
        )

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EpisodeRecord:
        required = {"method", "case", "true_map", "observations", "trajectory", "drills"}
        missing = required - set(d)
        if missing:
            raise RecordError(
                f"episode record is missing keys {sorted(missing)}; is this an aippms episode.json?"
            )
        return cls(
            method=d["method"],
            case=dict(d["case"]),
            true_map=np.asarray(d["true_map"], dtype=float),
            observations=[Observation.from_dict(o) for o in d["observations"]],
            trajectory=np.asarray(d["trajectory"], dtype=float).reshape(-1, 2),
            drills=list(d["drills"]),
            plan_times=list(d.get("plan_times", [])),
            metrics=dict(d.get("metrics", {})),
            goal_reached=d.get("goal_reached"),
            status=d.get("status", "completed"),
            settings=dict(d.get("settings", {})),
            wall_time=d.get("wall_time"),
            error=d.get("error"),
            hyperparameters=list(d.get("hyperparameters", [])),
            planned=d.get("planned"),
            goal_guard=d.get("goal_guard", []),
        )

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), allow_nan=False)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the record to ``path`` atomically (a crash never leaves half a file)."""
        path = Path(path)
        atomic_write_text(path, self.to_json())
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> EpisodeRecord:
        return cls.from_dict(load_record_dict(path, check=False))


def load_record_dict(
    path: str | os.PathLike[str], *, check: bool = True, expect: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The parsed record at ``path``, checked with :func:`check_record` (unless ``check=False``).

    Raises
    ------
    RecordError
        When the file is missing, is not UTF-8 JSON, or fails :func:`check_record`; the message
        names the file and the first problem found.
    """
    path = Path(path)
    raw = read_bounded(path, MAX_RECORD_BYTES, what="episode record")
    try:
        data = json.loads(raw.decode("utf-8"))
    except RecursionError:
        raise RecordError(
            f"{path} nests its JSON too deeply to be an episode record; rerun the episode."
        ) from None
    except UnicodeDecodeError as exc:
        raise RecordError(
            f"{path} is not text (binary bytes at offset {exc.start}); rerun the episode."
        ) from None
    except json.JSONDecodeError as exc:
        raise RecordError(
            f"{path} is not valid JSON ({exc}; truncated?); rerun the episode."
        ) from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise RecordError(
            f"{path} holds a value no record has ({exc}); rerun the episode."
        ) from None
    if check:
        try:
            check_record(data, expect=expect)
        except RecordError as exc:
            raise RecordError(f"{path}: {exc}") from None
    elif not isinstance(data, dict):
        raise RecordError(f"{path} holds a JSON {type(data).__name__}, not an episode record.")
    return data


def read_bounded(path: Path, limit: int, *, what: str = "file") -> bytes:
    """The bytes of the regular file ``path``, refusing anything else before reading it.

    A FIFO, a device (e.g. a symlink to ``/dev/zero``), a folder or a file larger than ``limit``
    bytes raises a :class:`RecordError` naming the path, so that no read hangs or grows without
    bound. The file is opened without blocking and checked on its open descriptor.
    """
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise RecordError(f"no {what} at {path}.") from None
    except OSError as exc:
        raise RecordError(f"cannot read the {what} {path} ({exc.strerror}).") from None
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise RecordError(
                f"{path} is not a regular file (a FIFO, a device or a folder); an {what} is a "
                "plain file: move it away and rerun."
            )
        if st.st_size > limit:
            raise RecordError(
                f"{path} is {st.st_size} bytes, more than the {limit} an {what} may have; "
                "move it away and rerun."
            )
        raw = fh.read(limit + 1)
    if len(raw) > limit:
        raise RecordError(f"{path} grew past {limit} bytes while being read; move it away.")
    return raw


def _finite(value: object) -> bool:
    return (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(float(value))
    )


def _number(m: dict[str, Any], key: str, lo: float, hi: float = math.inf) -> float:
    value = m.get(key)
    if not _finite(value):
        raise RecordError(f"metric {key!r} must be a finite number, got {value!r}.")
    v = float(value)  # type: ignore[arg-type]
    if not lo <= v <= hi:
        raise RecordError(f"metric {key!r} = {v:g} is outside its range [{lo:g}, {hi:g}].")
    return v


def _series(m: dict[str, Any], key: str, length: int, budget: float) -> list[float]:
    values = m.get(key)
    if (
        not isinstance(values, list)
        or not all(type(v) in _NUMBER for v in values)
        or not np.isfinite(np.array(values, dtype=float)).all()
    ):
        raise RecordError(f"metric {key!r} must be a list of finite numbers.")
    if len(values) != length:
        raise RecordError(
            f"metric {key!r} has {len(values)} values, but budget {budget:g} needs {length} "
            "(one per budget unit 0..b)."
        )
    if any(v < 0 for v in values):
        raise RecordError(f"metric {key!r} has negative values.")
    return [float(v) for v in values]


def check_record(
    data: object,
    *,
    expect: dict[str, Any] | None = None,
    goal_tolerance: float = GOAL_TOLERANCE,
) -> None:
    """Check that ``data`` is a whole, self-consistent episode record (schema and ranges).

    Checked: the keys and their types; ``status`` is one of :data:`STATUSES`; ``case`` matches
    ``expect`` (``method``, ``budget``, ``sigma_s``, ``seed``, e.g. from the record's path); and,
    unless the run failed (``status = "error"``), that the observations, trajectory and drills
    agree, the energy spent stays within the budget, the histories ``trace``, ``rmse``, ``ei``
    have one finite value >= 0 per budget unit 0..b with ``trace`` never above its prior value,
    and the statistics are finite and in range (``variance_reduction`` in [0, 1] and equal to the
    history's (max - min) / max, ``final_*`` equal to the histories' last values).

    What the record means is checked too: every observation lies on its trajectory row (reading
    k on row k + 1), ``drills`` are integer indices of exactly the rows read with the drill, the
    trajectory stays in the domain (``case["bounds"]``, else the unit square) and starts at
    ``case["start"]``, no step moves farther than its energy allows (the simulator's speed rule:
    ``max_speed`` per ``step_cost`` of the step's energy less its sensor's cost, each step's energy
    being the rise of ``budget_spent``), ``status = "completed"`` ends within ``goal_tolerance``
    times the domain's longer side of ``case["goal"]``, and ``metrics.budget_spent`` is the last
    observation's.

    Raises
    ------
    RecordError
        Naming the first problem found.
    """
    if not isinstance(data, dict):
        raise RecordError(f"a record is a JSON object, got a {type(data).__name__}.")
    method, case = data.get("method"), data.get("case")
    if not isinstance(method, str) or not method:
        raise RecordError(f"'method' must be a planner name, got {method!r}.")
    if not isinstance(case, dict):
        raise RecordError(f"'case' must be an object with budget, sigma_s and seed, got {case!r}.")
    budget, sigma, seed = case.get("budget"), case.get("sigma_s"), case.get("seed")
    if not (_finite(budget) and float(budget) > 0):  # type: ignore[arg-type]
        raise RecordError(f"case budget must be a finite number > 0, got {budget!r}.")
    if not (_finite(sigma) and float(sigma) >= 0):  # type: ignore[arg-type]
        raise RecordError(f"case sigma_s must be a finite number >= 0, got {sigma!r}.")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise RecordError(f"case seed must be an integer >= 0, got {seed!r}.")
    if expect is not None:
        _check_expected(method, case, expect)
    status = data.get("status", "completed")
    if status not in STATUSES:
        raise RecordError(f"status must be one of {STATUSES}, got {status!r}.")
    if status == "error":
        if not isinstance(data.get("error"), str) or not data["error"].strip():
            raise RecordError("an error record (status 'error') must say why in 'error'.")
        return
    missing = sorted(
        {"true_map", "observations", "trajectory", "drills", "metrics", "plan_times"} - set(data)
    )
    if missing:
        raise RecordError(f"the record is missing keys {missing} (a stub or a cut-off file).")
    drills = data["drills"]
    if not isinstance(drills, list) or not all(
        isinstance(d, int) and not isinstance(d, bool) for d in drills
    ):
        raise RecordError(f"drills must be a list of integer row indices, got {drills!r}.")
    try:
        rec = EpisodeRecord.from_dict(data)
    except (RecordError, TypeError, ValueError) as exc:
        raise RecordError(f"malformed record: {exc}") from None
    reached = (("goal_reached", data.get("goal_reached")),
               ("metrics.goal_reached", rec.metrics.get("goal_reached")))  # fmt: skip
    for where, value in reached:
        if value is not None and not isinstance(value, bool):
            raise RecordError(f"{where} must be true, false or null, got {value!r}.")
    if not np.isfinite(np.asarray(rec.trajectory, dtype=float)).all():
        raise RecordError("the trajectory has a non-finite coordinate (NaN or inf).")
    n_obs, n_rows = len(rec.observations), len(rec.trajectory)
    if n_rows != n_obs + 1:
        raise RecordError(
            f"the trajectory has {n_rows} rows but there are {n_obs} observations (need one more "
            "row than readings: row 0 is the start)."
        )
    spent = [o.budget_spent for o in rec.observations]
    if any(b < a - 1e-9 for a, b in zip(spent, spent[1:], strict=False)):
        raise RecordError("the observations' budget_spent is not non-decreasing.")
    b = float(budget)  # type: ignore[arg-type]
    if spent and spent[-1] > b + 1e-6:
        raise RecordError(f"the record spends {spent[-1]:g}, more than its budget {b:g}.")
    _check_meaning(rec, case, status, data.get("goal_reached"), goal_tolerance)
    times = data.get("plan_times")
    if not isinstance(times, list) or not all(_finite(t) and t >= 0 for t in times):
        raise RecordError("plan_times must be a list of finite seconds >= 0.")
    m = data["metrics"]
    if not isinstance(m, dict):
        raise RecordError(f"metrics must be an object, got {type(m).__name__}.")
    length = int(math.floor(b + 1e-9)) + 1
    trace = _series(m, "trace", length, b)
    _series(m, "rmse", length, b)
    _series(m, "ei", length, b)
    if any(t > trace[0] * (1 + 1e-6) + 1e-9 for t in trace):
        raise RecordError("the trace history rises above its prior value (row 0).")
    vr = _number(m, "variance_reduction", 0.0, 1.0)
    top = max(trace)
    expected_vr = (top - min(trace)) / top if top > 0 else 0.0
    if abs(vr - expected_vr) > 1e-9:
        raise RecordError(
            f"variance_reduction {vr:g} disagrees with its trace history ({expected_vr:g})."
        )
    for key, series in (("final_trace", "trace"), ("final_rmse", "rmse"), ("final_ei", "ei")):
        value = _number(m, key, 0.0)
        if abs(value - float(m[series][-1])) > 1e-9 * max(1.0, abs(value)):
            raise RecordError(f"metric {key!r} = {value:g} is not the last value of {series!r}.")
    spent_metric = _number(m, "budget_spent", 0.0, b + 1e-6)
    last = spent[-1] if spent else 0.0
    if abs(spent_metric - last) > 1e-9 * max(1.0, b):
        raise RecordError(
            f"metric 'budget_spent' = {spent_metric:g}, but the last observation's budget_spent "
            f"is {last:g}."
        )
    for key in ("plan_time_mean", "plan_time_median", "plan_time_p90", "plan_time_max"):
        if key in m:
            _number(m, key, 0.0)
    if m.get("goal_distance") is not None:
        _number(m, "goal_distance", 0.0)
    if "n_drills" in m and m["n_drills"] != rec.n_drills:
        raise RecordError(
            f"metric n_drills = {m['n_drills']!r}, but {rec.n_drills} readings are drills."
        )


def _case_number(case: dict[str, Any], key: str, default: float) -> float:
    value = case.get(key, default)
    if not _finite(value):
        raise RecordError(f"case {key} must be a finite number, got {value!r}.")
    return float(value)


def _case_point(case: dict[str, Any], key: str) -> np.ndarray | None:
    value = case.get(key)
    if value is None:
        return None
    if not (isinstance(value, list) and len(value) == 2 and all(_finite(v) for v in value)):
        raise RecordError(f"case {key} must be a point [x, y], got {value!r}.")
    return np.array(value, dtype=float)


def _check_meaning(
    rec: EpisodeRecord,
    case: dict[str, Any],
    status: str,
    goal_reached: object,
    goal_tolerance: float,
) -> None:
    """The physical checks of :func:`check_record` (positions, drills, domain, speed, goal)."""
    traj = rec.trajectory
    X, _, _, spent = rec.observation_arrays()
    bounds = case.get("bounds")
    if bounds is None:
        lo, hi = np.zeros(2), np.ones(2)
    else:
        try:
            arr = np.asarray(bounds, dtype=float).reshape(2, 2)
        except (TypeError, ValueError):
            raise RecordError(
                f"case bounds must be [[x_min, x_max], [y_min, y_max]], got {bounds!r}."
            ) from None
        if not (np.isfinite(arr).all() and (arr[:, 1] > arr[:, 0]).all()):
            raise RecordError(f"case bounds must be finite with min < max, got {bounds!r}.")
        lo, hi = arr[:, 0], arr[:, 1]
    scale = float(np.max(hi - lo))
    tol = 1e-9 * max(scale, float(np.abs(np.concatenate([lo, hi])).max()))
    if len(X):
        off = np.abs(X - traj[1:]).max(axis=1) > tol
        if off.any():
            k = int(np.argmax(off))
            raise RecordError(
                f"observation {k} was taken at {X[k].tolist()}, but trajectory row {k + 1} (where "
                f"reading {k} is taken) is {traj[k + 1].tolist()}."
            )
    outside = ((traj < lo - tol) | (traj > hi + tol)).any(axis=1)
    if outside.any():
        k = int(np.argmax(outside))
        raise RecordError(
            f"trajectory row {k} {traj[k].tolist()} is outside the domain "
            f"{[[float(lo[0]), float(hi[0])], [float(lo[1]), float(hi[1])]]}."
        )
    start = _case_point(case, "start")
    if start is not None and np.abs(traj[0] - start).max() > tol:
        raise RecordError(f"trajectory row 0 {traj[0].tolist()} is not the start {start.tolist()}.")
    drill_rows = [k + 1 for k, o in enumerate(rec.observations) if o.sensor == "drill"]
    if sorted(rec.drills) != drill_rows:
        raise RecordError(
            f"drills {rec.drills} are not the rows read with the drill {drill_rows} (reading k "
            "is on row k + 1)."
        )
    if len(X):
        step_cost = _case_number(case, "step_cost", 1.0)
        max_speed = _case_number(case, "max_speed", 0.1 * scale)
        drill_cost = _case_number(case, "drill_cost", 3.0)
        energy = np.diff(np.concatenate([[0.0], spent]))
        sensor = np.array([drill_cost if o.sensor == "drill" else 0.0 for o in rec.observations])
        limit = max_speed * np.maximum(energy - sensor, 0.0) / max(step_cost, 1e-300)
        moved = np.linalg.norm(np.diff(traj, axis=0), axis=1)
        fast = moved > limit * (1 + 1e-6) + 1e-9 * max(scale, 1.0)
        if fast.any():
            k = int(np.argmax(fast))
            raise RecordError(
                f"step {k + 1} moves {moved[k]:.6g} for {energy[k]:.6g} energy, beyond the speed "
                f"limit {limit[k]:.6g} (max_speed {max_speed:g} per step_cost {step_cost:g})."
            )
    if status == "completed":
        goal = _case_point(case, "goal")
        if goal_reached is False:
            raise RecordError("status is 'completed' but goal_reached is false.")
        if goal is not None:
            dist = float(np.linalg.norm(traj[-1] - goal))
            if dist > goal_tolerance * scale * (1 + 1e-9) + tol:
                raise RecordError(
                    f"status is 'completed', but the trajectory ends {dist:.4g} from the goal "
                    f"{goal.tolist()}, outside its radius {goal_tolerance * scale:g}."
                )


def _check_expected(method: str, case: dict[str, Any], expect: dict[str, Any]) -> None:
    def same(a: object, b: object) -> bool:
        if isinstance(b, float):
            return _finite(a) and abs(float(a) - b) <= 1e-12 * max(1.0, abs(b))  # type: ignore
        return a == b

    got = {"method": method, **{k: case.get(k) for k in ("budget", "sigma_s", "seed")}}
    wrong = {k: got[k] for k in expect if not same(got.get(k), expect[k])}
    if wrong:
        want = ", ".join(f"{k} = {expect[k]!r}" for k in wrong)
        have = ", ".join(f"{k} = {v!r}" for k, v in wrong.items())
        raise RecordError(f"the record is of {have}, but its path says {want}.")


def _planned_entry(entry: Any) -> dict[str, Any]:
    """One ``planned`` entry checked: ``step`` >= 0, ``trajectory`` [k, 2] finite, ``drills``
    indices into it."""
    try:
        step = int(entry["step"])
        traj = np.asarray(entry["trajectory"], dtype=float).reshape(-1, 2)
        drills = [int(i) for i in entry.get("drills", [])]
    except (KeyError, TypeError, ValueError) as exc:
        raise RecordError(
            "a planned entry is {'step': k, 'trajectory': [[x, y], ...], 'drills': [...]}, "
            f"got {entry!r} ({exc})."
        ) from None
    if step < 0 or not np.all(np.isfinite(traj)) or any(not 0 <= i < len(traj) for i in drills):
        raise RecordError(f"planned entry at step {step} is inconsistent: {entry!r}.")
    return {"step": step, "trajectory": traj, "drills": drills}


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, FILE_MODE)  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _plain(obj: Any) -> Any:
    """Convert numpy scalars/arrays inside ``obj`` to plain JSON types (non-finite -> None)."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    return obj
