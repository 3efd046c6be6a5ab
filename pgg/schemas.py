"""Wire models: what a robot sends (a window) and what pgg returns (facts).

These pydantic models are the input and output of every stage. Units are in
the field names; frames follow DESIGN.md §6 (ENU world, REP-103 body, optical
camera). Validation failures surface as :class:`pgg.errors.InvalidInput`
naming the dotted field path, via :func:`parse_window`.
"""

from __future__ import annotations

import base64
import binascii
import itertools
import math
from collections.abc import Mapping
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PlainSerializer,
    ValidationError,
    field_validator,
    model_validator,
)

from pgg.errors import InvalidInput, PickledByState

LABELS: tuple[str, ...] = (
    "building", "path", "person", "car", "bicycle", "bus", "truck", "motorcycle", "scooter",
    "wheelchair", "dog", "bench", "tree", "traffic light", "stop sign")
"""Detection classes: buildings and paths are matched to OSM, persons get speeds,
every class except buildings and paths is counted."""

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


def _integral(value: Any) -> Any:
    """An integral JSON number written with a fraction (``2448.0``) as the int it is."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


WireInt = Annotated[int, BeforeValidator(_integral)]
"""An int that also reads ``2448.0``: JSON numbers have no int/float kind, and the
REST bodies are validated strictly (:func:`services.common.body.json_body`), which
refuses ``true`` or ``"2448"`` for a number."""
ImageSide = Annotated[int, Field(gt=0, le=20000), BeforeValidator(_integral)]
"""An image's width or height in pixels (a :data:`WireInt`)."""
#: Slack (s) of a frame's time against its window's ``[t_start_s, t_end_s]``: clocks
#: written with a few decimals round the bounds and the frame times differently.
FRAME_TIME_SLACK_S = 1.0e-3
Probability = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]
#: Largest clock reading (s) a window may carry, either sign: 1e11 s is the year 5138
#: in Unix time, and a clock in milli-, micro- or nanoseconds reads 1e12 or more, where
#: a float64 no longer tells 20 Hz frames apart (its step at 1.7e18 is 256 s).
MAX_CLOCK_S = 1.0e11


def _seconds(value: float) -> float:
    if not -MAX_CLOCK_S <= value <= MAX_CLOCK_S:
        raise ValueError(f"{value!r} is no clock in seconds (|t| <= {MAX_CLOCK_S:.0e}, the "
                         "year 5138 in Unix time); a clock in ms, us or ns?")
    return value


Seconds = Annotated[float, Field(allow_inf_nan=False,
                                 json_schema_extra={"minimum": -MAX_CLOCK_S,
                                                    "maximum": MAX_CLOCK_S}),
                    AfterValidator(_seconds)]
"""A time on the robot's clock, in seconds (from boot or the Unix epoch alike)."""
MAX_FRAMES = 2000
"""The schema's cap on a window's frames; ``PGG_MAX_FRAMES`` may lower the limit, not
raise it (a gateway refuses to start with it above)."""
MAX_DETECTIONS_PER_FRAME = 1000
"""The schema's cap on a frame's detections; ``PGG_MAX_DETECTIONS_PER_FRAME`` as above."""
MAX_DEPTH_M = 1.0e4
"""Largest ``depth_m`` (and ``depth_sigma_m``) a detection may carry, metres: a robot's
as the perception stage's (a depth-map or LiDAR value beyond it is no depth)."""
CAPS: dict[str, tuple[int, str]] = {
    "frames": (MAX_FRAMES, "PGG_MAX_FRAMES"),
    "detections": (MAX_DETECTIONS_PER_FRAME, "PGG_MAX_DETECTIONS_PER_FRAME")}
"""List field -> (the schema's cap on its length, the setting that may lower it)."""


def _bytes_in(value: Any) -> bytes:
    """Raw bytes as they are (gRPC, Python callers); text as base64 (JSON)."""
    if isinstance(value, bytes | bytearray | memoryview):
        return bytes(value)
    if isinstance(value, str):
        try:
            return base64.b64decode(value, validate=True)
        except (binascii.Error, ValueError) as exc:
            raise ValueError("not valid base64") from exc
    raise ValueError(f"expected bytes or base64 text, got {type(value).__name__}")


def _bytes_out(value: bytes) -> str:
    return base64.b64encode(value).decode("ascii")


WireBytes = Annotated[bytes, BeforeValidator(_bytes_in),
                      PlainSerializer(_bytes_out, return_type=str, when_used="json")]
