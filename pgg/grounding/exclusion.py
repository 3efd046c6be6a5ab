"""Mutual exclusion of tracks seen in the same frame (``exclusive_masks``).

A segmenter returns one mask per object instance: two path masks of one frame
are two ways, not one way twice (only an occluder that cuts a way's ground in
two, with probability ``mask_split_prob``, gives one way two masks). Tracks
that share a frame therefore cannot both be the same OSM element. For two such
tracks X and Y with independent beliefs ``p_X`` and ``p_Y``, the joint over
assignments without the pairs ``X = Y = j`` has the marginal

    ``P(Y = j) ∝ p_Y(j) (1 - (1 - mask_split_prob) p_X(j))``

(the two-track JPDA marginal; "not in the map" is never excluded: two false
positives may share it). With several co-visible tracks their factors
multiply (the independent approximation). Applied once per window to the
posteriors after the window's update, all tracks from the same inputs: a track
that claims a way more weakly than a co-visible one is pushed to its next
candidate, and the stronger one loses only what the weaker one claimed.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.grounding.association import _pair_codes
from pgg.grounding.belief import LOG_MIN, TrackBelief

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]


#: Most distinct pairs of simultaneous tracks of one kind a window's exclusion takes.
#: A real window holds a few hundred (tens of facades or ways a frame); a window of
#: thousands of one-box tracks would hold millions, each costing the exclusion's
#: arrays K entries: such a window is grounded without it (``covisible_pairs``
#: returns None).
MAX_COVISIBLE_PAIRS = 250_000


def covisible_pairs(track_index: npt.ArrayLike, frame: npt.ArrayLike,
                    max_pairs: int = MAX_COVISIBLE_PAIRS) -> IntArray | None:
    """Pairs of distinct tracks with an observation in a common frame.

    Memory and time grow with the pairs, not with the square of the tracks: each
    frame's tracks are paired among themselves, a run of frames at a time (at most
    ``max_pairs`` pairs before those seen in several frames are merged), and the
    runs' pairs merged.

    Args:
        track_index: (N,) track of each observation (>= 0).
        frame: (N,) frame of each observation (any int64 or float64 label:
            observations with equal labels are simultaneous).
        max_pairs: most distinct pairs.

    Returns:
        int64 (P, 2), each unordered pair once, ``a < b``, sorted; None when there
        are more than ``max_pairs``.
    """
    ti = np.asarray(track_index, dtype=np.int64).reshape(-1)
    fr = np.asarray(frame).reshape(-1)
    if len(ti) != len(fr):
        raise InvalidInput("frame", f"expected shape ({len(ti)},), got {fr.shape}")
    if len(ti) == 0:
        return np.zeros((0, 2), np.int64)
    _, f_code = np.unique(fr, return_inverse=True)
    n_t = int(ti.max()) + 1
    # each (frame, track) once, grouped by frame, tracks ascending within a frame
    seen = np.unique(f_code.reshape(-1).astype(np.int64) * n_t + ti)
    frames, tracks = seen // n_t, seen % n_t
    starts = np.flatnonzero(np.r_[True, frames[1:] != frames[:-1]])
    sizes = np.diff(np.r_[starts, len(seen)])
    per_frame = sizes * (sizes - 1) // 2
    if int(per_frame.max()) > max_pairs:  # one frame's pairs are distinct
        return None
    codes = np.zeros(0, np.int64)
    # runs of frames of at most max_pairs pairs (before merging) each
    run = np.cumsum(per_frame) // max(max_pairs, 1)
    for r in np.unique(run):
        frs = np.flatnonzero(run == r)
        lo, hi = int(starts[frs[0]]), int(starts[frs[-1]] + sizes[frs[-1]])
        st, sz = starts[frs] - lo, sizes[frs]
        # element p of a frame of size k starting at s pairs with s + k - 1 - p later ones
        later = np.repeat(st + sz, sz) - np.arange(hi - lo) - 1
        a = np.repeat(np.arange(hi - lo), later)
        b = a + 1 + np.arange(len(a)) - np.repeat(np.cumsum(later) - later, later)
        t = tracks[lo:hi]
        codes = np.union1d(codes, t[a] * n_t + t[b])  # a < b within a frame
        if len(codes) > max_pairs:
            return None
    return np.column_stack([codes // n_t, codes % n_t]).astype(np.int64)


def exclude(beliefs: Sequence[TrackBelief], pairs: npt.ArrayLike,
            split_prob: float) -> list[TrackBelief]:
    """Apply the co-visibility exclusion to every track of ``pairs`` (see module doc).

    Args:
        beliefs: T track beliefs (posteriors of one window).
        pairs: (P, 2) indices into ``beliefs`` of co-visible tracks.
        split_prob: probability in [0, 1) that two simultaneous masks are one
            element (an occluder split it). 0: strict exclusion.

    Returns:
        T beliefs; a track in no pair is returned as it was. Keys, order, counts,
        time and version are kept; log-beliefs, null and floor are renormalized.
    """
    if not 0.0 <= split_prob < 1.0:
        raise InvalidInput("mask_split_prob", f"must be in [0, 1), got {split_prob!r}")
    pr = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    out = list(beliefs)
    if not len(pr):
        return out
    sizes = np.array([len(b.keys) for b in beliefs], dtype=np.int64)
    offsets = np.zeros(len(beliefs) + 1, dtype=np.int64)
    np.cumsum(sizes, out=offsets[1:])
    keys = np.concatenate([b.keys for b in beliefs]).astype(np.int64)
    logb = np.concatenate([b.log_belief for b in beliefs]).astype(np.float64)
    owner = np.repeat(np.arange(len(beliefs), dtype=np.int64), sizes)
    # Both directions: every entry (track y, key j) of a pair looks up p_x(j).
    ys = np.concatenate([pr[:, 0], pr[:, 1]])
    xs = np.concatenate([pr[:, 1], pr[:, 0]])
    cnt = sizes[ys]
    total = int(cnt.sum())
    if total == 0:
        return out
    ent = (np.repeat(offsets[ys], cnt)
           + np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt))  # entries of y
    codes = _pair_codes(np.concatenate([owner, np.repeat(xs, cnt)]),
                        np.concatenate([keys, keys[ent]]))
    own, want = codes[:len(keys)], codes[len(keys):]
    order = np.argsort(own, kind="stable")
    pos = np.minimum(np.searchsorted(own[order], want), len(own) - 1)
    found = own[order][pos] == want
    p_x = np.where(found, np.exp(logb[order[pos]]), 0.0)
    term = np.log(np.maximum(1.0 - (1.0 - split_prob) * np.minimum(p_x, 1.0), 1e-300))
    penalty = np.bincount(ent, weights=term, minlength=len(keys))
    for y in np.unique(owner[penalty < 0.0]).tolist():
        b = beliefs[y]
        lo, hi = int(offsets[y]), int(offsets[y + 1])
        new = b.log_belief + penalty[lo:hi]
        parts = new if b.null_log_belief is None else np.append(new, b.null_log_belief)
        norm = float(np.logaddexp.reduce(parts))
        new = np.maximum(new - norm, LOG_MIN)
        rank = np.argsort(-new, kind="stable")
        out[y] = TrackBelief(b.keys[rank], new[rank],
                             None if b.null_log_belief is None
                             else max(b.null_log_belief - norm, LOG_MIN),
                             max(b.floor - norm, LOG_MIN), b.n_updates, b.last_t_s, b.version)
    return out
