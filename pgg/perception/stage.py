"""The perception stage: images, depth maps and LiDAR in, detections with depth out.

For every frame that carries images or a point cloud, :func:`perceive_window`
fills in what the robot did not send:

1. **Detections.** A frame with a left image and no detections is detected:
   with the zero-shot detector when one is configured (:class:`ModelSet`, the
   prompt is the default classes plus the noun phrases of the window's
   description), else OpenCV's HOG people detector (persons only).
2. **Depth**, per detection without ``depth_m``, from the best source present:
   LiDAR points in the box (projected into the image; they win where there are
   enough), else the depth map the robot sent, else stereo (the ONNX stereo
   net when configured, else SGBM on the rectified pair), else, for objects
   that stand on the ground, the ground plane through the box's bottom centre
   (the camera's height and attitude; paths use the box centre, which lies on
   the ground); ``point_px`` then names that contact pixel, so the projection
   lands on the ground. Each source sets ``depth_sigma_m`` except stereo, whose z^2
   model the projection applies itself. With a segmenter configured, depth
   from a map or stereo is the median over the object's mask (SAM prompted
   with the box) rather than over the box core.
3. **Re-ID embeddings** for person boxes without one (the ONNX re-ID net when
   configured, else a colour-histogram embedding).

Frames without images or LiDAR pass through unchanged unless a detection
without depth stands on the ground (a mono camera or tripod that sends boxes
only: the ground plane places it), so detections-only windows with depth cost
nothing here. Images are dropped from the output unless the
window has no description (then the augmentation stage's VLM may describe the
frames). Pairs are taken as rectified (the camera model describes the
rectified left camera; its distortion should then be zero).

Bad images are named by frame and camera: ``frames[3].images.left`` "is not a
decodable JPEG or PNG image", or its size differs from ``camera``.
"""

from __future__ import annotations

import asyncio
import contextlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.geo import CameraModel, Rigid, camera_rig
from pgg.perception.depth import (
    box_depth,
    decode_depth_png,
    depth_from_float32,
    disparity_to_depth,
    mask_depth,
)
from pgg.perception.ground_plane import ground_depth
from pgg.perception.hog import HogConfig, HogPeopleDetector
from pgg.perception.image_files import HeaderError, ImageHeader, decode_file, image_header
from pgg.perception.lidar import lidar_depth_map, sparse_box_depth
from pgg.perception.models import ModelSet, mask_centroid, prompt_phrases
from pgg.perception.reid import colour_embedding
from pgg.perception.stereo import StereoConfig, compute_disparity
from pgg.schemas import LABELS, MAX_DEPTH_M, DepthImage, Detection, Frame, Window

FloatArray = npt.NDArray[np.float64]
UInt8Array = npt.NDArray[np.uint8]

ON_THE_GROUND = ("person", "car", "bicycle", "bus", "truck", "motorcycle", "scooter",
                 "wheelchair", "dog", "bench")
"""Labels whose box bottom touches the ground (the ground-plane fallback)."""
DEFAULT_PHRASES = ("building", "path", "person", "car")
"""The zero-shot detector's default classes (plus the description's noun phrases)."""


@dataclass(frozen=True)
class PerceptionConfig:
    """What the perception stage does with images.

    Attributes:
        detect: detect on frames that carry a left image but no detections.
        hog: the HOG people detector's parameters (no detector model configured);
            detecting at up to 1280 px wide finds people from ~190 px tall in a
            2448 px rig image (within ~20 m) at ~0.2 s a frame.
        stereo: SGBM parameters (no stereo model configured).
        body_height_m: height of the body origin above the ground, for the
            ground plane (0: the body frame sits on the ground, as REP-103
            suggests for ground robots).
        ground_sigma_px: pixel-row 1-sigma of a box's bottom edge.
        ground_sigma_attitude_rad: 1-sigma of roll and pitch.
        depth_map_sigma_rel: relative 1-sigma of depths taken from a depth map
            the robot sent (its sensor is unknown here; 2 % suits most RGB-D
            and LiDAR-densified maps).
        embed: compute re-ID embeddings for person boxes.
        workers: windows perceived at once, a thread each (``PGG_PERCEPTION_WORKERS``);
            the others wait. Each holds its decoded images and the SGBM buffers
            (~280 MB for a 2448x2048 stereo pair): on the default executor, sized by
            the CPU count, 8 such windows at once took a gateway from 256 MB to 1.86 GB.
            More than the CPUs gains no throughput (HOG and SGBM are CPU-bound).
    """

    detect: bool = True
    hog: HogConfig = field(default_factory=lambda: HogConfig(max_width_px=1280))
    stereo: StereoConfig = field(default_factory=StereoConfig)
    body_height_m: float = 0.0
    ground_sigma_px: float = 2.0
    ground_sigma_attitude_rad: float = 0.01
    depth_map_sigma_rel: float = 0.02
    embed: bool = True
    workers: int = 2

    def __post_init__(self) -> None:
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")


