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
    "depth_bleed", "window_tempering", "path_wedge", "mask_leak", "ground_height",
    "exclusive_masks", "facade_foot", "passage",
    "bearing_margin", "surface_extent",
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
        depth_bleed: a mixture depth model for path detections (and buildings with
            ``bleed_buildings``): with probability ``bleed_prob`` the mask's depth
            fell on a nearer occluder (a tree, a parked car, the nearer way) and the
            object lies farther along the same camera ray, by a factor
            ``1 / b``, ``b ~ U(bleed_factor_min, bleed_factor_max)``. Depth only
            bleeds *nearer*, so a candidate beyond the point along the ray stays
            plausible and one nearer than it does not
            (:func:`pgg.grounding.likelihood.bleed_samples`).
        window_tempering: the frames of one track within one update (a window,
            3 s at 20 Hz) share their errors -- the same mask leak onto a
            neighbouring way, the same GNSS bias (tens of seconds), the same
            occluder -- so they count as at most ``window_obs_eff`` independent
            observations: each observation's log-likelihood is scaled by
            ``min(1, window_obs_eff / n)`` for a track with ``n`` observations in
            the update. A window whose frames all share one error then cannot
            outvote the windows that saw the object right.
        path_wedge: a path detection's box is the bounding box of the way's
            visible ground, so the way must span the box's bearing interval
            (bearings are exact to the heading error even where depth is not):
            a candidate way whose angular extent seen from the camera covers a
            fraction ``c`` of that interval (shrunk by the way's half width at the
            observed range and by the heading margin) gets the likelihood factor
            ``wedge_penalty ** (1 - c)``
            (:func:`pgg.grounding.feature_geometry.wedge_coverage`).
        mask_leak: a segmenter sees paved ground, not OSM ways: the mask of a way
            leaks over a kerb onto the road beside it, or past a junction onto the
            next way of the street, and then its box and depth are the other
            way's. Every path candidate j of a detection therefore also stands for
            each way i whose surface touches j's (within ``mask_leak_gap_m``), with
            the likelihood ``mask_leak_prob * L_j``: within one frame the two cannot
            be told apart, and the windows without a leak decide
            (:func:`pgg.grounding.feature_geometry.touching_paths`).
        ground_height: a path detection's mask is ground, so its box-centre pixel
            projected at its depth lies on the ground near the robot's own ground
            level (the pose's altitude minus the body height): a height residual
            ``h`` of ``N(0, height_sigma_m^2 + (ground_slope * range)^2)`` (a
            Student-t under ``heavy_tail``) for every "in the map" hypothesis, and
            for the null hypothesis a mixture: an unmapped way (on the ground, the
            same density) or, with weight ``height_null_weight``, a false positive
            whose random depth puts the point anywhere within
            ``height_null_span_m``. A point metres above or below the ground is
            then a false positive or a bad depth, not a way; under ``depth_bleed``
            each depth hypothesis has its own height along the ray, so a bled
            depth whose farther point lies on the ground stays plausible
            (:func:`pgg.grounding.likelihood.height_log_likelihood`).
        exclusive_masks: a segmenter returns one mask per instance, so two path
            tracks seen in the same frame are two ways (unless an occluder cut one
            way's ground in two, ``mask_split_prob``): after each window's update a
            track's belief in way j is multiplied by ``1 - (1 - mask_split_prob)
            p_X(j)`` for every co-visible track X (the two-track JPDA marginal).
            The mask of a side way that leans onto the robot's own way then
            yields that way to the track that sees it better
            (:mod:`pgg.grounding.exclusion`). Buildings too (``exclude_buildings``):
            two facade boxes of one frame are two buildings unless a tree cut one.
        facade_foot: a building stands on the ground, so its box's bottom row at the
            facade's depth is the facade's foot: on the ground (the density of
            ``ground_height``) or, with ``foot_hidden_prob``, above it behind a
            nearer car or wall (uniform up to ``foot_hidden_span_m``) -- never
            below it. A false positive's random depth puts its foot metres below
            or high above the ground: the null hypothesis (same mixture as
            ``ground_height``) then wins.
        passage: a camera inside a building's footprint stands in a passage or an
            arcade under it (or its pose error put it inside a wall); a wall it
            stands behind cannot hide what it films, so under ``visibility`` that
            footprint's walls do not stop its rays: they are cast on past them and
            the buildings beyond are not penalised as occluded
            (:func:`pgg.grounding.feature_geometry.skip_home_walls`).
        bearing_margin: under ``visibility`` a building's angular extent is seen from
            the estimated camera, which is off by the pose error: the detection's
            bearing interval is widened on each side by ``WEDGE_SIGMAS`` (2) sigma
            of the observation's cross-ray position spread at the observed range
            (at least the heading margin) before the overlap test, so a near facade
            seen from a camera 2 m off is not called a bearing miss
            (:func:`pgg.grounding.feature_geometry.pose_margin_rad`).
        surface_extent: a path detection of surface S is a point on S's visible
            ground, so given S its density is about one over that ground's area, and
            the distance kernel alone (0 anywhere inside a polygon) misses the
            factor: a plaza the camera stands on would explain every point that
            falls on it as well as a street does. Each path candidate gets the
            likelihood factor ``1 / rho``, ``rho = max(1, A / (w_ref 2R))``: ``A``
            its surface within ``R`` of the camera (the observed range: a mask's
            median depth is the middle of the ground it shows) -- ``min(area, pi
            R^2)`` for an area way, ``width * min(length, 2R)`` for a line way --
            over that of a reference way ``extent_ref_width_m`` wide crossing the
            disc. Ordinary ways are not touched; a large area way costs up to ``pi
            R / (2 w_ref)``: nothing for a point 5 m away, x1/4.7 at 24 m
            (:func:`pgg.grounding.feature_geometry.extent_ratios`).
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
        bleed_prob: prior probability (0, 1) that a detection's depth bled onto a
            nearer occluder (``depth_bleed``). Larger: depth discriminates less.
        bleed_factor_min, bleed_factor_max: range of the bled depth's ratio to the
            true depth, ``0 < min <= max < 1``.
        bleed_samples: slices of that range, each one more query point along the
            ray per detection (cost grows linearly). On the benchmark 1 (the
            range's middle) scored as well as 2 or 4 (path association 0.850 /
            0.890 / 0.878 per map vs 0.846 / 0.883 / 0.874 with 4) at 14.5 instead
            of 19.5 ms of CPU a window.
        bleed_buildings: apply ``depth_bleed`` to building detections too (the
            heavy tail already covers them; off by default: cost).
        temper_buildings: apply ``window_tempering`` to building tracks too (off:
            on the benchmark it costs buildings a little and buys them nothing).
        window_obs_eff: independent observations one track's update is worth
            under ``window_tempering``. Smaller: more windows needed to settle.
        wedge_penalty: likelihood factor in (0, 1] of a path candidate that covers
            none of the detection's bearing interval (``path_wedge``).
        mask_leak_prob: probability in (0, 1) that a path mask leaked onto a given
            touching way (``mask_leak``). Larger: a leak costs less.
        mask_leak_gap_m: surfaces (centre line buffered by half the width; an area
            way's polygon) closer than this (m) touch.
        height_sigma_m: 1-sigma (m) of a true path point's height at zero range: a
            box's centre row is not the row of the mask's median depth.
        ground_slope: grade (rise over run) of the ground between the robot and the
            point; the height sigma grows with ``ground_slope * range``.
        height_null_weight: weight in (0, 1) of "false positive" within the null
            hypothesis (the rest: an unmapped way on the ground).
        height_null_span_m: span (m) of a false positive's height (uniform).
            Larger: a far-off height is less surprising, flags less.
        mask_split_prob: probability in [0, 1) that two masks of one frame are one
            element (``exclusive_masks``). Larger: weaker exclusion.
        exclude_buildings: apply ``exclusive_masks`` to building tracks too (on: on
            the benchmark it turns false-positive facades that claim a building
            another track sees to "not in the map", Andorra 0.948 -> 0.953).
        foot_hidden_prob: probability in [0, 1) that a facade's foot is hidden
            (``facade_foot``). Larger: a floating foot costs less.
        foot_hidden_span_m: how high (m) a hidden foot may float: a parked car,
            a van or a garden wall hides up to about 3 m of a facade.
        extent_ref_width_m: width (m) of ``surface_extent``'s reference way: a
            two-lane street; a surface no wider than it is not penalised.
        visibility_stride_s: a cost setting, not an improvement. The geometry of
            the view tests -- the candidates' angular extents (``visibility``'s
            bearing test, ``path_wedge``'s coverage) and ``visibility``'s occlusion
            rays -- is evaluated from one observation of each track per interval
            of this many seconds (the first of the interval, counted from the
            track's first observation in the update) and shared with the track's
            other observations in that interval; each observation still tests its
            own bearing interval against the shared extents. At 20 Hz and 0.25 s
            five frames share one view from cameras about 0.3 m apart, which the
            bearing margins dwarf (:func:`pgg.grounding.strides.view_rows`).
            0: every observation its own view, as before the setting (on the
            bundled sample 19.6 instead of 17.6 ms of CPU a window; the accuracy
            benchmark's F1s are the same to 3 decimals at 0, 0.25, 0.5 and 1 s).
        association_stride_s: a cost setting, not an improvement. Each track's
            building and path observations (and the robot's own poses) are
            thinned to one per cell of this many seconds of the clock before the
            candidate queries; the kept one stands for the cell's others (its
            log-likelihood counts that many times, so ``window_tempering`` and
            ``n_updates`` see the full count;
            :func:`pgg.grounding.strides.stride_sample`). At 20 Hz and 0.1 s two
            frames from cameras ~0.13 m apart share one cell: their points differ
            by stereo noise the heavy tail and tempering already discount. 0:
            every observation (the paper model's value: its product of Gaussians
            counts each frame). On the bundled sample the default model went
            16.3 -> 14.8 ms of CPU a window; the accuracy benchmark moves by at
            most 0.003 F1 per map (0.2 s: Andorra's building association 0.970,
            on its floor).
    """

    model: ModelName = "default"
    mahalanobis: bool = True
    heavy_tail: bool = True
    null_hypothesis: bool = True
    visibility: bool = True
    path_areas: bool = True
    own_path: bool = True
    depth_bleed: bool = True
    window_tempering: bool = True
    path_wedge: bool = True
    mask_leak: bool = True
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
    bleed_prob: float = 0.3
    bleed_factor_min: float = 0.3
    bleed_factor_max: float = 0.8
    bleed_samples: int = 1
    bleed_buildings: bool = False
    temper_buildings: bool = False
    window_obs_eff: float = 10.0
    wedge_penalty: float = 0.1
    mask_leak_prob: float = 0.2
    mask_leak_gap_m: float = 1.0
    ground_height: bool = True
    height_sigma_m: float = 0.5
    ground_slope: float = 0.05
    height_null_weight: float = 0.5
    height_null_span_m: float = 20.0
    exclusive_masks: bool = True
    mask_split_prob: float = 0.03
    exclude_buildings: bool = True
    facade_foot: bool = True
    foot_hidden_prob: float = 0.1
    foot_hidden_span_m: float = 3.0
    passage: bool = True
    bearing_margin: bool = True
    surface_extent: bool = True
    extent_ref_width_m: float = 8.0
    visibility_stride_s: float = 0.25
    association_stride_s: float = 0.1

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
                    "null_sigmas": self.null_sigmas, "null_prior": self.null_prior,
                    "window_obs_eff": self.window_obs_eff,
                    "height_sigma_m": self.height_sigma_m,
                    "height_null_span_m": self.height_null_span_m,
                    "foot_hidden_span_m": self.foot_hidden_span_m,
                    "extent_ref_width_m": self.extent_ref_width_m}
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0.0):
                raise InvalidInput(name, f"must be a finite number > 0, got {value!r}")
        for name in ("occluded_penalty", "bearing_penalty", "wedge_penalty"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 < value <= 1.0):
                raise InvalidInput(name, f"must be in (0, 1], got {value!r}")
        if not (0.0 < self.mask_leak_prob < 1.0):
            raise InvalidInput("mask_leak_prob", f"must be in (0, 1), got "
                                                 f"{self.mask_leak_prob!r}")
        if not (math.isfinite(self.ground_slope) and self.ground_slope >= 0.0):
            raise InvalidInput("ground_slope", f"must be a finite number >= 0, got "
                                               f"{self.ground_slope!r}")
        if not (0.0 <= self.foot_hidden_prob < 1.0):
            raise InvalidInput("foot_hidden_prob", f"must be in [0, 1), got "
                                                   f"{self.foot_hidden_prob!r}")
        if not (0.0 <= self.mask_split_prob < 1.0):
            raise InvalidInput("mask_split_prob", f"must be in [0, 1), got "
                                                  f"{self.mask_split_prob!r}")
        if not (0.0 < self.height_null_weight < 1.0):
            raise InvalidInput("height_null_weight", f"must be in (0, 1), got "
                                                     f"{self.height_null_weight!r}")
        if not (math.isfinite(self.mask_leak_gap_m) and self.mask_leak_gap_m >= 0.0):
            raise InvalidInput("mask_leak_gap_m", f"must be a finite number >= 0, got "
                                                  f"{self.mask_leak_gap_m!r}")
        for name in ("visibility_stride_s", "association_stride_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0.0):
                raise InvalidInput(name, f"must be a finite number >= 0, got {value!r}")
        if not (0.0 < self.bleed_prob < 1.0):
            raise InvalidInput("bleed_prob", f"must be in (0, 1), got {self.bleed_prob!r}")
        if not (0.0 < self.bleed_factor_min <= self.bleed_factor_max < 1.0):
            raise InvalidInput("bleed_factor_min", "need 0 < bleed_factor_min <= "
                               f"bleed_factor_max < 1, got {self.bleed_factor_min!r}, "
                               f"{self.bleed_factor_max!r}")
        if not (isinstance(self.bleed_samples, int) and 1 <= self.bleed_samples <= 16):
            raise InvalidInput("bleed_samples", f"must be an int in [1, 16], got "
                                                f"{self.bleed_samples!r}")
        if not (isinstance(self.top_k, int) and 1 <= self.top_k <= 255):
            raise InvalidInput("top_k", f"must be an int in [1, 255], got {self.top_k!r}")

    @classmethod
    def paper(cls, **overrides: float | int) -> AssociationConfig:
        """The paper's filter: Gaussian, sigma 10 m, no improvement."""
        off: dict[str, object] = dict.fromkeys(IMPROVEMENTS, False)
        return cls(model="paper", **{"radius_m": 30.0, "association_stride_s": 0.0, **off,
                                     **overrides})  # type: ignore[arg-type]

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
