"""RecordingState <-> named byte records, the unit a state store keeps and versions.

One record per track plus the recording's counters; encoding is deterministic, so
two states are equal exactly when their records are byte-equal.

======================  ===================================================================
record name             bytes
======================  ===================================================================
``"<label>:<track>"``   :meth:`TrackBelief.to_bytes` (building and path tracks)
``"person:<track>"``    person header ``<BBHI`` (format 3, flags, pseudonym bytes P, T kept
                        observations), :meth:`KalmanState.to_bytes` (128 B; it keeps the
                        upper triangle of the covariance, so when the filter's covariance is
                        not bit-exactly symmetric, flag bit 1, its strict lower triangle
                        follows as 6 float64), the folded history ``<III26d`` (220 B:
                        observations folded (0: nothing folded, then all zeros), samples
                        counted, residual-quartile weight, speed and sigma sums km/h,
                        ``counted_until_t_s``, the first observation's ``t_s``, ``z_enu``
                        (2) and ``r_enu`` (4, row-major), residual-quartile sum m, the
                        prior: ``t_s``, ``x`` (4) and the upper triangle of ``P`` (10),
                        all zeros while no sample is counted;
                        :class:`pgg.grounding.fold.Folded`), the ENU frame the track is
                        in ``<4d`` (32 B: its origin's ``lat_deg``, ``lon_deg``, ``alt_m``,
                        all NaN where not known, :attr:`PersonTrack.frame_origin`; then
                        :attr:`PersonTrack.up_m`), the pseudonym
                        (UTF-8), then little-endian float64 arrays of the kept history:
                        ``t_s`` (T,), ``z_enu`` (T, 2) m, and ``r_enu`` (T, 2, 2) m^2 stored
                        as its upper triangle (T, 3) when every matrix is bit-exactly
                        symmetric (flag bit 0), else whole (T, 4): 8 + 128 (+ 48) + 220 +
                        32 + P + 48 T bytes. T is at most ``GroundingConfig.person_history_max``
                        (64: under 4 KB). Formats 2 and 1 (still read, as a track of no
                        known frame; format 1 also with nothing folded) are the same
                        without the origin, and format 1 without the 220 folded bytes.
``"_meta"``             ``<B3xqqd``: format 2, ``n_persons``, ``windows_applied``,
                        ``t_last_s`` (NaN: none) (28 B); format 1 (still read, as no
                        ``t_last_s``) is the first 20 B
``"_tracker:<label>"``  :meth:`pgg.tracking.TrackerState.to_bytes` (ByteTrack per label)
``"_gallery"``          :meth:`pgg.grounding.reid.Gallery.to_bytes` (re-ID identities)
======================  ===================================================================
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping

import numpy as np

from pgg.errors import InvalidInput, PggError
from pgg.grounding.belief import TrackBelief
from pgg.grounding.fold import Folded
from pgg.grounding.kalman import KalmanState
from pgg.grounding.persons import PersonTrack
from pgg.grounding.reid import Gallery
from pgg.grounding.window import GALLERY, TRACKER_PREFIX, RecordingState
from pgg.tracking import TrackerState

META = "_meta"
"""Record name of the recording's counters (no track name starts with ``_``)."""
PERSON_PREFIX = "person:"
class CorruptRecord(PggError):
    """A state record that does not decode (or is not framed as :func:`encode_state`
    frames it): corrupt store data in a gateway, a caller's bad input in a grounding
    service (which reports it as :class:`~pgg.errors.InvalidInput` at
    ``records.<name>``).

    Attributes:
        name: the record's name; reason: what is wrong with it.
    """

    def __init__(self, name: str, reason: str) -> None:
        super().__init__(f"state record {name!r} does not decode: {reason}")
        self.name = name
        self.reason = reason


_META_FORMAT = 2
_PERSON_FORMAT = 3
_META = struct.Struct("<B3xqqd")
_META_V1 = struct.Struct("<B3xqq")
_PERSON = struct.Struct("<BBHI")
#: observations folded, samples counted, residual quartile weight, speed sum, sigma
#: sum, counted_until_t_s, first t_s, first z_enu (2), first r_enu (4), quartile sum,
#: prior t_s, prior x (4), prior P's upper triangle (10)
_FOLDED = struct.Struct("<III26d")
#: the frame: its origin's lat_deg, lon_deg, alt_m (all NaN: not known), then up_m
_ORIGIN = struct.Struct("<4d")
#: Bytes of the prior at the end of the folded block.
_PRIOR_BYTES = 15 * 8
_KALMAN_BYTES = 128
_SYMMETRIC = 1  # r_enu stored as upper triangles
_P_LOWER = 2  # the Kalman covariance's lower triangle follows the Kalman state
_TRIL = np.tril_indices(4, -1)