def _frame_needs(frame: Frame) -> bool:
    if frame.images is not None or frame.lidar is not None:
        return True
    for d in frame.detections:  # a loop: a gateway asks this of every request
        if d.depth_m is None and (d.label in ON_THE_GROUND or d.label == "path"):
            return True
    return False


def needs_perception(window: Window) -> bool:
    """Whether any frame carries images or LiDAR, or a detection the ground plane can
    place (one that stands on the ground, without depth); else the stage passes through."""
    return any(_frame_needs(f) for f in window.frames)


def _check_header(data: bytes, field: str, camera: CameraModel) -> ImageHeader:
    """The file's header, its size checked against the camera before anything is decoded
    (a small file may declare gigapixels)."""
    try:
        header = image_header(data)
    except HeaderError as exc:
        raise InvalidInput(field, f"is not a decodable JPEG or PNG image ({len(data)} bytes: "
                                  f"{exc})") from exc
    if (header.width_px, header.height_px) != (camera.width_px, camera.height_px):
        raise InvalidInput(field, f"is {header.width_px}x{header.height_px} px but camera says "
                                  f"{camera.width_px}x{camera.height_px}")
    return header


def decode_image(data: bytes, field: str, camera: CameraModel) -> UInt8Array:
    """A JPEG/PNG as (H, W, 3) uint8 BGR, checked against the camera's size.

    The size is read from the file's header and checked before the pixels are
    decoded; EXIF orientation is ignored (pixel coordinates are the sensor's).

    Raises:
        InvalidInput: naming ``field`` when the bytes are no JPEG or PNG, do not
            decode, or the size is not the camera's.
    """
    _check_header(data, field, camera)
    image = decode_file(data, cv2.IMREAD_COLOR)
    if image is None or image.shape[:2] != (camera.height_px, camera.width_px):
        raise InvalidInput(field, f"is not a decodable JPEG or PNG image ({len(data)} bytes)")
    return np.ascontiguousarray(image, dtype=np.uint8)


def decode_depth(depth: DepthImage, field: str, camera: CameraModel) -> npt.NDArray[np.float32]:
    """A depth map as (H, W) float32 metres (NaN = none), checked against the camera.

    Raises:
        InvalidInput: naming ``field`` for undecodable data or the wrong size.
    """
    if depth.encoding == "png_uint16_mm":
        _check_header(depth.data, field, camera)
    try:
        if depth.encoding == "png_uint16_mm":
            dmap = decode_depth_png(depth.data)
        else:
            raw = np.frombuffer(depth.data, "<f4").reshape(depth.height_px or 0,
                                                            depth.width_px or 0)
            dmap = depth_from_float32(raw)
    except InvalidInput as exc:
        raise InvalidInput(field, exc.reason) from exc
    except ValueError as exc:
        raise InvalidInput(field, f"does not decode: {exc}") from exc
    h, w = dmap.shape
    if (w, h) != (camera.width_px, camera.height_px):
        raise InvalidInput(field, f"is {w}x{h} px but camera says "
                                  f"{camera.width_px}x{camera.height_px}")
    return dmap


def _no_depth(depth: FloatArray) -> npt.NDArray[np.bool_]:
    """Where ``depth`` holds no depth a detection may carry: NaN, <= 0, or beyond
    :data:`~pgg.schemas.MAX_DEPTH_M` (a sensor's 3e38 or a 50 km LiDAR return, which
    ``model_copy`` would not have checked); the next source is tried there."""
    return ~((depth > 0.0) & (depth <= MAX_DEPTH_M))