"""Binary payload: base64 text in JSON, raw bytes in gRPC and in Python."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class RigidTransform(_Model):
    """A rigid transform: a translation and a unit quaternion (x, y, z, w)."""

    translation_m: tuple[FiniteFloat, FiniteFloat, FiniteFloat] = (0.0, 0.0, 0.0)
    rotation_xyzw: tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat] = (
        0.5, -0.5, 0.5, -0.5)

    @field_validator("rotation_xyzw")
    @classmethod
    def _unit_norm(cls, value: tuple[float, float, float, float]) -> tuple[float, ...]:
        norm = math.sqrt(sum(c * c for c in value))
        if not 0.9 < norm < 1.1:
            raise ValueError(f"quaternion norm is {norm:.3g}; expected a unit quaternion")
        if abs(norm - 1.0) < 1e-12:
            return value  # already unit: keep it bit-stable across re-validation
        return tuple(c / norm for c in value)


class CameraInfo(_Model):
    """Pinhole intrinsics with Brown-Conrady distortion (k1, k2, p1, p2, k3)."""

    width_px: ImageSide
    height_px: ImageSide
    fx_px: float = Field(gt=0.0, allow_inf_nan=False)
    fy_px: float = Field(gt=0.0, allow_inf_nan=False)
    cx_px: FiniteFloat
    cy_px: FiniteFloat
    distortion: tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat] = (
        0.0, 0.0, 0.0, 0.0, 0.0)
    stereo_baseline_m: float | None = Field(default=None, gt=0.0, allow_inf_nan=False)
    body_from_camera: RigidTransform = RigidTransform()


class Pose(_Model):
    """Robot body pose: WGS84 position and REP-103 attitude (yaw CCW from East), the
    attitude in the East-North-Up axes where the robot stands (as an INS reports it)."""

    lat_deg: float = Field(ge=-90.0, le=90.0, allow_inf_nan=False)
    lon_deg: float = Field(ge=-180.0, le=180.0, allow_inf_nan=False)
    alt_m: float = Field(default=0.0, ge=-1.0e4, le=1.0e5, allow_inf_nan=False)
    roll_rad: FiniteFloat = 0.0
    pitch_rad: FiniteFloat = 0.0
    yaw_rad: FiniteFloat = 0.0
    sigma_pos_m: float = Field(default=1.0, ge=0.0, le=1.0e4, allow_inf_nan=False)
    sigma_yaw_rad: float = Field(default=0.02, ge=0.0, le=math.pi, allow_inf_nan=False)


class Detection(_Model):
    """One detected object in one frame."""

    label: str
    score: Probability = 1.0
    bbox_xyxy_px: tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat]
    depth_m: float | None = Field(default=None, gt=0.0, le=MAX_DEPTH_M, allow_inf_nan=False)
    track_id: str | None = Field(default=None, min_length=1, max_length=128)
    depth_sigma_m: float | None = Field(default=None, gt=0.0, le=MAX_DEPTH_M, allow_inf_nan=False)
    """1-sigma of ``depth_m`` when its source is not the stereo rig (LiDAR, ground
    plane, a depth net); None: the stereo z^2 model (or the given-depth default)."""
    embedding: list[FiniteFloat] | None = Field(default=None, min_length=1, max_length=2048)
    """Re-ID appearance embedding (persons); any length, compared by cosine."""
    point_px: tuple[FiniteFloat, FiniteFloat] | None = None
    """The pixel (u, v) that ``depth_m`` belongs to and that is projected: a mask
    centroid, or a ground contact point; None: the bbox centre."""

    @field_validator("label")
    @classmethod
    def _known_label(cls, value: str) -> str:
        if value not in LABELS:
            raise ValueError(f"unknown label {value!r}; valid: {', '.join(LABELS)}")
        return value

    @field_validator("bbox_xyxy_px")
    @classmethod
    def _ordered(cls, value: tuple[float, float, float, float]) -> tuple[float, ...]:
        x0, y0, x1, y1 = value
        if not (x1 > x0 and y1 > y0):
            raise ValueError("bbox must satisfy x1 > x0 and y1 > y0 (got an inverted or empty box)")
        return value


class EncodedImage(_Model):
    """A camera image as JPEG or PNG file bytes (base64 text in JSON)."""

    data: WireBytes = Field(min_length=1)


class DepthImage(_Model):
    """A depth map registered to the left image.

    ``png_uint16_mm``: a 16-bit single-channel PNG in millimetres, 0 = no depth.
    ``float32_m``: raw little-endian float32 metres, row-major, ``width_px`` x
    ``height_px``; 0, NaN or inf = no depth.
    """

    encoding: Literal["png_uint16_mm", "float32_m"]
    data: WireBytes = Field(min_length=1)
    width_px: ImageSide | None = None
    height_px: ImageSide | None = None

    @model_validator(mode="after")
    def _raw_shape(self) -> DepthImage:
        if self.encoding == "float32_m":
            if self.width_px is None or self.height_px is None:
                raise ValueError("float32_m depth needs width_px and height_px")
            if len(self.data) != 4 * self.width_px * self.height_px:
                raise ValueError(f"float32_m depth of {self.width_px}x{self.height_px} needs "
                                 f"{4 * self.width_px * self.height_px} bytes, got "
                                 f"{len(self.data)}")
        return self


class FrameImages(_Model):
    """What the cameras saw in one frame (rectification follows ``camera``)."""

    left: EncodedImage | None = None
    right: EncodedImage | None = None
    depth: DepthImage | None = None


class LidarScan(_Model):
    """A LiDAR point cloud: little-endian float32 (x, y, z) triples in metres.

    Points are in the body frame unless ``body_from_lidar`` maps them there.
    """

    points_xyz_f32: WireBytes = Field(min_length=12)
    body_from_lidar: RigidTransform | None = None

    @field_validator("points_xyz_f32")
    @classmethod
    def _triples(cls, value: bytes) -> bytes:
        if len(value) % 12:
            raise ValueError(f"{len(value)} bytes is not a whole number of float32 "
                             "(x, y, z) points (12 bytes each)")
        return value


class Frame(_Model):
    """One camera frame with the robot's pose at its timestamp."""

    t_s: Seconds
    pose: Pose
    detections: list[Detection] = Field(default_factory=list,
                                        max_length=MAX_DETECTIONS_PER_FRAME)
    images: FrameImages | None = None
    lidar: LidarScan | None = None