def encode_person(track: PersonTrack) -> bytes:
    """One person record (see the module doc).

    Raises:
        ValueError: history lists of different lengths, or a pseudonym over 65535 bytes.
    """
    n = len(track.t_s)
    if len(track.z_enu) != n or len(track.r_enu) != n:
        raise ValueError(f"person history lengths differ: t_s {n}, z_enu {len(track.z_enu)}, "
                         f"r_enu {len(track.r_enu)}")
    name = track.pseudonym.encode()
    t = np.asarray(track.t_s, "<f8").reshape(n)
    z = np.asarray(track.z_enu, "<f8").reshape(n, 2)
    r = np.asarray(track.r_enu, "<f8").reshape(n, 2, 2)
    symmetric = r[:, 0, 1].tobytes() == r[:, 1, 0].tobytes()  # bit-exact, -0.0 included
    r_body = (np.stack([r[:, 0, 0], r[:, 0, 1], r[:, 1, 1]], axis=1) if symmetric
              else r.reshape(n, 4))
    P = np.asarray(track.state.P, "<f8")
    # A Kalman update leaves P symmetric only to rounding; keep it exactly.
    p_lower = b"" if P[_TRIL].tobytes() == P.T[_TRIL].tobytes() else P[_TRIL].tobytes()
    flags = (_SYMMETRIC if symmetric else 0) | (_P_LOWER if p_lower else 0)
    return b"".join([_PERSON.pack(_PERSON_FORMAT, flags, len(name), n),
                     track.state.to_bytes(), p_lower, _encode_folded(track.folded),
                     _ORIGIN.pack(*(track.frame_origin or (math.nan,) * 3), track.up_m), name,
                     t.tobytes(), z.tobytes(), np.ascontiguousarray(r_body, "<f8").tobytes()])


def _encode_folded(folded: Folded | None) -> bytes:
    if folded is None:
        return bytes(_FOLDED.size)
    if folded.n_obs < 1:
        raise ValueError(f"a fold drops at least one observation, got n_obs {folded.n_obs}")
    prior = (folded.prior_t_s, *folded.prior_x, *folded.prior_p)
    if len(prior) != 15:
        raise ValueError(f"a prior is 15 floats (t_s, x 4, P 10), got {len(prior)}")
    data = _FOLDED.pack(folded.n_obs, folded.n_samples, folded.quartile_weight,
                        folded.speed_sum_kmh, folded.sigma_sum_kmh, folded.counted_until_t_s,
                        folded.first_t_s, *folded.first_z_enu, *folded.first_r_enu,
                        folded.quartile_sum_m, *prior)
    if not folded.n_samples and any(data[-_PRIOR_BYTES:]):
        raise ValueError("a fold that counted no sample has no prior (all zeros)")
    return data


def _folded_floats(folded: Folded) -> list[float]:
    """Every float of a :class:`Folded` (for the finiteness check of a decode)."""
    return [folded.speed_sum_kmh, folded.sigma_sum_kmh, folded.counted_until_t_s,
            folded.first_t_s, *folded.first_z_enu, *folded.first_r_enu,
            folded.quartile_sum_m, folded.prior_t_s, *folded.prior_x, *folded.prior_p]


def _decode_folded(data: bytes, offset: int) -> Folded | None:
    """The folded block at ``offset``; None when it says nothing is folded.

    Raises:
        InvalidInput: no observation folded, yet the block is not all zeros, or no
            sample counted, yet the prior is not all zeros (an encoder writes zeros,
            so equal states stay equal bytes).
    """
    values = _FOLDED.unpack_from(data, offset)
    end = offset + _FOLDED.size
    if values[0] == 0:
        if any(data[offset:end]):
            raise InvalidInput("person", "folded block with no folded observation "
                                         "is not all zeros")
        return None
    if values[1] == 0 and any(data[end - _PRIOR_BYTES:end]):
        raise InvalidInput("person", "folded block with no counted sample has a prior")
    n_obs, n_samples, q_weight, speed, sigma, until, t0, e0, n0 = values[:9]
    r0, q_sum, t_p, x, p = values[9:13], values[13], values[14], values[15:19], values[19:]
    return Folded(speed, sigma, n_samples, n_obs, until, t0, (e0, n0),
                  (r0[0], r0[1], r0[2], r0[3]), q_sum, q_weight, t_p,
                  (x[0], x[1], x[2], x[3]), tuple(p))


