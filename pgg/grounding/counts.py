"""Counts of unique tracks per class per window ("16 cars parked on either side")."""

from __future__ import annotations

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
    valid = sorted(set(valid_labels))
    labs = np.asarray(list(labels), dtype=object)
    n = len(labs)
    ids = np.asarray(track_ids).reshape(-1)
    if len(ids) != n:
        raise InvalidInput("track_ids", f"expected {n} items (one per label), got {len(ids)}")
    win = (np.zeros(n, np.int64) if window is None
           else np.asarray(window, dtype=np.int64).reshape(-1))
    if len(win) != n:
        raise InvalidInput("window", f"expected {n} items (one per label), got {len(win)}")
    if n == 0:
        return TrackCounts(np.empty(0, np.int64), [], np.empty(0, np.int64))
    uniq_labels, label_code = np.unique(labs.astype(str), return_inverse=True)
    unknown = [str(u) for u in uniq_labels if u not in set(valid)]
    if unknown:
        raise InvalidInput("label", f"unknown label {unknown[0]!r}; valid: {', '.join(valid)}")
    _, track_code = np.unique(ids.astype(str), return_inverse=True)
    triples = np.stack([win, label_code.reshape(-1), track_code.reshape(-1)], axis=1)
    distinct = np.unique(triples, axis=0)  # one row per (window, label, track)
    pairs, count = np.unique(distinct[:, :2], axis=0, return_counts=True)
    return TrackCounts(pairs[:, 0].astype(np.int64), [str(uniq_labels[c]) for c in pairs[:, 1]],
                       count.astype(np.int64))
