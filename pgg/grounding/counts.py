"""Counts of unique tracks per class per window ("16 cars parked on either side")."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput

IntArray = npt.NDArray[np.int64]

#: Labels pgg counts unless the caller gives its own set.
DEFAULT_LABELS: frozenset[str] = frozenset({
    "person", "car", "bicycle", "motorcycle", "bus", "truck", "dog", "building", "tree",
    "bench", "traffic light", "stop sign", "wheelchair", "scooter",
})


@dataclass(frozen=True)
class TrackCounts:
    """Unique-track counts, one row per (window, label) present.

    Attributes:
        window: int64 (R,) window index.
        label: R labels.
        count: int64 (R,) number of distinct tracks of that label in that window.
    """

    window: IntArray
    label: list[str]
    count: IntArray

    def as_dict(self, window: int = 0) -> dict[str, int]:
        """``{label: count}`` of one window."""
        return {lab: int(c) for w, lab, c in zip(self.window, self.label, self.count,
                                                 strict=True) if int(w) == window}


def count_tracks(labels: Sequence[str], track_ids: Sequence[str] | npt.ArrayLike,
                 window: npt.ArrayLike | None = None,
                 valid_labels: Iterable[str] = DEFAULT_LABELS) -> TrackCounts:
    """Count distinct tracks per label per window.

    Args:
        labels: N detection labels.
        track_ids: N track ids (strings or ints); a track seen in many frames of a
            window counts once.
        window: int (N,) window index of each detection, or None (one window, 0).
        valid_labels: the label set; anything else is rejected.

    Returns:
        Rows sorted by (window, label).

    Raises:
        InvalidInput: an unknown label, or lengths that differ.
    """
    valid = set(valid_labels)
    labs = [str(lab) for lab in labels]
    n = len(labs)
    ids = np.asarray(track_ids).reshape(-1)
    if len(ids) != n:
        raise InvalidInput("track_ids", f"expected {n} items (one per label), got {len(ids)}")
    win = ([0] * n if window is None
           else np.asarray(window, dtype=np.int64).reshape(-1).tolist())
    if len(win) != n:
        raise InvalidInput("window", f"expected {n} items (one per label), got {len(win)}")
    unknown = sorted(set(labs) - valid)
    if unknown:
        raise InvalidInput("label", f"unknown label {unknown[0]!r}; "
                                    f"valid: {', '.join(sorted(valid))}")
    # A window holds a few hundred detections: sets of Python tuples beat np.unique's
    # sorts of string arrays several times over. A track is its id's text (7 and "7"
    # are one track).
    distinct = set(zip(win, labs, map(str, ids.tolist()), strict=True))
    per = Counter((w, lab) for w, lab, _ in distinct)
    rows = sorted(per)
    return TrackCounts(np.array([w for w, _ in rows], dtype=np.int64).reshape(-1),
                       [lab for _, lab in rows],
                       np.array([per[r] for r in rows], dtype=np.int64).reshape(-1))