def _person_layout(data: bytes) -> tuple[int, int, int, int, int, int]:
    """``(format, P, T, r_enu width, lower-triangle floats, pseudonym offset)`` of a
    person record whose header and length agree (see the module doc).

    Raises:
        InvalidInput: truncated data or an unknown format.
    """
    if len(data) < _PERSON.size + _KALMAN_BYTES:
        raise InvalidInput("person", f"{len(data)} bytes is shorter than the header")
    fmt, flags, n_name, n = _PERSON.unpack_from(data)
    width = 3 if flags & _SYMMETRIC else 4
    n_lower = 6 if flags & _P_LOWER else 0
    head = (_PERSON.size + _KALMAN_BYTES + 8 * n_lower + (_FOLDED.size if fmt >= 2 else 0)
            + (_ORIGIN.size if fmt >= 3 else 0))
    if fmt not in (1, 2, _PERSON_FORMAT) or len(data) != head + n_name + 8 * n * (3 + width):
        raise InvalidInput("person", f"format {fmt} with {len(data)} bytes is not a "
                                     f"version-1 to -{_PERSON_FORMAT} person of {n} "
                                     "observations")
    return fmt, n_name, n, width, n_lower, head


def _folded_offset(n_lower: int) -> int:
    """Where a format-2 or -3 person record's folded block starts."""
    return _PERSON.size + _KALMAN_BYTES + 8 * n_lower


def _decode_origin(data: bytes, n_lower: int,
                   ) -> tuple[tuple[float, float, float] | None, float]:
    """A format-3 person record's frame origin (None: all NaN, not known) and ``up_m``.

    Raises:
        InvalidInput: an origin partly NaN or not a WGS84 position, or ``up_m`` not
            finite.
    """
    *values, up = _ORIGIN.unpack_from(data, _folded_offset(n_lower) + _FOLDED.size)
    if not math.isfinite(up):
        raise InvalidInput("person", f"frame up_m {up} is not finite")
    if all(math.isnan(v) for v in values):
        return None, up
    lat, lon, alt = values
    if not (all(map(math.isfinite, values)) and abs(lat) <= 90.0 and abs(lon) <= 180.0
            and abs(alt) <= 1.0e5):
        raise InvalidInput("person", f"frame origin {tuple(values)} is not a WGS84 position")
    return (lat, lon, alt), up


def decode_person(data: bytes) -> PersonTrack:
    """Inverse of :func:`encode_person`; a format-1 record (written before folding)
    is a track with nothing folded.

    Raises:
        InvalidInput: truncated data or an unknown format.
    """
    fmt, n_name, n, width, n_lower, head = _person_layout(data)
    state = KalmanState.from_bytes(data[_PERSON.size:_PERSON.size + _KALMAN_BYTES])
    if n_lower:
        state.P[_TRIL] = np.frombuffer(data, "<f8", n_lower, _PERSON.size + _KALMAN_BYTES)
    folded = _decode_folded(data, _folded_offset(n_lower)) if fmt >= 2 else None
    origin, up = _decode_origin(data, n_lower) if fmt >= 3 else (None, 0.0)
    pseudonym = data[head:head + n_name].decode()
    off = head + n_name
    t = np.frombuffer(data, "<f8", n, off)
    z = np.frombuffer(data, "<f8", 2 * n, off + 8 * n).reshape(n, 2)
    rb = np.frombuffer(data, "<f8", width * n, off + 24 * n).reshape(n, width)
    if width == 3:
        r = np.stack([rb[:, 0], rb[:, 1], rb[:, 1], rb[:, 2]], axis=1).reshape(n, 2, 2)
    else:
        r = rb.reshape(n, 2, 2)
    r = r.astype(np.float64)
    # A framed record can still hold values no encoder writes (store corruption);
    # the smoother would refuse them a window later, naming a field of no request.
    # The history is one run of floats, the Kalman state's 15 another.
    history = np.frombuffer(data, "<f8", n * (3 + width), off)
    kalman = np.frombuffer(data, "<f8", 15, _PERSON.size + 8)
    if not (np.isfinite(history).all() and np.isfinite(kalman).all()
            and np.isfinite(state.P).all()
            and (folded is None or all(map(math.isfinite, _folded_floats(folded))))):
        raise InvalidInput("person", "holds a value that is not finite")
    if n > 1 and not (t[1:] > t[:-1]).all():
        raise InvalidInput("person", "observation times are not strictly increasing")
    return PersonTrack(state=state, t_s=t.tolist(),
                       z_enu=list(zip(z[:, 0].tolist(), z[:, 1].tolist(), strict=True)),
                       r_enu=list(r), pseudonym=pseudonym, folded=folded,
                       frame_origin=origin, up_m=up)


