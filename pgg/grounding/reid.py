"""Re-ID gallery: stable person pseudonyms across track ids within one recording.

A tracker gives a person a new track id whenever it loses them (occlusion, a
turn out of view). The gallery keeps one *identity* per person seen, with a
running mean appearance embedding, and binds each track to one identity, so
``Person_03`` who leaves and comes back is still ``Person_03``. State in,
state out: :func:`assign` takes a :class:`Gallery` and returns a new one; the
state store keeps it per recording as :meth:`Gallery.to_bytes`.

Rules of :func:`assign` (track ``T``, embedding ``e`` or None, time ``t``):

1. ``T`` already bound: keep its pseudonym; the identity's mean becomes
   ``normalize(momentum * mean + (1 - momentum) * e)`` (``e`` when the identity
   had no embedding, or one of another length: a different model), its
   ``last_t_s`` ``max(last_t_s, t)`` and its ``last_track`` ``T``.
2. ``T`` new, with ``e``: among identities whose mean has ``e``'s length and
   that were *not* seen by another track at or after ``t - min_gap_s`` (one
   person cannot be two tracks at once), take the best cosine; if it is
   ``>= threshold``, bind ``T`` to it (and update it as in 1).
3. Otherwise (no match, or no ``e``): a new identity ``Person_{next:02d}``.

Pseudonyms are numbered in order of first appearance. An all-zero embedding
carries no appearance and is treated as None.

Wire format (``to_bytes``), little-endian, deterministic (tracks sorted by
name), strings UTF-8 with a ``u16`` byte length in front::

    header  <4sHHIII   magic b"PGRG", format 1, 0 (reserved), next_index,
                       n_identities I, n_tracks K
    I x     str pseudonym, <IddI n_updates, first_t_s, last_t_s, dim D,
            str last_track, D x <f4 mean embedding (unit norm, or D = 0)
    K x     str track, <I index of its identity (in the order above)
    trailer <I         CRC-32 (zlib) of every byte before it

Any truncation, trailing byte, bad magic / format / CRC, bad UTF-8 or
out-of-range index raises :class:`~pgg.errors.InvalidInput`.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput

_MAGIC = b"PGRG"
_FORMAT = 1
_HEADER = struct.Struct("<4sHHIII")
_IDENTITY = struct.Struct("<IddI")
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_MAX_DIM = 4096  # the wire schema allows 2048; anything far beyond is corruption


@dataclass(frozen=True)
class ReidConfig:
    """Parameters of :func:`assign`.

    Attributes:
        threshold: cosine a new track's embedding needs with an identity's mean
            to take it over, in [-1, 1]. Higher splits one person into several
            pseudonyms; lower merges look-alikes (colour histograms of people in
            dark clothes reach 0.7-0.8 across persons).
        min_gap_s: an identity seen by another track less than this long before
            (s, >= 0) is not available: 0 only forbids one identity for two
            tracks in the same frame; a few frames' worth also covers
            detection gaps.
        momentum: weight (in [0, 1)) of the old mean when an embedding is folded
            in; higher is stabler, lower follows changing appearance (lighting,
            pose) faster.
    """

    threshold: float = 0.75
    min_gap_s: float = 0.0
    momentum: float = 0.9

    def __post_init__(self) -> None:
        if not (math.isfinite(self.threshold) and -1.0 <= self.threshold <= 1.0):
            raise InvalidInput("threshold", f"must be a cosine in [-1, 1], got {self.threshold}")
        if not (math.isfinite(self.min_gap_s) and self.min_gap_s >= 0.0):
            raise InvalidInput("min_gap_s", f"must be >= 0 s, got {self.min_gap_s}")
        if not (math.isfinite(self.momentum) and 0.0 <= self.momentum < 1.0):
            raise InvalidInput("momentum", f"must be in [0, 1), got {self.momentum}")


@dataclass(frozen=True)
class Identity:
    """One person of the recording.

    Attributes:
        pseudonym: ``Person_NN``.
        embedding: unit-norm mean embedding as float32 values, or () when none
            was ever given.
        n_updates: observations folded in (with or without an embedding).
        first_t_s, last_t_s: first and latest time seen, seconds.
        last_track: the track that saw it last.
    """

    pseudonym: str
    embedding: tuple[float, ...]
    n_updates: int
    first_t_s: float
    last_t_s: float
    last_track: str


@dataclass(frozen=True)
class Gallery:
    """Identities of one recording and the track -> pseudonym bindings.

    Attributes:
        identities: in order of first appearance (``Person_01`` first).
        tracks: track name -> pseudonym of its identity.
        next_index: number of the next new pseudonym.
    """

    identities: tuple[Identity, ...] = ()
    tracks: Mapping[str, str] = field(default_factory=dict)
    next_index: int = 1

    @classmethod
    def empty(cls) -> Gallery:
        """A gallery with no identity yet."""
        return cls()

    def identity(self, pseudonym: str) -> Identity:
        """The identity named ``pseudonym``.

        Raises:
            InvalidInput: no such identity.
        """
        for ident in self.identities:
            if ident.pseudonym == pseudonym:
                return ident
        raise InvalidInput("pseudonym", f"no identity {pseudonym!r} in the gallery")

    def forget(self, horizon_s: float) -> Gallery:
        """This gallery with the embeddings of identities unseen since before
        ``horizon_s`` dropped: they are no longer matched (rule 2 needs one)."""
        if not any(i.embedding and i.last_t_s < horizon_s for i in self.identities):
            return self
        return replace(self, identities=tuple(
            replace(i, embedding=()) if i.embedding and i.last_t_s < horizon_s else i
            for i in self.identities))

    def retire(self, horizon_s: float) -> Gallery:
        """This gallery without the identities that no new track can take over: no
        embedding and unseen since before ``horizon_s``. Their tracks' bindings go
        with them (``next_index`` stays), so the gallery holds the persons of the
        last ``reid_memory_s`` rather than of the whole recording. A retired
        person's track that comes back is bound again from its person record
        (:meth:`restore`)."""
        gone = {i.pseudonym for i in self.identities
                if not i.embedding and i.last_t_s < horizon_s}
        if not gone:
            return self
        return Gallery(tuple(i for i in self.identities if i.pseudonym not in gone),
                       {t: p for t, p in self.tracks.items() if p not in gone}, self.next_index)

    def restore(self, track: str, pseudonym: str, last_t_s: float) -> Gallery:
        """``track`` bound to ``pseudonym`` again, its identity (without an embedding,
        last seen at ``last_t_s``) added back where :meth:`retire` removed it.

        Raises:
            InvalidInput: ``track`` is bound already.
        """
        if track in self.tracks:
            raise InvalidInput("track", f"{track!r} is bound already")
        identities = self.identities
        if not any(i.pseudonym == pseudonym for i in identities):
            identities = (*identities, Identity(pseudonym, (), 0, last_t_s, last_t_s, track))
        return Gallery(identities, {**self.tracks, track: pseudonym}, self.next_index)

    def to_bytes(self) -> bytes:
        """Deterministic binary encoding (see the module doc)."""
        index = {ident.pseudonym: i for i, ident in enumerate(self.identities)}
        parts = [_HEADER.pack(_MAGIC, _FORMAT, 0, self.next_index, len(self.identities),
                              len(self.tracks))]
        for ident in self.identities:
            parts += [_pack_str(ident.pseudonym),
                      _IDENTITY.pack(ident.n_updates, ident.first_t_s, ident.last_t_s,
                                     len(ident.embedding)),
                      _pack_str(ident.last_track),
                      np.asarray(ident.embedding, dtype="<f4").tobytes()]
        for track in sorted(self.tracks):
            parts += [_pack_str(track), _U32.pack(index[self.tracks[track]])]
        body = b"".join(parts)
        return body + _U32.pack(zlib.crc32(body))

    @staticmethod
    def check_bytes(data: bytes, field: str = "gallery") -> None:
        """Check the framing of :meth:`to_bytes` output (length, CRC-32, magic, format)
        without decoding the identities; :meth:`from_bytes` does this first.

        Raises:
            InvalidInput: naming ``field``, for truncated or corrupt bytes.
        """
        try:
            _frame(bytes(data))
        except (struct.error, ValueError) as exc:
            raise InvalidInput(field, f"corrupt re-ID gallery: {exc}") from exc

    @classmethod
    def from_bytes(cls, data: bytes, field: str = "gallery") -> Gallery:
        """Inverse of :meth:`to_bytes`.

        Raises:
            InvalidInput: naming ``field``, for corrupt or truncated bytes.
        """
        try:
            return _decode(bytes(data))
        except (struct.error, UnicodeDecodeError, ValueError, IndexError) as exc:
            raise InvalidInput(field, f"corrupt re-ID gallery: {exc}") from exc


def _pack_str(text: str) -> bytes:
    raw = text.encode("utf-8")
    if len(raw) > 0xFFFF:
        raise InvalidInput("track", f"names are limited to 65535 UTF-8 bytes, got {len(raw)}")
    return _U16.pack(len(raw)) + raw


class _Reader:
    def __init__(self, data: bytes) -> None:
        self.data = data
        self.pos = 0

    def take(self, n: int) -> bytes:
        if self.pos + n > len(self.data):
            raise ValueError(f"truncated at byte {self.pos} (needs {n} more)")
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def text(self) -> str:
        (n,) = _U16.unpack(self.take(2))
        return self.take(n).decode("utf-8")


def _frame(data: bytes) -> bytes:
    """The body of an encoded gallery whose length, checksum, magic and format hold."""
    if len(data) < _HEADER.size + _U32.size:
        raise ValueError(f"{len(data)} bytes is shorter than header and checksum")
    (crc,) = _U32.unpack_from(data, len(data) - _U32.size)
    body = data[:-_U32.size]
    if zlib.crc32(body) != crc:
        raise ValueError("checksum mismatch")
    magic, fmt = _HEADER.unpack_from(body)[:2]
    if magic != _MAGIC or fmt != _FORMAT:
        raise ValueError(f"magic {magic!r} format {fmt} is not a format-{_FORMAT} gallery")
    return body


def _decode(data: bytes) -> Gallery:
    rd = _Reader(_frame(data))
    body = rd.data
    _magic, _fmt, _reserved, next_index, n_ident, n_tracks = _HEADER.unpack(
        rd.take(_HEADER.size))
    identities = []
    for _ in range(n_ident):
        pseudonym = rd.text()
        n_updates, first_t, last_t, dim = _IDENTITY.unpack(rd.take(_IDENTITY.size))
        if dim > _MAX_DIM:
            raise ValueError(f"embedding length {dim} exceeds {_MAX_DIM}")
        last_track = rd.text()
        emb = np.frombuffer(rd.take(4 * dim), dtype="<f4")
        if not (np.isfinite(emb).all() and math.isfinite(first_t) and math.isfinite(last_t)):
            raise ValueError(f"non-finite value in identity {pseudonym!r}")
        identities.append(Identity(pseudonym, tuple(float(v) for v in emb), n_updates,
                                   first_t, last_t, last_track))
    if len({i.pseudonym for i in identities}) != len(identities):
        raise ValueError("duplicate pseudonyms")
    tracks: dict[str, str] = {}
    for _ in range(n_tracks):
        name = rd.text()
        (k,) = _U32.unpack(rd.take(4))
        tracks[name] = identities[k].pseudonym
    if rd.pos != len(body):
        raise ValueError(f"{len(body) - rd.pos} trailing bytes")
    if len(tracks) != n_tracks:
        raise ValueError("duplicate track names")
    return Gallery(tuple(identities), tracks, next_index)


def _unit(embedding: npt.ArrayLike | None, field: str) -> npt.NDArray[np.float64] | None:
    """A finite 1-D embedding as a unit float64 vector; None for None or all zeros."""
    if embedding is None:
        return None
    try:
        vec = np.asarray(embedding, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(field, "must be a numeric vector") from exc
    if vec.ndim != 1 or vec.size == 0:
        raise InvalidInput(field, f"expected a non-empty 1-D vector, got shape {vec.shape}")
    if not np.all(np.isfinite(vec)):
        raise InvalidInput(field, "must be finite, got NaN or inf")
    norm = float(np.linalg.norm(vec))
    return None if norm == 0.0 else vec / norm


def _as_f32_tuple(vec: npt.NDArray[np.float64]) -> tuple[float, ...]:
    return tuple(float(v) for v in vec.astype(np.float32))


def _fold(ident: Identity, track: str, vec: npt.NDArray[np.float64] | None, t_s: float,
          momentum: float) -> Identity:
    emb = ident.embedding
    if vec is not None:
        if len(emb) == vec.size:
            mixed = momentum * np.asarray(emb) + (1.0 - momentum) * vec
            norm = float(np.linalg.norm(mixed))
            emb = _as_f32_tuple(mixed / norm) if norm > 0.0 else _as_f32_tuple(vec)
        else:
            emb = _as_f32_tuple(vec)
    return Identity(ident.pseudonym, emb, ident.n_updates + 1, min(ident.first_t_s, t_s),
                    max(ident.last_t_s, t_s), track)


class _Book:
    """A gallery being updated in place, one observation at a time (the rules of
    :func:`assign`); :meth:`gallery` freezes it again."""

    def __init__(self, gallery: Gallery) -> None:
        self.identities = list(gallery.identities)
        self.tracks = dict(gallery.tracks)
        self.index = {ident.pseudonym: k for k, ident in enumerate(self.identities)}
        self.next_index = gallery.next_index

    def assign(self, track: str, embedding: npt.ArrayLike | None, t_s: float,
               cfg: ReidConfig) -> str:
        if not isinstance(track, str) or not track:
            raise InvalidInput("track", "must be a non-empty string")
        if not math.isfinite(t_s):
            raise InvalidInput("t_s", "must be finite")
        t_s = float(t_s)
        vec = _unit(embedding, "embedding")
        bound = self.tracks.get(track)
        if bound is not None:
            chosen = self.index[bound]
        else:
            chosen = -1 if vec is None else _best_match(self.identities, track, vec, t_s, cfg)
        if chosen < 0:
            pseudonym = f"Person_{self.next_index:02d}"
            self.index[pseudonym] = len(self.identities)
            self.identities.append(Identity(pseudonym, () if vec is None
                                            else _as_f32_tuple(vec), 1, t_s, t_s, track))
            self.next_index += 1
        else:
            ident = _fold(self.identities[chosen], track, vec, t_s, cfg.momentum)
            self.identities[chosen] = ident
            pseudonym = ident.pseudonym
        self.tracks[track] = pseudonym
        return pseudonym

    def gallery(self) -> Gallery:
        return Gallery(tuple(self.identities), self.tracks, self.next_index)


def assign(gallery: Gallery, track: str, embedding: npt.ArrayLike | None, t_s: float,
           cfg: ReidConfig | None = None) -> tuple[str, Gallery]:
    """Pseudonym of one track observation, and the updated gallery (rules in the module doc).

    Args:
        gallery: the recording's gallery so far.
        track: track name (non-empty), e.g. ``person:7``.
        embedding: appearance embedding (D,), any scale (it is normalized), or None.
        t_s: observation time, seconds.
        cfg: matching parameters.

    Returns:
        ``(pseudonym, gallery')``; ``gallery`` itself is not changed.

    Raises:
        InvalidInput: an empty track name, a non-finite time or embedding.
    """
    book = _Book(gallery)
    pseudonym = book.assign(track, embedding, t_s, cfg or ReidConfig())
    return pseudonym, book.gallery()


def _best_match(identities: Sequence[Identity], track: str, vec: npt.NDArray[np.float64],
                t_s: float, cfg: ReidConfig) -> int:
    """Index of the best available identity with cosine >= threshold, else -1."""
    rows = [i for i, ident in enumerate(identities)
            if len(ident.embedding) == vec.size
            and not (ident.last_track != track and ident.last_t_s >= t_s - cfg.min_gap_s)]
    if not rows:
        return -1
    means = np.array([identities[i].embedding for i in rows], dtype=np.float64)
    cosine = means @ vec
    best = int(np.argmax(cosine))  # ties: the earliest identity
    return rows[best] if cosine[best] >= cfg.threshold else -1


def assign_many(gallery: Gallery,
                rows: Sequence[tuple[str, npt.ArrayLike | None, float]],
                cfg: ReidConfig | None = None) -> tuple[list[str], Gallery]:
    """:func:`assign` over many observations, in time order.

    Rows are processed by ``t_s`` (stable); among rows of one time, those of
    tracks already bound (by earlier times, in this call or before) go first,
    so that a track continuing in this frame claims its identity before a new
    track of the same frame could.

    Args:
        gallery: the recording's gallery so far.
        rows: ``(track, embedding | None, t_s)`` observations, any order.
        cfg: matching parameters.

    Returns:
        ``(pseudonyms, gallery')``, the pseudonyms in the order of ``rows``.
    """
    cfg = cfg or ReidConfig()
    for i, row in enumerate(rows):
        if not math.isfinite(row[2]):
            raise InvalidInput(f"rows[{i}].t_s", "must be finite")
    order = sorted(range(len(rows)), key=lambda i: float(rows[i][2]))
    out = [""] * len(rows)
    book = _Book(gallery)
    start = 0
    while start < len(order):
        stop = start
        while stop < len(order) and rows[order[stop]][2] == rows[order[start]][2]:
            stop += 1
        group = order[start:stop]
        # Bound tracks first, judged at the start of this time step.
        bound = set(book.tracks)
        group.sort(key=lambda i: rows[i][0] not in bound)
        for i in group:
            track, emb, t_s = rows[i]
            out[i] = book.assign(track, emb, t_s, cfg)
        start = stop
    return out, book.gallery()
