"""The rover's sensors: a name, a Gaussian noise variance and an energy cost.

Cost convention: ``Sensor.cost`` is the energy a reading costs *on top of* the step that carries
the rover to the point. Every step costs ``step_cost`` (1) and comes with one spectrometer reading,
so the spectrometer's own cost is 0; a drill costs 3 more units and replaces the spectrometer
reading at that point by an exact one (docs/method.md §1).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from aippms_opt.errors import ProblemError

from ._checks import check_float

__all__ = ["SPECTROMETER", "DRILL", "SENSOR_NAMES", "Sensor", "spectrometer", "drill"]

#: Name of the cheap, noisy sensor (reading = true value + N(0, sigma_s^2)).
SPECTROMETER = "spectrometer"
#: Name of the costly, exact sensor (reading = true value, GP noise variance 1e-9).
DRILL = "drill"
#: Every sensor name a world knows.
SENSOR_NAMES: tuple[str, ...] = (SPECTROMETER, DRILL)

#: Default GP noise variance of a drill reading (docs/method.md §1).
DRILL_NOISE_VAR = 1e-9


@dataclass(frozen=True)
class Sensor:
    """One sensor of the rover.

    Parameters
    ----------
    name
        A non-empty name, normally :data:`SPECTROMETER` or :data:`DRILL`.
    noise_var
        Variance of the Gaussian reading noise the belief should assume (finite, >= 0).
    cost
        Energy of one reading on top of the step's cost (finite, >= 0).
    """

    name: str
    noise_var: float
    cost: float

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ProblemError(f"Sensor name must be a non-empty string, got {self.name!r}.")
        object.__setattr__(
            self, "noise_var", check_float("Sensor noise_var", self.noise_var, minimum=0.0)
        )
        object.__setattr__(self, "cost", check_float("Sensor cost", self.cost, minimum=0.0))

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dictionary of the sensor."""
        return {"name": self.name, "noise_var": self.noise_var, "cost": self.cost}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Sensor:
        """Rebuild a sensor from :meth:`to_dict` output."""
        try:
            return cls(name=data["name"], noise_var=data["noise_var"], cost=data["cost"])
        except KeyError as exc:
            raise ProblemError(
                f"a Sensor dictionary needs keys name, noise_var and cost; missing {exc}."
            ) from exc


def spectrometer(sigma_s: float) -> Sensor:
    """The spectrometer with noise standard deviation ``sigma_s`` (finite, >= 0); cost 0."""
    sigma_s = check_float("sigma_s", sigma_s, minimum=0.0)
    return Sensor(SPECTROMETER, sigma_s**2, 0.0)


def drill(drill_cost: float = 3.0, noise_var: float = DRILL_NOISE_VAR) -> Sensor:
    """The drill: exact readings, GP noise variance ``noise_var`` (1e-9), cost ``drill_cost``."""
    return Sensor(DRILL, noise_var, drill_cost)
