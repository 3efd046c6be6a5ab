"""MOTChallenge text files (detections, ground truth, tracker output) as arrays.

A MOT line is ``frame, id, left, top, width, height, score, ...`` (px, frames
from 1; ``id`` is -1 in detection files). Boxes are turned into ``x1, y1, x2, y2``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class MotSequence:
    """R rows of one MOT file, sorted by frame.

    Attributes:
        frame: int64 (R,) frame numbers (from 1).
        ids: int64 (R,) object ids (-1 in detection files).
        boxes: float64 (R, 4) ``x1, y1, x2, y2`` (px).
        scores: float64 (R,) column 7 (detection confidence; 1 in ground truth).
    """

    frame: IntArray
    ids: IntArray
    boxes: FloatArray
    scores: FloatArray

    @property
    def n_frames(self) -> int:
        """Last frame number (0 for an empty file)."""
        return int(self.frame.max()) if len(self.frame) else 0

    def frame_slices(self) -> list[slice]:
        """``slices[k - 1]`` selects the rows of frame k, for k = 1 .. n_frames."""
        ks = np.arange(1, self.n_frames + 1)
        lo = np.searchsorted(self.frame, ks, side="left")
        hi = np.searchsorted(self.frame, ks, side="right")
        return [slice(int(a), int(b)) for a, b in zip(lo, hi, strict=True)]


def read_mot(path: str | Path) -> MotSequence:
    """Read a MOT file (comma separated, at least 7 columns).

    Raises:
        InvalidInput: the file has too few columns or non-numeric values.
    """
    try:
        data = np.loadtxt(path, delimiter=",", ndmin=2)
    except ValueError as exc:
        raise InvalidInput(str(path), f"not a MOT text file: {exc}") from exc
    if data.size == 0:
        data = np.empty((0, 7))
    if data.shape[1] < 7:
        raise InvalidInput(str(path), f"expected >= 7 columns, got {data.shape[1]}")
    data = data[np.argsort(data[:, 0], kind="stable")]
    tlwh = data[:, 2:6]
    boxes = np.concatenate([tlwh[:, :2], tlwh[:, :2] + tlwh[:, 2:]], axis=1)
    return MotSequence(data[:, 0].astype(np.int64), data[:, 1].astype(np.int64), boxes,
                       data[:, 6].astype(np.float64))