def _boxes(dets: list[Detection]) -> FloatArray:
    return np.asarray([d.bbox_xyxy_px for d in dets], np.float64).reshape(-1, 4)


class _Perceiver:
    """One window's perception: the decoded inputs of a frame and the configured models."""

    def __init__(self, window: Window, config: PerceptionConfig, models: ModelSet | None,
                 hog: HogPeopleDetector) -> None:
        self.window = window
        self.cfg = config
        self.models = models
        self.hog = hog
        self.camera, self.mount = camera_rig(window.camera)
        defaults = list(DEFAULT_PHRASES)
        self.phrases = prompt_phrases(window.description or "", defaults)

    def frame(self, i: int, frame: Frame) -> Frame:
        images = frame.images
        prefix = f"frames[{i}]"
        left = right = None
        if images is not None and images.left is not None:
            left = decode_image(images.left.data, f"{prefix}.images.left", self.camera)
        if images is not None and images.right is not None:
            right = decode_image(images.right.data, f"{prefix}.images.right", self.camera)
        dets = list(frame.detections)
        if not dets and left is not None and self.cfg.detect:
            dets = self._detect(left)
        dets = self._depth(i, frame, dets, left, right)
        if self.cfg.embed and left is not None:
            dets = self._embed(left, dets)
        keep_images = self.window.description is None
        return frame.model_copy(update={"detections": dets,
                                        "images": frame.images if keep_images else None,
                                        "lidar": None})

    def _detect(self, left: UInt8Array) -> list[Detection]:
        if self.models is not None and self.models.detector is not None:
            rgb = cv2.cvtColor(left, cv2.COLOR_BGR2RGB)
            found = self.models.detector.detect(rgb, self.phrases)
            return [Detection(label=b.label, score=float(b.score), bbox_xyxy_px=b.bbox_xyxy)
                    for b in found if b.label in LABELS]
        boxes, scores = self.hog.detect(left)
        return [Detection(label="person", score=float(s),
                          bbox_xyxy_px=(float(b[0]), float(b[1]), float(b[2]), float(b[3])))
                for b, s in zip(boxes, scores, strict=True)]

    def _depth(self, i: int, frame: Frame, dets: list[Detection], left: UInt8Array | None,
               right: UInt8Array | None) -> list[Detection]:
        todo = [k for k, d in enumerate(dets) if d.depth_m is None]
        if not todo:
            return dets
        boxes = _boxes([dets[k] for k in todo])
        depth = np.full(len(todo), np.nan)
        sigma = np.full(len(todo), np.nan)
        point = np.full((len(todo), 2), np.nan)  # the pixel the depth belongs to
        if frame.lidar is not None:
            field = f"frames[{i}].lidar.points_xyz_f32"
            body_from_lidar = None
            if frame.lidar.body_from_lidar is not None:
                t = frame.lidar.body_from_lidar
                body_from_lidar = Rigid.from_quaternion(t.translation_m, t.rotation_xyzw)
            sparse = lidar_depth_map(frame.lidar.points_xyz_f32, self.camera, self.mount,
                                     body_from_lidar, field=field)
            depth, sigma = sparse_box_depth(sparse, boxes)
        images = frame.images
        missing = _no_depth(depth)
        if missing.any() and images is not None and images.depth is not None:
            dmap = decode_depth(images.depth, f"frames[{i}].images.depth", self.camera)
            idx = np.flatnonzero(missing)
            got, point[idx] = self._sample(dmap, boxes[idx], left)
            depth[idx] = got
            sigma[idx] = self.cfg.depth_map_sigma_rel * got
            missing = _no_depth(depth)
        stereo = (left is not None and right is not None
                  and self.camera.stereo_baseline_m is not None)
        if missing.any() and stereo:
            assert left is not None and right is not None  # for the type checker
            dmap = self._stereo_depth(left, right)
            idx = np.flatnonzero(missing)
            depth[idx], point[idx] = self._sample(dmap, boxes[idx], left)  # sigma: z^2 model
            sigma[idx] = np.nan
            missing = _no_depth(depth)
        if missing.any():
            self._ground(frame, [f"frames[{i}].detections[{k}]" for k in todo],
                         [dets[k] for k in todo], boxes, depth, sigma, point, missing)
        out = list(dets)
        for j in np.flatnonzero(~_no_depth(depth)).tolist():
            k = todo[j]
            update: dict[str, object] = {"depth_m": float(depth[j])}
            if np.isfinite(sigma[j]) and sigma[j] > 0.0:
                update["depth_sigma_m"] = min(float(sigma[j]), MAX_DEPTH_M)
            if np.isfinite(point[j]).all():
                update["point_px"] = (float(point[j, 0]), float(point[j, 1]))
            out[k] = dets[k].model_copy(update=update)
        return out

    def _sample(self, dmap: npt.NDArray[np.float32], boxes: FloatArray,
                left: UInt8Array | None) -> tuple[FloatArray, FloatArray]:
        """Depth of each box and the pixel it belongs to: the median over the object's
        segmentation mask and the mask's centroid when a segmenter is configured (and
        the mask holds depth), else the median over the box core and NaN (the bbox
        centre is projected)."""
        core = box_depth(dmap, boxes)
        at = np.full((len(boxes), 2), np.nan)
        if self.models is None or self.models.segmenter is None or left is None or not len(boxes):
            return core, at
        masks = self.models.segmenter.masks(cv2.cvtColor(left, cv2.COLOR_BGR2RGB), boxes)
        masked = mask_depth(dmap, masks)
        for j, mask in enumerate(masks):
            centre = mask_centroid(mask) if np.isfinite(masked[j]) else None
            if centre is not None:
                at[j] = centre
        return np.where(np.isfinite(masked), masked, core), at

    def _stereo_depth(self, left: UInt8Array, right: UInt8Array) -> npt.NDArray[np.float32]:
        baseline = self.camera.stereo_baseline_m
        assert baseline is not None
        if self.models is not None and self.models.stereo is not None:
            disp = self.models.stereo.disparity(cv2.cvtColor(left, cv2.COLOR_BGR2RGB),
                                                cv2.cvtColor(right, cv2.COLOR_BGR2RGB))
        else:
            grey_l = np.asarray(cv2.cvtColor(left, cv2.COLOR_BGR2GRAY), np.uint8)
            grey_r = np.asarray(cv2.cvtColor(right, cv2.COLOR_BGR2GRAY), np.uint8)
            disp = compute_disparity(grey_l, grey_r, self.cfg.stereo).disparity_px
        return disparity_to_depth(disp, self.camera.fx_px, baseline)

    def _ground(self, frame: Frame, fields: list[str], dets: list[Detection],
                boxes: FloatArray, depth: FloatArray, sigma: FloatArray, point: FloatArray,
                missing: npt.NDArray[np.bool_]) -> None:
        """Fill ``depth`` / ``sigma`` / ``point`` in place from the ground plane where it
        applies; the point is the ground contact pixel, so the projection lands on the
        ground exactly (also for a pitched camera).

        A box entirely outside the image gets none (grounding refuses it, naming it); a
        contact pixel that ``camera.distortion`` cannot invert is refused here, naming the
        detection's ``bbox_xyxy_px`` (``fields``: each row's wire name), as grounding
        refuses it for a detection with depth.
        """
        rows = [j for j in np.flatnonzero(missing).tolist()
                if dets[j].label in ON_THE_GROUND or dets[j].label == "path"]
        if not rows:
            return
        b = boxes[rows]
        on_ground = np.array([dets[j].label != "path" for j in rows])
        # Halves first: the sum of two edges near 1.8e308 px would overflow to inf.
        v = np.where(on_ground, b[:, 3], b[:, 1] / 2.0 + b[:, 3] / 2.0)
        pixels = np.column_stack([b[:, 0] / 2.0 + b[:, 2] / 2.0, v])
        inside = ((b[:, 2] > 0.0) & (b[:, 0] < self.camera.width_px)
                  & (b[:, 3] > 0.0) & (b[:, 1] < self.camera.height_px))
        usable = inside & self.camera.invertible(pixels)
        bad = np.flatnonzero(inside & ~usable)
        if len(bad):
            x, y = pixels[bad[0]]
            raise InvalidInput(f"{fields[rows[int(bad[0])]]}.bbox_xyxy_px",
                               f"ground contact pixel ({x:.1f}, {y:.1f}) lies outside the "
                               "region where camera.distortion can be inverted (check the "
                               "coefficients)")
        keep = [r for r, ok in zip(rows, usable.tolist(), strict=True) if ok]
        if not keep:
            return
        px = pixels[usable]
        z, s = self._ground_depth(frame, px)
        depth[keep] = z
        sigma[keep] = s
        point[keep] = np.where(np.isfinite(z)[:, None], px, np.nan)

    def _ground_depth(self, frame: Frame, pixels: FloatArray) -> tuple[FloatArray, FloatArray]:
        """:func:`ground_depth` of invertible pixels; NaN for one whose finite-difference
        neighbours (a fraction of a pixel away) leave the invertible region."""
        def at(uv: FloatArray) -> tuple[FloatArray, FloatArray]:
            return ground_depth(self.camera, self.mount, frame.pose.roll_rad,
                                frame.pose.pitch_rad, uv, body_height_m=self.cfg.body_height_m,
                                sigma_px=self.cfg.ground_sigma_px,
                                sigma_attitude_rad=self.cfg.ground_sigma_attitude_rad)
        try:
            return at(pixels)
        except InvalidInput:
            z, s = np.full(len(pixels), np.nan), np.full(len(pixels), np.nan)
            for j in range(len(pixels)):  # rare: pixels at the edge of the region
                with contextlib.suppress(InvalidInput):
                    z[j:j + 1], s[j:j + 1] = at(pixels[j:j + 1])
            return z, s

    def _embed(self, left: UInt8Array, dets: list[Detection]) -> list[Detection]:
        rows = [k for k, d in enumerate(dets) if d.label == "person" and d.embedding is None]
        if not rows:
            return dets
        boxes = _boxes([dets[k] for k in rows])
        if self.models is not None and self.models.reid is not None:
            emb = self.models.reid.embed(cv2.cvtColor(left, cv2.COLOR_BGR2RGB), boxes)
        else:
            emb = colour_embedding(left, boxes)
        out = list(dets)
        for j, k in enumerate(rows):
            vec = np.asarray(emb[j], np.float64)
            if np.all(np.isfinite(vec)) and np.any(vec != 0.0):
                out[k] = dets[k].model_copy(update={"embedding": vec.tolist()})
        return out


