"""True sightings of one window as parallel arrays, and the kind codes they use.

A sighting is one (frame, object) pair that the camera really sees, with its exact
image box and optical-frame depth; :class:`pgg.sim.render.Renderer` casts them and
:mod:`pgg.sim.detector` turns them into detections.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

BUILDING, PATH, PERSON, CAR = 0, 1, 2, 3
KIND_LABELS = ("building", "path", "person", "car")


@dataclass(frozen=True)
class Sightings:
    """M true sightings of one window (parallel arrays).

    Attributes:
        frame: int64 (M,) frame index within the window.
        kind: int64 (M,) BUILDING, PATH, PERSON or CAR.
        obj: int64 (M,) feature index (buildings, paths), person or car index.
        bbox: (M, 4) exact box x0, y0, x1, y1, pixels, inside the image.
        depth_m: (M,) optical-frame z of the object point at the box centre, metres.
        range_frac: (M,) horizontal range / the label's maximum range.
        hidden_frac: (M,) fraction of the object occluded or cut off by the image edge.
        side: (M,) optical x of the object point (> 0: right of the camera), metres.
    """

    frame: IntArray
    kind: IntArray
    obj: IntArray
    bbox: FloatArray
    depth_m: FloatArray
    range_frac: FloatArray
    hidden_frac: FloatArray
    side: FloatArray

    def __len__(self) -> int:
        return len(self.frame)

    @classmethod
    def concat(cls, parts: list[Sightings]) -> Sightings:
        """One batch from several, ordered by frame (stable within a frame)."""
        cat = {name: np.concatenate([getattr(p, name) for p in parts])
               for name in cls.__dataclass_fields__}
        order = np.argsort(cat["frame"], kind="stable")
        return cls(**{k: v[order] for k, v in cat.items()})

    @classmethod
    def empty(cls) -> Sightings:
        """No sightings."""
        i, f = np.zeros(0, np.int64), np.zeros(0)
        return cls(i, i, i, np.zeros((0, 4)), f, f, f, f)