class Window(_Model):
    """What a robot sends every few seconds."""

    robot_id: str = Field(min_length=1, max_length=128)
    recording_id: str = Field(min_length=1, max_length=128)
    window_id: str = Field(min_length=1, max_length=256)
    seq: WireInt = Field(ge=0, lt=2**63)  # stored as a signed 64-bit integer
    t_start_s: Seconds
    t_end_s: Seconds
    camera: CameraInfo
    frames: list[Frame] = Field(min_length=1, max_length=MAX_FRAMES)
    description: str | None = Field(default=None, max_length=4000)

    @model_validator(mode="after")
    def _times(self) -> Window:
        if self.t_end_s < self.t_start_s:
            raise FieldError(("t_end_s",), f"{self.t_end_s} precedes t_start_s "
                                           f"{self.t_start_s}")
        lo, hi = self.t_start_s - FRAME_TIME_SLACK_S, self.t_end_s + FRAME_TIME_SLACK_S
        for i, frame in enumerate(self.frames):
            if not lo <= frame.t_s <= hi:
                raise FieldError(("frames", i, "t_s"),
                                 f"{frame.t_s} lies outside the window's t_start_s .. t_end_s "
                                 f"({self.t_start_s} .. {self.t_end_s})")
        for i, (a, b) in enumerate(itertools.pairwise(self.frames), start=1):
            if b.t_s < a.t_s:
                raise FieldError(("frames", i, "t_s"),
                                 f"{b.t_s} precedes frames[{i - 1}].t_s {a.t_s}: frames must "
                                 "be in non-decreasing t_s order")
        return self


class CandidateEvidence(_Model):
    """One OSM candidate of a track with its posterior probability."""

    osm_id: str
    name: str | None
    probability: Probability
    address: str | None = None
    """A building's postal address (as :attr:`Fact.address`)."""


