"""Tracker state of pgg's ByteTrack: every live track as parallel arrays.

State in, state out: :func:`pgg.tracking.bytetrack.update` takes a
:class:`TrackerState` and returns a new one, so the state can live in the state
store between windows and a track continues on any gateway replica.

Wire format (``to_bytes``), little-endian: header ``<BxxxIqqd`` = format
version, K, frame, next_id, last_t_s (NaN: no frame yet); then per field, for
all K tracks: ids, start_frame, end_frame, tracklet_len (int64), score (f8),
x (K x 8 f8), upper triangle of P (K x 36 f8), status, activated (uint8):
32 + 394 K bytes.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.tracking.box_kalman import xyah_to_xyxy

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
UInt8Array = npt.NDArray[np.uint8]

#: ``status`` of a track matched recently (output when also ``activated``).
TRACKED = 1
#: ``status`` of a track unmatched since ``end_frame``, kept for recovery.
LOST = 2
_FORMAT = 1
_HEADER = struct.Struct("<BxxxIqqd")
_TRIU = np.triu_indices(8)
_PER_TRACK = 8 * 4 + 8 + 8 * 8 + 8 * 36 + 2


@dataclass(frozen=True, eq=False)
class TrackerState:
    """All live tracks of one camera stream (removed tracks are dropped).

    Attributes:
        ids: int64 (K,) track ids, unique, >= 1.
        x: float64 (K, 8) Kalman means ``[cx, cy, a, h, vcx, vcy, va, vh]`` (px, per
            frame); predicted for lost tracks, filtered for the rest.
        P: float64 (K, 8, 8) their covariances (symmetric).
        status: uint8 (K,) :data:`TRACKED` or :data:`LOST`.
        activated: bool (K,) confirmed (matched on two frames, or born on frame 1);
            only activated tracked tracks are reported.
        start_frame: int64 (K,) frame of birth.
        end_frame: int64 (K,) frame of the latest match.
        tracklet_len: int64 (K,) matches since birth or re-activation.
        score: float64 (K,) score of the latest matched detection.
        frame: frame counter of the latest update (1 on the first; 0 before).
        next_id: id the next new track gets.
        last_t_s: time (s) of the latest update, None before the first.
    """

    ids: IntArray
    x: FloatArray
    P: FloatArray
    status: UInt8Array
    activated: BoolArray
    start_frame: IntArray
    end_frame: IntArray
    tracklet_len: IntArray
    score: FloatArray
    frame: int = 0
    next_id: int = 1
    last_t_s: float | None = None

    def __post_init__(self) -> None:
        k = np.asarray(self.ids).shape
        if len(k) != 1 or np.asarray(self.ids).dtype != np.int64:
            raise InvalidInput("tracker_state.ids", f"expected int64 (K,), got "
                                                    f"{np.asarray(self.ids).dtype} {k}")
        n = k[0]
        expect: dict[str, tuple[tuple[int, ...], type]] = {
            "x": ((n, 8), np.float64), "P": ((n, 8, 8), np.float64),
            "status": ((n,), np.uint8), "activated": ((n,), np.bool_),
            "start_frame": ((n,), np.int64), "end_frame": ((n,), np.int64),
            "tracklet_len": ((n,), np.int64), "score": ((n,), np.float64)}
        for name, (shape, dtype) in expect.items():
            arr = np.asarray(getattr(self, name))
            if arr.shape != shape or arr.dtype != dtype:
                raise InvalidInput(f"tracker_state.{name}",
                                   f"expected {np.dtype(dtype)} {shape}, got {arr.dtype} "
                                   f"{arr.shape}")
        if len(np.unique(self.ids)) != n or (n and int(self.ids.min()) < 1):
            raise InvalidInput("tracker_state.ids", "ids must be unique and >= 1")
        if n and int(self.ids.max()) >= self.next_id:
            raise InvalidInput("tracker_state.next_id", f"must exceed every id, got "
                                                        f"{self.next_id}")
        if not np.isin(self.status, (TRACKED, LOST)).all():
            raise InvalidInput("tracker_state.status", f"must be {TRACKED} or {LOST}")
        if not (np.isfinite(self.x).all() and np.isfinite(self.P).all()):
            raise InvalidInput("tracker_state.x", "Kalman state must be finite")
        if self.frame < 0:
            raise InvalidInput("tracker_state.frame", f"must be >= 0, got {self.frame}")

    @classmethod
    def trusted(cls, **fields: object) -> TrackerState:
        """Build without the checks of ``__post_init__`` (for :func:`update`, whose
        output is valid by construction; the checks cost more than a frame's tracking)."""
        obj = object.__new__(cls)
        obj.__dict__.update(fields)  # what the frozen dataclass's __init__ sets, unchecked
        return obj

    @classmethod
    def empty(cls) -> TrackerState:
        """The state before the first frame: no tracks, ids start at 1."""
        f8, i8 = np.empty(0), np.empty(0, np.int64)
        return cls(i8, np.empty((0, 8)), np.empty((0, 8, 8)), np.empty(0, np.uint8),
                   np.empty(0, np.bool_), i8, i8.copy(), i8.copy(), f8)

    def __len__(self) -> int:
        return len(self.ids)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TrackerState):
            return NotImplemented
        arrays = ("ids", "x", "P", "status", "activated", "start_frame", "end_frame",
                  "tracklet_len", "score")
        return (all(np.array_equal(getattr(self, a), getattr(other, a)) for a in arrays)
                and (self.frame, self.next_id, self.last_t_s)
                == (other.frame, other.next_id, other.last_t_s))

    __hash__ = None  # type: ignore[assignment]

    def boxes(self) -> FloatArray:
        """(K, 4) xyxy boxes (px) of the tracks' Kalman means."""
        return xyah_to_xyxy(self.x[:, :4])

    @property
    def reported(self) -> BoolArray:
        """(K,) which tracks are output: tracked and activated."""
        out: BoolArray = (self.status == TRACKED) & self.activated
        return out

    def to_bytes(self) -> bytes:
        """Compact binary encoding (32 + 394 K bytes), see the module doc."""
        head = _HEADER.pack(_FORMAT, len(self.ids), self.frame, self.next_id,
                            math.nan if self.last_t_s is None else self.last_t_s)
        ints = np.concatenate([self.ids, self.start_frame, self.end_frame, self.tracklet_len])
        return b"".join([
            head, ints.astype("<i8").tobytes(), self.score.astype("<f8").tobytes(),
            self.x.astype("<f8").tobytes(),
            self.P[:, _TRIU[0], _TRIU[1]].astype("<f8").tobytes(),
            self.status.astype(np.uint8).tobytes(),
            self.activated.astype(np.uint8).tobytes()])

    @staticmethod
    def check_bytes(data: bytes) -> None:
        """Check the framing of :meth:`to_bytes` output (format version, length)
        without decoding the arrays; :meth:`from_bytes` starts with this.

        Raises:
            InvalidInput: truncated data or unknown format version.
        """
        if len(data) < _HEADER.size:
            raise InvalidInput("tracker_state", f"{len(data)} bytes is shorter than the "
                                                f"{_HEADER.size}-byte header")
        fmt, k = _HEADER.unpack_from(data)[:2]
        if fmt != _FORMAT or len(data) != _HEADER.size + _PER_TRACK * k:
            raise InvalidInput("tracker_state", f"format {fmt} with {len(data)} bytes is not "
                                                f"a version-{_FORMAT} state of {k} tracks")

    @classmethod
    def from_bytes(cls, data: bytes) -> TrackerState:
        """Inverse of :meth:`to_bytes`.

        Raises:
            InvalidInput: truncated data, unknown format version or an invalid state.
        """
        cls.check_bytes(data)
        _, k, frame, next_id, last_t = _HEADER.unpack_from(data)
        off = _HEADER.size

        def take(dtype: str, count: int) -> npt.NDArray[np.generic]:
            nonlocal off
            arr = np.frombuffer(data, dtype=dtype, count=count, offset=off)
            off += arr.nbytes
            return arr

        ints = take("<i8", 4 * k).astype(np.int64).reshape(4, k)
        score = take("<f8", k).astype(np.float64)
        x = take("<f8", 8 * k).astype(np.float64).reshape(k, 8)
        triu = take("<f8", 36 * k).astype(np.float64).reshape(k, 36)
        P = np.zeros((k, 8, 8))
        P[:, _TRIU[0], _TRIU[1]] = triu
        P[:, _TRIU[1], _TRIU[0]] = triu
        status = take("u1", k).astype(np.uint8)
        activated = take("u1", k).astype(np.bool_)
        return cls(ints[0].copy(), x, P, status, activated, ints[1].copy(), ints[2].copy(),
                   ints[3].copy(), score, frame, next_id,
                   None if math.isnan(last_t) else last_t)