def perceive_window(window: Window, config: PerceptionConfig | None = None,
                    models: ModelSet | None = None,
                    hog: HogPeopleDetector | None = None) -> Window:
    """Fill in detections, depth and embeddings from the window's images and LiDAR.

    Raises:
        InvalidInput: an undecodable or wrongly sized image or depth map, or a
            malformed point cloud, naming ``frames[i].images.<camera>`` /
            ``frames[i].lidar.points_xyz_f32``.
    """
    if not needs_perception(window):
        return window
    cfg = config or PerceptionConfig()
    perceiver = _Perceiver(window, cfg, models, hog or HogPeopleDetector(cfg.hog))
    frames = [perceiver.frame(i, f) if _frame_needs(f) else f
              for i, f in enumerate(window.frames)]
    return window.model_copy(update={"frames": frames})


class ImagePerception:
    """The in-process perception stage (a :class:`pgg.stages.PerceptionStage`).

    CPU-bound work runs in a pool of ``config.workers`` threads of its own, so the event
    loop keeps serving and image windows neither hold more memory than that many at
    once nor starve other users of the default executor (map loading).
    """

    def __init__(self, config: PerceptionConfig | None = None,
                 models: ModelSet | None = None) -> None:
        self._config = config or PerceptionConfig()
        self._models = models
        self._hog = HogPeopleDetector(self._config.hog)
        self._pool: ThreadPoolExecutor | None = None  # started with the first image window

    async def perceive(self, window: Window) -> Window:
        if not needs_perception(window):
            return window
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=self._config.workers,
                                            thread_name_prefix="pgg-perception")
        return await asyncio.get_running_loop().run_in_executor(
            self._pool, perceive_window, window, self._config, self._models, self._hog)

    async def health(self) -> None:
        return None

    async def close(self) -> None:
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False)