def encode_state(state: RecordingState) -> dict[str, bytes]:
    """Every record of ``state`` (which may be partial), ``"_meta"`` included."""
    out = {name: belief.to_bytes() for name, belief in state.beliefs.items()}
    for name, track in state.persons.items():
        if not name.startswith(PERSON_PREFIX):
            raise ValueError(f"person track names start with {PERSON_PREFIX!r}, got {name!r}")
        out[name] = encode_person(track)
    for label, tracker in state.trackers.items():
        out[f"{TRACKER_PREFIX}{label}"] = tracker.to_bytes()
    if state.gallery is not None:
        out[GALLERY] = state.gallery.to_bytes()
    t_last = math.nan if state.t_last_s is None else state.t_last_s
    out[META] = _META.pack(_META_FORMAT, state.n_persons, state.windows_applied, t_last)
    return out


def _check_meta(data: bytes) -> None:
    if not ((len(data) == _META.size and data[:1] == bytes([_META_FORMAT]))
            or (len(data) == _META_V1.size and data[:1] == b"\x01")):
        raise InvalidInput("_meta", f"expected {_META.size} bytes of version {_META_FORMAT} "
                           f"or {_META_V1.size} of version 1")


def _decode_meta(data: bytes, state: RecordingState) -> None:
    _check_meta(data)
    if len(data) == _META_V1.size:
        _, state.n_persons, state.windows_applied = _META_V1.unpack(data)
        return
    _, state.n_persons, state.windows_applied, t_last = _META.unpack(data)
    if math.isinf(t_last):
        raise InvalidInput("_meta", "t_last_s is infinite")
    state.t_last_s = None if math.isnan(t_last) else t_last


def decode_state(records: Mapping[str, bytes]) -> RecordingState:
    """Inverse of :func:`encode_state`; a missing ``"_meta"`` means a fresh recording.

    Raises:
        CorruptRecord: a record that does not decode (corrupt store data, not caller
            input).
    """
    state = RecordingState()
    for name, data in records.items():
        try:
            if name == META:
                _decode_meta(data, state)
            elif name == GALLERY:
                state.gallery = Gallery.from_bytes(data, GALLERY)
            elif name.startswith(TRACKER_PREFIX):
                state.trackers[name[len(TRACKER_PREFIX):]] = TrackerState.from_bytes(data)
            elif name.startswith(PERSON_PREFIX):
                state.persons[name] = decode_person(data)
            else:
                state.beliefs[name] = TrackBelief.from_bytes(data)
        except (InvalidInput, UnicodeDecodeError) as exc:
            raise CorruptRecord(name, str(exc)) from exc
    return state


def decode_trackers(records: Mapping[str, bytes]) -> RecordingState:
    """The partial state of only the ``"_tracker:<label>"`` records in ``records``.

    What :func:`pgg.grounding.window_tracking.tracker_tracks` reads, for a caller that keeps
    the other records as bytes.

    Raises:
        CorruptRecord: a tracker record that does not decode.
    """
    return decode_state({n: b for n, b in records.items() if n.startswith(TRACKER_PREFIX)})


def check_records(records: Mapping[str, bytes]) -> None:
    """Check that each record is framed as :func:`encode_state` frames it, without
    decoding it: the format byte and the length its header implies for every kind,
    the person pseudonym's and Kalman state's headers, the gallery's CRC-32.

    These are the framing checks of :func:`decode_state` (a truncated, padded,
    mis-versioned or, for the gallery, altered record fails both the same way) at a
    few microseconds per record, so that records kept as bytes (passed between the
    store and a remote grounding stage) are still checked at the boundary. Values
    inside a well-framed record (finite floats, unique keys) are checked only where
    the record is decoded: by the grounding stage, when a later window reads it.

    Raises:
        CorruptRecord: naming the first record that is not framed right, as
            :func:`decode_state` would.
    """
    for name, data in records.items():
        try:
            if name == META:
                _check_meta(data)
            elif name == GALLERY:
                Gallery.check_bytes(data, GALLERY)
            elif name.startswith(TRACKER_PREFIX):
                TrackerState.check_bytes(data)
            elif name.startswith(PERSON_PREFIX):
                fmt, n_name, _, _, n_lower, head = _person_layout(data)
                if data[_PERSON.size] != 1:
                    raise InvalidInput("kalman_state",
                                       f"expected {_KALMAN_BYTES} bytes of version 1")
                if fmt >= 2:
                    _decode_folded(data, _folded_offset(n_lower))
                if fmt >= 3:
                    _decode_origin(data, n_lower)
                data[head:head + n_name].decode()
            else:
                TrackBelief.check_bytes(data)
        except (InvalidInput, UnicodeDecodeError) as exc:
            raise CorruptRecord(name, str(exc)) from exc
