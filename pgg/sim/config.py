"""Every parameter of a simulated recording, noise included, in one frozen record.

:class:`ScenarioConfig` is what an evaluator calibrates: each field's docstring
line says its physical meaning and unit. :meth:`ScenarioConfig.noiseless`
switches every noise source off (exact poses, depths and boxes, no misses, no
false positives, no id switches) for geometry tests; :func:`config_from_json`
applies JSON overrides with field-named errors.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.geo.rotations import quat_to_matrix
from pgg.schemas import CameraInfo, RigidTransform

FloatArray = npt.NDArray[np.float64]
PATH_BOXES = ("mask", "centroid")
"""Valid values of :attr:`ScenarioConfig.path_box`."""


@dataclass(frozen=True)
class ScenarioConfig:
    """A scenario: route, rig, actors and every noise parameter (SI units unless named)."""

    # -- recording and route ---------------------------------------------------
    robot_id: str = "sim-wheelchair"
    """robot_id of every window (string)."""
    window_s: float = 3.0
    """Window length, seconds."""
    frame_rate_hz: float = 20.0
    """Camera and pose rate, frames per second."""
    robot_speed_mps: tuple[float, float] = (1.1, 1.4)
    """Robot speed range, m/s; one speed per recording is drawn uniformly from it."""
    walkable_usages: tuple[str, ...] = ("footway", "path", "pedestrian", "service",
                                        "living_street")
    """OSM highway values the robot and pedestrians walk on."""

    # -- stereo camera (paper's rig) -------------------------------------------
    width_px: int = 2448
    """Image width, pixels."""
    height_px: int = 2048
    """Image height, pixels."""
    hfov_deg: float = 70.0
    """Horizontal field of view, degrees (square pixels: fy = fx)."""
    baseline_m: float = 0.46
    """Stereo baseline, metres."""
    camera_translation_m: tuple[float, float, float] = (0.3, 0.0, 1.2)
    """body_from_camera translation (REP-103 body: x forward, y left, z up), metres."""
    camera_rotation_xyzw: tuple[float, float, float, float] = (0.5, -0.5, 0.5, -0.5)
    """body_from_camera rotation quaternion (x, y, z, w); default optical-to-body."""
    ray_step_deg: float = 0.5
    """Angular spacing of the visibility ray fan across the FOV, degrees."""

    # -- scene -------------------------------------------------------------------
    building_range_m: float = 200.0
    """Farthest visible facade, metres along the horizontal ray."""
    clutter_free_path_m: float = 35.0
    """Mean range at which a ray meets unmapped clutter (trees, vans, shelters) that
    hides the facades behind it (exponential), metres; inf = none
    (see :meth:`pgg.sim.render.Renderer.clutter`)."""
    default_building_height_m: float = 8.0
    """Height of a building whose height/levels are not tagged, metres."""
    min_facade_rays: int = 2
    """Rays that must reach a facade first for it to count as visible (slivers are not)."""
    path_range_m: float = 50.0
    """Farthest ground point of a path that counts as in view, metres. An annotator
    (and Grounded-SAM) marks a street 50 m down the view; its mask is a thin sliver
    whose stereo depth is poor (z^2 law, ``path_sigma_disp_px``)."""
    path_ahead_m: float = 5.0
    """Nearest forward distance (optical z) of the point a path detection is placed on, m."""
    own_path_ahead_m: float = 3.0
    """Same for the way under the robot, metres."""
    default_path_width_m: float = 3.0
    """Width of a way whose width is not tagged and whose highway type has no typical
    width in :data:`pgg.sim.path_render.TYPICAL_WIDTH_M`, metres."""
    min_path_visible_m: float = 8.0
    """Length of a way that must be in view for it to count as a visible path (a
    segmentation of a few metres of side street at a junction is not a path), m."""
    area_inset_m: tuple[float, float] = (1.0, 5.0)
    """How far inside an area way (a plaza polygon) its detection's point lies, metres."""
    path_box: str = "mask"
    """How a path detection's box and depth are made. ``"mask"`` (default, what a
    segmenter plus stereo reports): the box of the way's whole visible ground and
    the median depth under the mask, so pgg grounds the box centre, which for an
    oblique, curved or image-edge-cut way lies off the way, towards the image
    centre (see :meth:`pgg.sim.path_render.PathRendering._mask_boxes`). ``"centroid"``: a
    small box centred on a point of the way's surface (``path_lateral_frac``,
    ``path_ahead_m``, ``area_inset_m``): exact geometry for tests."""
    path_spill_prob: float = 0.2
    """``path_box="mask"`` only: probability that the masks of two ways in view whose
    surfaces touch (within ``path_spill_gap_m``) leak into each other for a window, so
    each way's detection covers both (0-1); see
    :meth:`pgg.sim.path_render.PathRendering._spill_masks`."""
    path_spill_gap_m: float = 1.5
    """Largest gap between two ways' surfaces (kerb, verge) that a mask spans, metres."""
    path_lateral_frac: float = 0.9
    """``path_box="centroid"`` only: where across its width the detection's point lands:
    uniform within this fraction of the half width either side of the centre line."""
    person_spacing_m: float = 60.0
    """Mean spacing of pedestrians spawned along the route, metres."""
    person_speed_kmh: tuple[float, float] = (3.0, 6.0)
    """Pedestrian walking-speed range, km/h (one speed per person)."""
    person_stop_fraction: float = 0.3
    """Fraction of pedestrians who stop now and then (probability, 0-1)."""
    person_stop_s: tuple[float, float] = (2.0, 6.0)
    """Duration range of one stop, seconds."""
    person_stop_interval_s: float = 30.0
    """Mean walking time between two stops of a stopping pedestrian, seconds."""
    person_lateral_m: float = 1.0
    """Largest sideways offset of a pedestrian from the way's centre line, metres."""
    person_height_m: float = 1.75
    """Pedestrian height (bbox foot to head), metres."""
    person_width_m: float = 0.5
    """Pedestrian width (bbox), metres."""
    person_range_m: float = 40.0
    """Farthest detectable pedestrian, metres."""
    car_size_m: tuple[float, float, float] = (4.5, 1.8, 1.5)
    """Parked car length, width, height, metres."""
    car_slot_m: float = 6.5
    """Spacing of parking slots along service ways, metres."""
    car_occupancy: float = 0.3
    """Probability that a parking slot holds a car (0-1)."""
    car_range_m: float = 50.0
    """Farthest detectable car, metres."""

    # -- pose noise ----------------------------------------------------------------
    gnss_bias_sigma_m: float = 1.5
    """GNSS bias 1-sigma per axis (first-order Gauss-Markov, steady state), metres."""
    gnss_bias_tau_s: float = 45.0
    """GNSS bias correlation time, seconds."""
    gnss_white_sigma_m: float = 0.15
    """GNSS white noise 1-sigma per axis and frame, metres."""
    heading_sigma_deg: float = 1.0
    """Heading error 1-sigma (Gauss-Markov, steady state), degrees."""
    heading_tau_s: float = 10.0
    """Heading error correlation time, seconds."""

    # -- detector noise ------------------------------------------------------------
    miss_base: float = 0.03
    """Miss probability of a fully visible object at zero range (0-1)."""
    miss_range: float = 0.25
    """Extra miss probability at the label's maximum range, growing with (r / r_max)^2."""
    miss_occlusion: float = 0.5
    """Extra miss probability of a fully occluded/truncated object (times the fraction)."""
    miss_correlation: float = 0.8
    """Correlation (0-1) of one object's misses from frame to frame (Gaussian copula on
    a fixed per-object appearance draw): 0 independent, near 1 persistent."""
    fp_per_frame: float = 0.015
    """False-positive tracks born per frame (Poisson mean). With the per-label weights
    ~0.4 spurious building and ~0.25 spurious path tracks per 3 s window: what puts
    the detector's per-window F1 at the paper's 0.92 / 0.90 beside its misses."""
    fp_label_weights: tuple[float, float, float, float] = (0.3, 0.2, 0.3, 0.2)
    """Relative frequency of false-positive labels: building, path, person, car."""
    fp_life_frames: tuple[int, int] = (5, 40)
    """Lifetime range of a false-positive track, frames."""
    fp_depth_m: tuple[float, float] = (3.0, 80.0)
    """Depth range of a false positive (uniform), metres."""
    bbox_jitter_px: float = 3.0
    """Bounding-box corner jitter 1-sigma, pixels."""
    sigma_disp_px: float = 0.5
    """Stereo disparity 1-sigma, pixels: depth sigma = z^2 sigma_disp / (f B)."""
    path_sigma_disp_px: float = 1.0
    """Stereo disparity 1-sigma on ground (path) regions, pixels (low texture)."""
    bleed_prob: float = 0.35
    """Probability that a depth sample bled onto a nearer occluder (tree, fence) (0-1)."""
    bleed_factor: tuple[float, float] = (0.3, 0.8)
    """Range of the factor a bled depth is multiplied by (uniform)."""
    id_switch_prob: float = 0.002
    """Probability per frame that a real object's track gets a new id (0-1)."""
    score_sigma: float = 0.03
    """Detector confidence noise 1-sigma (score units, 0-1)."""

    def __post_init__(self) -> None:
        positive = ("window_s", "frame_rate_hz", "hfov_deg", "baseline_m", "ray_step_deg",
                    "building_range_m", "default_building_height_m", "path_range_m",
                    "default_path_width_m", "person_spacing_m", "person_height_m",
                    "person_width_m", "person_range_m", "car_slot_m", "car_range_m",
                    "gnss_bias_tau_s", "heading_tau_s", "person_stop_interval_s")
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise InvalidInput(f"config.{name}", f"must be a finite number > 0, got {value!r}")
        non_negative = ("gnss_bias_sigma_m", "gnss_white_sigma_m", "heading_sigma_deg",
                        "fp_per_frame", "bbox_jitter_px", "sigma_disp_px", "score_sigma",
                        "path_ahead_m", "own_path_ahead_m", "person_lateral_m",
                        "path_spill_gap_m")
        for name in non_negative:
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
                raise InvalidInput(f"config.{name}", f"must be a finite number >= 0, "
                                   f"got {value!r}")
        for name in ("miss_base", "miss_range", "miss_occlusion", "person_stop_fraction",
                     "car_occupancy", "bleed_prob", "id_switch_prob", "path_spill_prob",
                     "miss_correlation"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not 0.0 <= value <= 1.0:
                raise InvalidInput(f"config.{name}", f"must be a probability in [0, 1], "
                                   f"got {value!r}")
        for name in ("robot_speed_mps", "person_speed_kmh", "person_stop_s", "fp_life_frames",
                     "fp_depth_m", "bleed_factor"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
                raise InvalidInput(f"config.{name}", f"must be a range 0 < lo <= hi, "
                                   f"got {(lo, hi)}")
        if self.width_px <= 0 or self.height_px <= 0:
            raise InvalidInput("config.width_px", "image size must be > 0 pixels")
        if not 0.0 < self.hfov_deg < 170.0:
            raise InvalidInput("config.hfov_deg", f"must lie in (0, 170), got {self.hfov_deg}")
        if not isinstance(self.clutter_free_path_m, int | float) or \
                math.isnan(self.clutter_free_path_m) or self.clutter_free_path_m <= 0:
            raise InvalidInput("config.clutter_free_path_m",
                               f"must be > 0 metres (inf: no clutter), got "
                               f"{self.clutter_free_path_m!r}")
        if self.path_box not in PATH_BOXES:
            raise InvalidInput("config.path_box", f"must be one of {', '.join(PATH_BOXES)}, "
                               f"got {self.path_box!r}")
        if self.min_facade_rays < 1:
            raise InvalidInput("config.min_facade_rays", "must be >= 1")
        if len(self.fp_label_weights) != 4 or min(self.fp_label_weights) < 0 or \
                sum(self.fp_label_weights) <= 0:
            raise InvalidInput("config.fp_label_weights",
                               "must be 4 weights >= 0 (building, path, person, car), sum > 0")
        if not self.walkable_usages:
            raise InvalidInput("config.walkable_usages", "must name at least one highway value")
        if len(self.car_size_m) != 3 or min(self.car_size_m) <= 0:
            raise InvalidInput("config.car_size_m", "must be 3 lengths > 0 metres")
        quat_to_matrix(self.camera_rotation_xyzw, "config.camera_rotation_xyzw")

    # -- derived ----------------------------------------------------------------------

    @property
    def focal_px(self) -> float:
        """Focal length fx = fy, pixels, from the image width and horizontal FOV."""
        return self.width_px / 2.0 / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def frames_per_window(self) -> int:
        """Frames in one window."""
        return max(round(self.window_s * self.frame_rate_hz), 1)

    @property
    def body_from_camera_rotation(self) -> FloatArray:
        """The (3, 3) optical -> body rotation."""
        result: FloatArray = quat_to_matrix(self.camera_rotation_xyzw)[0]
        return result

    def camera_info(self) -> CameraInfo:
        """The wire :class:`CameraInfo` of the rig (no distortion)."""
        f = self.focal_px
        return CameraInfo(
            width_px=self.width_px, height_px=self.height_px, fx_px=f, fy_px=f,
            cx_px=self.width_px / 2.0, cy_px=self.height_px / 2.0,
            stereo_baseline_m=self.baseline_m,
            body_from_camera=RigidTransform(translation_m=self.camera_translation_m,
                                            rotation_xyzw=self.camera_rotation_xyzw))

    @classmethod
    def noiseless(cls, **overrides: Any) -> ScenarioConfig:
        """Every noise source off: exact poses, depths and boxes; no misses, FPs, switches."""
        zero: dict[str, Any] = dict(
            gnss_bias_sigma_m=0.0, gnss_white_sigma_m=0.0, heading_sigma_deg=0.0,
            miss_base=0.0, miss_range=0.0, miss_occlusion=0.0, fp_per_frame=0.0,
            bbox_jitter_px=0.0, sigma_disp_px=0.0, path_sigma_disp_px=0.0, bleed_prob=0.0,
            id_switch_prob=0.0,
            score_sigma=0.0)
        zero.update(overrides)
        return cls(**zero)


def config_from_json(text: str | None, base: ScenarioConfig | None = None) -> ScenarioConfig:
    """``base`` (default :class:`ScenarioConfig`) with the fields of a JSON object replaced.

    Raises:
        InvalidInput: ``config`` for malformed JSON or an unknown field;
            ``config.<field>`` for a bad value.
    """
    cfg = base or ScenarioConfig()
    if not text:
        return cfg
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidInput("config", f"not valid JSON: {exc.msg}") from exc
    if not isinstance(data, Mapping):
        raise InvalidInput("config", "must be a JSON object of field overrides")
    return with_overrides(cfg, data)


def with_overrides(cfg: ScenarioConfig, data: Mapping[str, Any]) -> ScenarioConfig:
    """``cfg`` with some fields replaced (JSON lists become tuples)."""
    fields = {f.name: f for f in dataclasses.fields(ScenarioConfig)}
    changes: dict[str, Any] = {}
    for name, value in data.items():
        if name not in fields:
            raise InvalidInput("config", f"unknown field {name!r}; valid: {', '.join(fields)}")
        current = getattr(cfg, name)
        if isinstance(current, tuple):
            if not isinstance(value, list | tuple):
                raise InvalidInput(f"config.{name}", f"expected a list, got {value!r}")
            value = tuple(value)
        elif isinstance(current, float) and isinstance(value, int) and \
                not isinstance(value, bool):
            value = float(value)
        elif type(current) is not type(value):
            raise InvalidInput(f"config.{name}", f"expected {type(current).__name__}, "
                               f"got {value!r}")
        changes[name] = value
    try:
        return dataclasses.replace(cfg, **changes)
    except (TypeError, ValueError) as exc:
        raise InvalidInput("config", str(exc)) from exc
