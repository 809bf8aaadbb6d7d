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
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from aippms_opt.errors import RecordError
from aippms_opt.problems import SENSOR_NAMES

__all__ = ["Observation", "EpisodeRecord", "atomic_write_text", "RECORD_VERSION"]

RECORD_VERSION = 1
_UMASK = os.umask(0)
os.umask(_UMASK)


@dataclass(frozen=True)
class Observation:
    """One reading: where, what, how noisy, with which sensor, and the energy spent by then."""

    x: tuple[float, float]
    value: float
    noise_var: float
    sensor: str
    budget_spent: float

    def __post_init__(self) -> None:
        x = tuple(float(v) for v in np.asarray(self.x, dtype=float).reshape(-1))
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
        [n, n] with ``true_map[i, j]`` the value at (i/(n-1), j/(n-1)).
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
        One entry per planning call: ``{"step", "length_scale", "variance", "noise_var"}``, the
        belief's kernel values the planner was given (refits under ``hyperparameters="learn"``).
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
        return {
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
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise RecordError(f"no episode record at {path}.") from None
        except json.JSONDecodeError as exc:
            raise RecordError(f"{path} is not valid JSON ({exc}); rerun the episode.") from exc
        return cls.from_dict(data)


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the file the usual mode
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