class Fact(_Model):
    """A verified fact about one tracked object."""

    kind: Literal["building", "path", "person", "car", "count"]
    track_id: str
    osm_id: str | None = None
    name: str | None = None
    """The element's OSM ``name`` (else its ``ref``)."""
    probability: Probability | None = None
    usage: str | None = None
    surface: str | None = None
    speed_kmh: float | None = None
    speed_sigma_kmh: float | None = None
    n_observations: int = 0
    evidence: list[CandidateEvidence] = Field(default_factory=list)
    distance_m: float | None = None
    """Horizontal distance from the robot to the object's latest estimate."""
    bearing_deg: float | None = None
    """Direction of the object from the robot's heading, counter-clockwise (left)
    positive, in (-180, 180]."""
    address: str | None = None
    """A building's postal address from its OSM ``addr:*`` tags (e.g. "Städtle 32";
    :func:`pgg.osm.features.address`), what a description calls a building that has
    no name."""


class AugmentationReport(_Model):
    """How the description was produced.

    ``path``: ``llm`` (the first answer passed the check), ``llm_repaired`` (it
    passed after ``repairs`` re-prompts) or ``template`` (no LLM configured, or
    the fallback; ``reason`` says why). ``baseline``: where the description that
    was rewritten came from (``robot``, ``vlm`` or ``none``).
    """

    path: Literal["llm", "llm_repaired", "template"] = "template"
    repairs: int = 0
    repaired: list[str] = Field(default_factory=list)
    reason: str | None = None
    baseline: Literal["robot", "vlm", "none"] = "none"
    baseline_reason: str | None = None
    """Why ``baseline`` is ``none`` although a VLM was asked (its failure, or no frame
    it could be shown); None otherwise."""


class GroundedResult(_Model):
    """What pgg returns for one window."""

    window_id: str
    description: str
    facts: list[Fact]
    counts: dict[str, int] = Field(default_factory=dict)
    skipped: dict[str, int] = Field(default_factory=dict)
    timings_ms: dict[str, float] = Field(default_factory=dict)
    augmentation: AugmentationReport = Field(default_factory=AugmentationReport)


class FieldError(PickledByState, ValueError):
    """A model validator's error about one field of the model (or deeper).

    pydantic locates an error raised by a model validator at the model itself;
    :func:`error_loc` appends ``loc`` so that the caller is told which field it is.

    Args:
        loc: the field's location relative to the model, e.g. ``("frames", 3, "t_s")``.
        reason: what is wrong with it.
    """

    def __init__(self, loc: tuple[int | str, ...], reason: str) -> None:
        super().__init__(reason)
        self.loc = loc


def error_loc(error: Mapping[str, Any]) -> tuple[int | str, ...]:
    """The location of one pydantic error (an item of ``ValidationError.errors()``),
    with the field a :class:`FieldError` names appended."""
    loc = tuple(error.get("loc", ()))
    ctx = error.get("ctx")
    cause = ctx.get("error") if isinstance(ctx, Mapping) else None
    return loc + cause.loc if isinstance(cause, FieldError) else loc


def error_reason(error: Mapping[str, Any]) -> tuple[str, str | None]:
    """What one pydantic error says, in words, and the setting it concerns (or None).

    A list over one of the schema's :data:`CAPS` names the setting that bounds it and
    that it cannot be raised past the cap: ``"2001 frames exceed the window schema's
    cap of 2000 (PGG_MAX_FRAMES may lower this limit, not raise it)"``.
    """
    loc = error_loc(error)
    ctx = error.get("ctx")
    name = loc[-1] if loc else None
    if (error.get("type") == "too_long" and isinstance(name, str) and name in CAPS
            and isinstance(ctx, Mapping) and ctx.get("max_length") == CAPS[name][0]):
        cap, setting = CAPS[name]
        n = ctx.get("actual_length")
        return (f"{'more' if n is None else n} {name} exceed the window schema's cap of "
                f"{cap} ({setting} may lower this limit, not raise it)"), setting
    return str(error.get("msg", "invalid")), None


def field_path(loc: tuple[int | str, ...], prefix: str = "") -> str:
    """pydantic ``loc`` -> dotted field path: ``("frames", 2, "t_s")`` -> ``"frames[2].t_s"``,
    below ``prefix`` when given (``"body"`` for the empty location without one)."""
    path = prefix
    for part in loc:
        if isinstance(part, int):
            path += f"[{part}]"
        else:
            path += ("." if path else "") + part
    return path or "body"


def parse_window(data: Any) -> Window:
    """Validate a JSON-like mapping as a :class:`Window`.

    Raises:
        InvalidInput: naming the first offending field (e.g.
            ``frames[2].pose.lat_deg``) and the reason.
    """
    try:
        return Window.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        reason, limit = error_reason(first)
        raise InvalidInput(field_path(error_loc(first)), reason, limit=limit) from exc
