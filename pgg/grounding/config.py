"""Configuration of the OSM association filter, and the name registry of its variants.

``model="paper"`` is the paper's filter exactly (fixed sigma Gaussian, no extras);
``model="default"`` turns on every improvement of DESIGN.md §2, each behind its own
switch so a benchmark can ablate them one at a time (:meth:`AssociationConfig.ablate`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from typing import Literal

from pgg.errors import InvalidInput

ModelName = Literal["paper", "default"]

#: The improvements over the paper, one boolean switch each (see AssociationConfig).
IMPROVEMENTS: tuple[str, ...] = (
    "mahalanobis", "heavy_tail", "null_hypothesis", "visibility", "path_areas", "own_path",
)

#: Typical carriageway/path width in metres per ``highway`` value, used by
#: ``path_areas`` when a way has neither ``width`` nor ``lanes``.
DEFAULT_PATH_WIDTH_M: dict[str, float] = {
    "footway": 2.0, "path": 1.5, "cycleway": 2.0, "bridleway": 2.0, "steps": 2.0,
    "pedestrian": 6.0, "track": 3.0, "living_street": 5.0, "service": 4.0,
    "residential": 6.0, "unclassified": 6.0, "tertiary": 7.0, "secondary": 8.0,
    "primary": 9.0, "trunk": 10.0, "motorway": 12.0,
}
#: Width (m) of a highway type missing from DEFAULT_PATH_WIDTH_M.
FALLBACK_PATH_WIDTH_M = 3.0
#: Width (m) of one traffic lane, for ways tagged ``lanes`` but not ``width``.
LANE_WIDTH_M = 3.0


@dataclass(frozen=True)
class AssociationConfig:
    """Parameters of the temporal Bayesian association filter.

    Attributes:
        model: ``"paper"`` (every switch off, checked) or ``"default"``.
        mahalanobis: use the per-observation 2x2 ENU covariance:
            ``q = off^T (Sigma_obs + sigma_map_m^2 I)^-1 off`` instead of ``d^2 / sigma_m^2``.
            Far (uncertain) observations then move the belief less.
        heavy_tail: Student-t kernel (``student_nu``) instead of the Gaussian, so one
            depth outlier cannot flip a belief built from many good updates.
        null_hypothesis: an explicit "not in the map" hypothesis; the best match
            may then be None.
        visibility: multiply the likelihood of occluded candidates by
            ``occluded_penalty`` and of candidates outside the detection's bearing
            interval by ``bearing_penalty`` (buildings).
        path_areas: subtract half the way's width from the centre-line distance.
        own_path: run the "robot path" update from the robot's own positions
            (see :func:`pgg.grounding.osm_link.own_path_update`).
        sigma_m: fixed position sigma (m); the paper's 10 m. Also the fallback when an
            observation has no covariance.
        sigma_map_m: OSM geometry sigma (m), added to the observation covariance
            under ``mahalanobis``. Larger: trusts precise observations less.
        radius_m: candidate search radius (m); under ``mahalanobis`` the largest
            per-observation radius. A candidate absent from an update (out of
            range) gets the likelihood of a candidate at the search radius.
            :meth:`paper` uses 30 m (3 sigma: beyond it L < 0.012).
        radius_sigmas: under ``mahalanobis`` each observation searches
            ``radius_sigmas`` of its own largest standard deviation, clipped to
            ``[min_radius_m, radius_m]``: near, precise points query a small disc
            (fast, few rows), far stereo points a large one.
        min_radius_m: smallest per-observation search radius (m).
        top_k: candidates kept per track. Larger: more exact, larger state.
        student_nu: Student-t degrees of freedom (small: heavier tail).
        null_sigmas: the null hypothesis has the likelihood of a candidate at
            ``null_sigmas`` standard deviations.
        null_prior: prior weight of the null hypothesis relative to one candidate.
        occluded_penalty: likelihood factor in (0, 1] for an occluded candidate.
        bearing_penalty: likelihood factor in (0, 1] for a candidate whose angular
            extent misses the detection's bearing interval.
    """

    model: ModelName = "default"
    mahalanobis: bool = True
    heavy_tail: bool = True
    null_hypothesis: bool = True
    visibility: bool = True
    path_areas: bool = True
    own_path: bool = True
    sigma_m: float = 10.0
    sigma_map_m: float = 2.0
    radius_m: float = 100.0
    radius_sigmas: float = 4.0
    min_radius_m: float = 15.0
    top_k: int = 8
    student_nu: float = 4.0
    null_sigmas: float = 3.0
    null_prior: float = 1.0
    occluded_penalty: float = 0.1
    bearing_penalty: float = 0.1

    def __post_init__(self) -> None:
        if self.model not in ("paper", "default"):
            raise InvalidInput("model", f"must be 'paper' or 'default', got {self.model!r}")
        if self.model == "paper":
            on = [name for name in IMPROVEMENTS if getattr(self, name)]
            if on:
                raise InvalidInput("model", f"'paper' is the paper's filter exactly; switches "
                                            f"{on} need model='default'")
        positive = {"sigma_m": self.sigma_m, "sigma_map_m": self.sigma_map_m,
                    "radius_m": self.radius_m, "radius_sigmas": self.radius_sigmas,
                    "min_radius_m": self.min_radius_m, "student_nu": self.student_nu,
                    "null_sigmas": self.null_sigmas, "null_prior": self.null_prior}
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0.0):
                raise InvalidInput(name, f"must be a finite number > 0, got {value!r}")
        for name in ("occluded_penalty", "bearing_penalty"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 < value <= 1.0):
                raise InvalidInput(name, f"must be in (0, 1], got {value!r}")
        if not (isinstance(self.top_k, int) and 1 <= self.top_k <= 255):
            raise InvalidInput("top_k", f"must be an int in [1, 255], got {self.top_k!r}")

    @classmethod
    def paper(cls, **overrides: float | int) -> AssociationConfig:
        """The paper's filter: Gaussian, sigma 10 m, no improvement."""
        off: dict[str, object] = dict.fromkeys(IMPROVEMENTS, False)
        return cls(model="paper", **{"radius_m": 30.0, **off, **overrides})  # type: ignore[arg-type]

    @classmethod
    def default(cls, **overrides: float | int) -> AssociationConfig:
        """Every improvement on."""
        return cls(model="default", **overrides)  # type: ignore[arg-type]

    def ablate(self, name: str) -> AssociationConfig:
        """This config with improvement ``name`` switched off.

        Raises:
            InvalidInput: ``name`` is not one of :data:`IMPROVEMENTS`.
        """
        if name not in IMPROVEMENTS:
            raise InvalidInput("ablate", f"unknown improvement {name!r}; valid: "
                                         f"{', '.join(IMPROVEMENTS)}")
        return replace(self, **{name: False})  # type: ignore[arg-type]

    def to_dict(self) -> dict[str, object]:
        """JSON-safe dict of every field."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _registry() -> dict[str, Callable[[], AssociationConfig]]:
    reg: dict[str, Callable[[], AssociationConfig]] = {
        "paper": AssociationConfig.paper,
        "default": AssociationConfig.default,
    }
    def ablated(name: str) -> Callable[[], AssociationConfig]:
        return lambda: AssociationConfig.default().ablate(name)

    for name in IMPROVEMENTS:
        reg[f"default-no-{name}"] = ablated(name)
    return reg


#: Named association variants: ``paper``, ``default`` and ``default-no-<improvement>``.
CONFIGS: dict[str, Callable[[], AssociationConfig]] = _registry()


def config_by_name(name: str) -> AssociationConfig:
    """The registered config called ``name``.

    Raises:
        InvalidInput: unknown name; the message lists the valid names.
    """
    try:
        return CONFIGS[name]()
    except KeyError:
        raise InvalidInput("association_model", f"unknown model {name!r}; valid: "
                                                f"{', '.join(CONFIGS)}") from None
