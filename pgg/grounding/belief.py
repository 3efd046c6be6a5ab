"""Association state of one track (:class:`TrackBelief`) and of many (:class:`BeliefBatch`).

A belief is a normalized log-posterior over at most ``top_k`` candidate OSM keys
plus, when the config has one, the "not in the map" hypothesis:
``logsumexp(log_belief ∪ {null_log_belief}) == 0``. ``floor`` is, on the same
scale, the log-belief a candidate never seen in range would have now (its prior
plus ``log L(radius)`` for every update so far); a candidate entering later starts
there. Every value is finite (clipped at :data:`LOG_MIN`).

Wire format (``to_bytes``): little-endian header ``<BBxxIqddd`` = format version,
K, pad, n_updates, version, last_t_s (NaN: never), null (NaN: no null hypothesis),
floor; then K int64 keys and K float64 log-beliefs: 40 + 16 K bytes.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput
from pgg.grounding.config import AssociationConfig

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

#: Log-beliefs are clipped here (a posterior of e^-1e4 is zero for every purpose)
#: so that no sequence of updates can drift to -inf.
LOG_MIN = -1.0e4
_FORMAT = 1
_HEADER = struct.Struct("<BBxxIqddd")


@dataclass(frozen=True, eq=False)
class TrackBelief:
    """Association state of one track (state in, state out; see module doc).

    Attributes:
        keys: int64 (K,) candidate OSM keys, unique, K <= top_k, best first.
        log_belief: float64 (K,) normalized log-posterior of each key.
        null_log_belief: normalized log-posterior of "not in the map"; None when
            the config has no null hypothesis.
        floor: log-belief (same scale) of a candidate never seen in range.
        n_updates: observations folded in so far.
        last_t_s: time (s) of the latest observation, None before the first.
        version: bumped by one on every update that touched this track.
    """

    keys: IntArray
    log_belief: FloatArray
    null_log_belief: float | None
    floor: float
    n_updates: int = 0
    last_t_s: float | None = None
    version: int = 0

    def __post_init__(self) -> None:
        keys = np.asarray(self.keys)
        logb = np.asarray(self.log_belief)
        if keys.ndim != 1 or keys.dtype != np.int64:
            raise InvalidInput("belief.keys", f"expected int64 (K,), got {keys.dtype} "
                                              f"{keys.shape}")
        if logb.shape != keys.shape or logb.dtype != np.float64:
            raise InvalidInput("belief.log_belief", f"expected float64 {keys.shape}, got "
                                                    f"{logb.dtype} {logb.shape}")
        if len(set(keys.tolist())) != len(keys):  # K <= top_k: a set beats np.unique
            raise InvalidInput("belief.keys", "keys must be unique")
        scalars = [self.floor] + ([] if self.null_log_belief is None else [self.null_log_belief])
        # K <= top_k values: Python's isfinite over a list beats a numpy ufunc call
        if not all(map(math.isfinite, logb.tolist() + scalars)):
            raise InvalidInput("belief", "log-beliefs must be finite")
        if self.n_updates < 0 or self.version < 0:
            raise InvalidInput("belief", "n_updates and version must be >= 0")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TrackBelief):
            return NotImplemented
        return (np.array_equal(self.keys, other.keys)
                and np.array_equal(self.log_belief, other.log_belief)
                and (self.null_log_belief, self.floor, self.n_updates, self.last_t_s,
                     self.version) == (other.null_log_belief, other.floor, other.n_updates,
                                       other.last_t_s, other.version))

    __hash__ = None  # type: ignore[assignment]

    @classmethod
    def new(cls, config: AssociationConfig) -> TrackBelief:
        """The prior of a track with no update yet: all mass on null (if any)."""
        if config.null_hypothesis:
            return cls(np.empty(0, np.int64), np.empty(0), 0.0, -math.log(config.null_prior))
        return cls(np.empty(0, np.int64), np.empty(0), None, 0.0)

    def probabilities(self) -> FloatArray:
        """Posterior probability of each key, float64 (K,)."""
        return np.exp(self.log_belief)

    @property
    def null_probability(self) -> float:
        """Posterior probability of "not in the map" (0 without a null hypothesis)."""
        return 0.0 if self.null_log_belief is None else math.exp(self.null_log_belief)

    def to_bytes(self) -> bytes:
        """Compact binary encoding (40 + 16 K bytes), see the module doc."""
        head = _HEADER.pack(
            _FORMAT, len(self.keys), self.n_updates, self.version,
            math.nan if self.last_t_s is None else self.last_t_s,
            math.nan if self.null_log_belief is None else self.null_log_belief, self.floor)
        return (head + self.keys.astype("<i8").tobytes()
                + self.log_belief.astype("<f8").tobytes())

    @staticmethod
    def check_bytes(data: bytes) -> None:
        """Check the framing of :meth:`to_bytes` output (format version, length)
        without decoding the arrays; :meth:`from_bytes` starts with this.

        Raises:
            InvalidInput: truncated data or unknown format version.
        """
        if len(data) < _HEADER.size:
            raise InvalidInput("belief", f"{len(data)} bytes is shorter than the header")
        fmt, k = data[0], data[1]
        if fmt != _FORMAT or len(data) != _HEADER.size + 16 * k:
            raise InvalidInput("belief", f"format {fmt} with {len(data)} bytes is not a "
                                         f"version-{_FORMAT} belief of {k} keys")

    @classmethod
    def from_bytes(cls, data: bytes) -> TrackBelief:
        """Inverse of :meth:`to_bytes`.

        Raises:
            InvalidInput: truncated data or unknown format version.
        """
        cls.check_bytes(data)
        _, k, n_updates, version, last_t, null, floor = _HEADER.unpack_from(data)
        # one copy each into native, writable arrays
        body = np.array(np.frombuffer(data, dtype="<i8", count=k, offset=_HEADER.size),
                        np.int64)
        logb = np.array(np.frombuffer(data, dtype="<f8", count=k, offset=_HEADER.size + 8 * k),
                        np.float64)
        return cls(body, logb,
                   None if math.isnan(null) else null, floor, n_updates,
                   None if math.isnan(last_t) else last_t, version)

    def to_dict(self) -> dict[str, object]:
        """JSON-safe dict (keys as ints, log-beliefs as floats)."""
        return {"keys": [int(k) for k in self.keys],
                "log_belief": [float(v) for v in self.log_belief],
                "null_log_belief": self.null_log_belief, "floor": self.floor,
                "n_updates": self.n_updates, "last_t_s": self.last_t_s,
                "version": self.version}

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> TrackBelief:
        """Inverse of :meth:`to_dict`.

        Raises:
            InvalidInput: a field is missing or has the wrong type.
        """
        try:
            null = data["null_log_belief"]
            last_t = data["last_t_s"]
            return cls(np.asarray(data["keys"], dtype=np.int64).reshape(-1),
                       np.asarray(data["log_belief"], dtype=np.float64).reshape(-1),
                       None if null is None else float(null),  # type: ignore[arg-type]
                       float(data["floor"]),  # type: ignore[arg-type]
                       int(data["n_updates"]),  # type: ignore[call-overload]
                       None if last_t is None else float(last_t),  # type: ignore[arg-type]
                       int(data["version"]))  # type: ignore[call-overload]
        except (KeyError, TypeError, ValueError) as exc:
            raise InvalidInput("belief", f"not a belief dict: {exc}") from exc


@dataclass(frozen=True)
class BeliefBatch:
    """T track beliefs packed as flat arrays (what the vectorized update works on).

    Attributes:
        offsets: int64 (T+1,); track t owns entries ``offsets[t]:offsets[t+1]``.
        keys: int64 (S,) candidate keys, best first within each track.
        log_belief: float64 (S,) normalized log-posteriors.
        null_log_belief: float64 (T,) (zeros and unused when ``has_null`` is False).
        floor: float64 (T,).
        n_updates: int64 (T,).
        last_t_s: float64 (T,), NaN where a track has no update yet.
        version: int64 (T,).
        has_null: whether the beliefs carry a null hypothesis.
    """

    offsets: IntArray
    keys: IntArray
    log_belief: FloatArray
    null_log_belief: FloatArray
    floor: FloatArray
    n_updates: IntArray
    last_t_s: FloatArray
    version: IntArray
    has_null: bool

    @property
    def n_tracks(self) -> int:
        """Number of tracks T."""
        return len(self.offsets) - 1

    @classmethod
    def pack(cls, beliefs: Sequence[TrackBelief], config: AssociationConfig) -> BeliefBatch:
        """Pack ``beliefs`` (one per track) for :func:`update_batch`.

        Raises:
            InvalidInput: a belief's null hypothesis does not match ``config``.
        """
        for i, b in enumerate(beliefs):
            if (b.null_log_belief is not None) != config.null_hypothesis:
                raise InvalidInput(f"beliefs[{i}]", "null hypothesis presence does not match "
                                                    f"config.null_hypothesis={config.null_hypothesis}")
        sizes = np.array([len(b.keys) for b in beliefs], dtype=np.int64)
        offsets = np.zeros(len(beliefs) + 1, dtype=np.int64)
        np.cumsum(sizes, out=offsets[1:])
        return cls(
            offsets=offsets,
            keys=(np.concatenate([b.keys for b in beliefs]).astype(np.int64) if beliefs
                  else np.empty(0, np.int64)),
            log_belief=(np.concatenate([b.log_belief for b in beliefs]).astype(np.float64)
                        if beliefs else np.empty(0)),
            null_log_belief=np.array([b.null_log_belief or 0.0 for b in beliefs], np.float64),
            floor=np.array([b.floor for b in beliefs], np.float64),
            n_updates=np.array([b.n_updates for b in beliefs], np.int64),
            last_t_s=np.array([math.nan if b.last_t_s is None else b.last_t_s
                               for b in beliefs], np.float64),
            version=np.array([b.version for b in beliefs], np.int64),
            has_null=config.null_hypothesis,
        )

    def unpack(self) -> list[TrackBelief]:
        """One :class:`TrackBelief` per track."""
        out = []
        for t in range(self.n_tracks):
            lo, hi = int(self.offsets[t]), int(self.offsets[t + 1])
            last = float(self.last_t_s[t])
            out.append(TrackBelief(
                self.keys[lo:hi].copy(), self.log_belief[lo:hi].copy(),
                float(self.null_log_belief[t]) if self.has_null else None,
                float(self.floor[t]), int(self.n_updates[t]),
                None if math.isnan(last) else last, int(self.version[t])))
        return out
