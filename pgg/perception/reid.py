"""Re-ID appearance embeddings without learned weights: striped colour histograms.

The fallback for when no OSNet-style model is configured. Each person box is
cut into horizontal stripes (by default thirds: head/shoulders, torso, legs),
of which only the inner ``inner_width`` share of the width is used, since the
box edges are mostly background. Each stripe votes into

* a hue histogram (``hue_bins`` circular bins over 0-360 deg), each pixel
  weighted by its colourfulness ``c = S * min(1, V / dark_value)``: greys
  (low saturation) and near-blacks (whose hue and saturation are JPEG noise)
  do not vote hue;
* a grey-level histogram (``grey_bins`` bins over V in [0, 1]) weighted by
  ``1 - c``, so a black jacket and a white shirt still differ.

Each pixel therefore votes a total weight of 1, split between the two; votes
are linearly interpolated between the two nearest bin centres (soft binning),
so a small hue or brightness shift moves mass smoothly instead of across a
bin edge. Each stripe's block is divided by its pixel count (a stripe's
votes sum to 1, whatever its size), the blocks are concatenated and the
vector L2-normalized; compare embeddings by cosine (dot product). Saturation
and hue do not change when all channels scale together, so the hue part is
invariant to exposure; the grey part is not.

A box that, clipped to the image, leaves fewer than one column or than
``stripes`` rows of pixels has no appearance: it gets the uniform unit vector
``1 / sqrt(D)`` (see :func:`degenerate_embedding`), finite as the wire schema
requires, whose cosine with any real embedding is low (about
``sqrt(stripes / D)`` for a one-colour figure).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.perception.hog import as_boxes, as_image_u8

Float32Array = npt.NDArray[np.float32]


@dataclass(frozen=True)
class ColourConfig:
    """Parameters of :func:`colour_embedding`.

    Attributes:
        stripes: horizontal stripes per box (>= 1); 3 separates upper body,
            trunk and legs; more stripes are more specific but less tolerant of
            box misalignment.
        inner_width: share of the box width used, centred (0, 1]; keeps the
            background beside the body out.
        hue_bins: circular hue bins (>= 2); more bins tell similar colours apart
            but are more sensitive to white balance.
        grey_bins: grey-level bins (>= 2) over V in [0, 1].
        dark_value: V (0-1] below which hue is discounted linearly; the hue of a
            near-black pixel is noise.
    """

    stripes: int = 3
    inner_width: float = 0.8
    hue_bins: int = 16
    grey_bins: int = 8
    dark_value: float = 0.2

    def __post_init__(self) -> None:
        if self.stripes < 1:
            raise InvalidInput("stripes", f"must be >= 1, got {self.stripes}")
        if not 0.0 < self.inner_width <= 1.0:
            raise InvalidInput("inner_width", f"must be in (0, 1], got {self.inner_width}")
        for name in ("hue_bins", "grey_bins"):
            if getattr(self, name) < 2:
                raise InvalidInput(name, f"must be >= 2, got {getattr(self, name)}")
        if not 0.0 < self.dark_value <= 1.0:
            raise InvalidInput("dark_value", f"must be in (0, 1], got {self.dark_value}")

    @property
    def dim(self) -> int:
        """Embedding length D = stripes * (hue_bins + grey_bins)."""
        return self.stripes * (self.hue_bins + self.grey_bins)


def degenerate_embedding(cfg: ColourConfig | None = None) -> Float32Array:
    """The embedding (D,) given to a box with no usable pixels: uniform, unit norm."""
    d = (cfg or ColourConfig()).dim
    return np.full(d, 1.0 / math.sqrt(d), dtype=np.float32)


def _soft_hist(pos: npt.NDArray[np.float64], weight: npt.NDArray[np.float64], bins: int,
               circular: bool) -> npt.NDArray[np.float64]:
    """Linear-interpolated histogram; ``pos`` in bin units (bin i centred at i)."""
    lo = np.floor(pos)
    frac = pos - lo
    lo_i = lo.astype(np.intp)
    hi_i = lo_i + 1
    if circular:
        lo_i, hi_i = lo_i % bins, hi_i % bins
    else:
        lo_i, hi_i = np.clip(lo_i, 0, bins - 1), np.clip(hi_i, 0, bins - 1)
    hist = (np.bincount(lo_i, weight * (1.0 - frac), minlength=bins)
            + np.bincount(hi_i, weight * frac, minlength=bins))
    return np.asarray(hist, dtype=np.float64)


def _stripe_block(hsv: npt.NDArray[np.float32], cfg: ColourConfig) -> npt.NDArray[np.float64]:
    h = hsv[:, :, 0].ravel().astype(np.float64)  # deg [0, 360)
    s = hsv[:, :, 1].ravel().astype(np.float64)  # [0, 1]
    v = hsv[:, :, 2].ravel().astype(np.float64)  # [0, 1]
    colourful = s * np.minimum(1.0, v / cfg.dark_value)
    hue = _soft_hist(h * (cfg.hue_bins / 360.0) - 0.5, colourful, cfg.hue_bins, circular=True)
    grey = _soft_hist(v * (cfg.grey_bins - 1), 1.0 - colourful, cfg.grey_bins, circular=False)
    result: npt.NDArray[np.float64] = np.concatenate([hue, grey]) / h.size
    return result


def colour_embedding(image_bgr: npt.ArrayLike, boxes_xyxy: npt.ArrayLike,
                     cfg: ColourConfig | None = None, field: str = "image") -> Float32Array:
    """Striped HSV colour histograms of person boxes, L2-normalized (see the module doc).

    Args:
        image_bgr: uint8 (H, W, 3) BGR.
        boxes_xyxy: (N, 4) pixels ``(x0, y0, x1, y1)``; parts off the image are
            clipped away.
        cfg: histogram layout (see :class:`ColourConfig`).
        field: name of the image in errors, e.g. ``frames[2].images.left``.

    Returns:
        (N, D) float32, each row unit-norm, D = ``cfg.dim`` (72 by default);
        :func:`degenerate_embedding` for a box with no usable pixels.

    Raises:
        InvalidInput: an image that is not uint8 (H, W, 3), or bad boxes.
    """
    cfg = cfg or ColourConfig()
    img = as_image_u8(image_bgr, field, colour=True)
    boxes = as_boxes(boxes_xyxy)
    height, width = img.shape[:2]
    out = np.empty((boxes.shape[0], cfg.dim), dtype=np.float32)
    shrink = (1.0 - cfg.inner_width) / 2.0
    bw = boxes[:, 2] - boxes[:, 0]
    x0 = np.clip(np.rint(boxes[:, 0] + shrink * bw), 0, width).astype(np.intp)
    x1 = np.clip(np.rint(boxes[:, 2] - shrink * bw), 0, width).astype(np.intp)
    y0 = np.clip(np.rint(boxes[:, 1]), 0, height).astype(np.intp)
    y1 = np.clip(np.rint(boxes[:, 3]), 0, height).astype(np.intp)
    # One crop per box: crops differ in size, and boxes per frame are few.
    for i in range(boxes.shape[0]):
        if x1[i] - x0[i] < 1 or y1[i] - y0[i] < cfg.stripes:
            out[i] = degenerate_embedding(cfg)
            continue
        crop = img[y0[i]:y1[i], x0[i]:x1[i]].astype(np.float32) / np.float32(255.0)
        # float input: H in degrees [0, 360), S and V in [0, 1]
        hsv = np.asarray(cv2.cvtColor(crop, cv2.COLOR_BGR2HSV), dtype=np.float32)
        rows = np.linspace(0, hsv.shape[0], cfg.stripes + 1).round().astype(np.intp)
        vec = np.concatenate([_stripe_block(hsv[rows[k]:rows[k + 1]], cfg)
                              for k in range(cfg.stripes)])
        out[i] = vec / np.linalg.norm(vec)  # > 0: each stripe's votes sum to 1
    return out
