"""encode_state / decode_state: exact round trips, the documented sizes, corrupt data;
check_records rejects what decode_state rejects for framing, without decoding."""

from __future__ import annotations

import math
import struct
from dataclasses import replace

import numpy as np
import pytest

from pgg.errors import PggError, mapping_for
from pgg.grounding.belief import TrackBelief
from pgg.grounding.fold import Folded
from pgg.grounding.kalman import KalmanState
from pgg.grounding.persons import PersonTrack
from pgg.grounding.window import GALLERY, TRACKER_PREFIX, RecordingState, ground_window
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.sim.walk import WalkConfig, walk_windows
from pgg.state.records import (
    META,
    CorruptRecord,
    check_records,
    decode_person,
    decode_state,
    decode_trackers,
    encode_person,
    encode_state,
)

FOLDED = Folded(speed_sum_kmh=4321.5, sigma_sum_kmh=-0.0, n_samples=987, n_obs=1200,
                counted_until_t_s=61.25, first_t_s=1.5, first_z_enu=(3.0, -4.0),
                first_r_enu=(0.5, 0.125, float(np.nextafter(0.125, 1.0)), 0.75),
                quartile_sum_m=123.0625, quartile_weight=1100, prior_t_s=61.2,
                prior_x=(10.5, -1.25, float(np.nextafter(3.0, 4.0)), -0.0),
                prior_p=(0.25, 0.0625, 0.01, -0.001, 0.5, 0.002, 0.003, 0.3, 0.07, 0.45))
#: Bytes of the folded block a format-2 or -3 record has after the Kalman state.
FOLD_BYTES = 220
#: Bytes of the frame (origin and up_m) a format-3 record has after the folded block.
ORIGIN_BYTES = 32
#: The bundled Vaduz map's frame origin, as a track grounded there carries it.
VADUZ = (47.1383493, 9.5233054, 0.0)
#: Bytes of the prior (t_s, x 4, P's upper triangle 10) at the folded block's end.
PRIOR_BYTES = 15 * 8


def _person(n: int, symmetric: bool = True, pseudonym: str = "Person_01") -> PersonTrack:
    rng = np.random.default_rng(n)
    P = np.eye(4) * 2.0
    P[0, 1] = P[1, 0] = 0.25
    state = KalmanState(rng.normal(size=4), P, 12.5, n)
    r = []
    for _ in range(n):
        a = rng.normal(size=(2, 2))
        m = a @ a.T + np.eye(2)
        if not symmetric:
            m[1, 0] = np.nextafter(m[0, 1], np.inf)
        r.append(m)
    return PersonTrack(state, t_s=list(np.cumsum(rng.uniform(0.1, 0.3, n)).tolist()),
                       z_enu=[(float(x), float(y)) for x, y in rng.normal(size=(n, 2))],
                       r_enu=r, pseudonym=pseudonym)


def _assert_person_equal(a: PersonTrack, b: PersonTrack) -> None:
    assert a.pseudonym == b.pseudonym
    assert a.folded == b.folded
    assert a.frame_origin == b.frame_origin and a.up_m == b.up_m
    assert a.state.t_s == b.state.t_s and a.state.n == b.state.n
    assert np.array_equal(a.state.x, b.state.x) and np.array_equal(a.state.P, b.state.P)
    assert a.t_s == b.t_s and a.z_enu == b.z_enu
    assert all(type(v) is float for v in b.t_s)
    assert len(a.r_enu) == len(b.r_enu)
    for ra, rb in zip(a.r_enu, b.r_enu, strict=True):
        assert rb.shape == (2, 2) and rb.dtype == np.float64
        assert np.asarray(ra).tobytes() == rb.tobytes()


def _assert_state_equal(a: RecordingState, b: RecordingState) -> None:
    assert (a.n_persons, a.windows_applied, a.t_last_s) == (b.n_persons, b.windows_applied,
                                                            b.t_last_s)
    assert a.beliefs.keys() == b.beliefs.keys()
    assert all(a.beliefs[k] == b.beliefs[k] for k in a.beliefs)
    assert a.persons.keys() == b.persons.keys()
    for k in a.persons:
        _assert_person_equal(a.persons[k], b.persons[k])


def test_round_trip_of_a_grounded_walk_is_exact() -> None:
    osm_map = load_map(BUNDLED_MAP)
    windows, _ = walk_windows(osm_map, WalkConfig(seed=5, n_windows=4))
    state = RecordingState()
    for window in windows:
        _, state = ground_window(osm_map, window, state)
    assert state.persons and state.beliefs
    records = encode_state(state)
    back = decode_state(records)
    _assert_state_equal(state, back)
    assert encode_state(back) == records  # deterministic: equal states <=> equal bytes


@pytest.mark.parametrize("symmetric", [True, False])
@pytest.mark.parametrize("n", [0, 1, 60])
def test_person_round_trip_and_size(n: int, symmetric: bool) -> None:
    track = _person(n, symmetric, pseudonym="Person_ü7")
    data = encode_person(track)
    width = 3 if symmetric or n == 0 else 4
    assert len(data) == (8 + 128 + FOLD_BYTES + ORIGIN_BYTES + len("Person_ü7".encode())
                         + 8 * n * (3 + width))
    _assert_person_equal(track, decode_person(data))
    track.frame_origin, track.up_m = VADUZ, 457.25
    assert len(encode_person(track)) == len(data)
    _assert_person_equal(track, decode_person(encode_person(track)))
    track.folded = FOLDED
    data = encode_person(track)
    back = decode_person(data)
    assert back.folded == FOLDED and back.n_observations == n + 1200
    assert math.copysign(1.0, back.folded.sigma_sum_kmh) == -1.0  # -0.0 kept
    assert math.copysign(1.0, back.folded.prior_x[3]) == -1.0
    prior = back.folded.prior
    assert prior is not None and prior.t_s == 61.2
    assert prior.x.tolist() == list(FOLDED.prior_x)
    np.testing.assert_array_equal(prior.P, prior.P.T)
    assert prior.P[0].tolist() == [0.25, 0.0625, 0.01, -0.001]
    assert prior.P[1:, 1].tolist() == [0.5, 0.002, 0.003]
    _assert_person_equal(track, back)
    assert encode_person(back) == data


def _v1_record(track: PersonTrack) -> bytes:
    """A format-1 record, written by hand from the format-1 layout (header ``<BBHI``,
    Kalman state, pseudonym, t_s, z_enu, upper triangles of r_enu)."""
    name = track.pseudonym.encode()
    n = len(track.t_s)
    r = np.asarray(track.r_enu).reshape(n, 2, 2)
    body = struct.pack(f"<{n}d", *track.t_s)
    body += struct.pack(f"<{2 * n}d", *[v for zz in track.z_enu for v in zz])
    body += struct.pack(f"<{3 * n}d", *[v for m in r for v in (m[0, 0], m[0, 1], m[1, 1])])
    return struct.pack("<BBHI", 1, 1, len(name), n) + track.state.to_bytes() + name + body


@pytest.mark.parametrize("n", [0, 1, 30])
def test_format_1_records_still_decode_as_nothing_folded(n: int) -> None:
    track = _person(n, pseudonym="Person_03")
    data = _v1_record(track)
    assert len(data) == 8 + 128 + 9 + 48 * n
    back = decode_person(data)
    assert back.folded is None and back.n_observations == n
    _assert_person_equal(track, back)
    check_records({"person:old": data})
    assert decode_state({"person:old": data}).persons["person:old"].t_s == track.t_s
    # written back, it is format 3
    assert encode_person(back)[0] == 3
    assert len(encode_person(back)) == len(data) + FOLD_BYTES + ORIGIN_BYTES


def test_format_2_records_still_decode_as_of_no_known_frame() -> None:
    track = _person(7, pseudonym="Person_02")
    track.folded = FOLDED
    track.frame_origin = VADUZ
    new = encode_person(track)
    at = 8 + 128 + FOLD_BYTES  # symmetric P: no lower triangle
    old = b"\x02" + new[1:at] + new[at + ORIGIN_BYTES:]  # the format-2 layout
    check_records({"person:old": old})
    back = decode_person(old)
    assert back.frame_origin is None and back.up_m == 0.0
    track.frame_origin = None
    _assert_person_equal(track, back)


@pytest.mark.parametrize("frame", [(math.nan, 9.5, 455.0, 0.0), (95.0, 9.5, 455.0, 0.0),
                                   (47.1, math.inf, 455.0, 0.0), (47.1, 9.5, 2.0e5, 0.0),
                                   (47.1, 9.5, 0.0, math.nan), (math.nan,) * 3 + (math.inf,)])
def test_a_record_whose_frame_is_no_position_does_not_decode(
        frame: tuple[float, float, float, float]) -> None:
    track = _person(3)
    at = 8 + 128 + FOLD_BYTES
    data = encode_person(track)
    bad = data[:at] + struct.pack("<4d", *frame) + data[at + ORIGIN_BYTES:]
    for check in (decode_state, check_records):
        with pytest.raises(PggError, match=r"frame (origin|up_m)"):
            check({"person:p": bad})


def _folded_record() -> bytes:
    track = _person(5)
    track.folded = FOLDED
    return encode_person(track)


FOLDED_RECORD = _folded_record()
FOLD_AT = 8 + 128  # symmetric P in _person: no lower triangle


@pytest.mark.parametrize("data", [
    FOLDED_RECORD[:-1],  # truncated
    FOLDED_RECORD[:-8],  # an observation's float short
    FOLDED_RECORD + b"\x00",  # padded
    FOLDED_RECORD[:FOLD_AT] + FOLDED_RECORD[FOLD_AT + FOLD_BYTES:],  # folded block missing
    b"\x01" + FOLDED_RECORD[1:],  # format 1 with a folded block: wrong length
    b"\x04" + FOLDED_RECORD[1:],  # unknown format
    # "nothing folded" (n_obs 0) with sums left in the block
    FOLDED_RECORD[:FOLD_AT] + bytes(4) + FOLDED_RECORD[FOLD_AT + 4:],
    # no sample counted (n_samples 0), yet a prior
    FOLDED_RECORD[:FOLD_AT + 4] + bytes(4) + FOLDED_RECORD[FOLD_AT + 8:],
    # the prior missing (a 100-byte block, as before the prior)
    FOLDED_RECORD[:FOLD_AT + FOLD_BYTES - PRIOR_BYTES] + FOLDED_RECORD[FOLD_AT + FOLD_BYTES:],
])
def test_bad_format_3_records_raise_pgg_error_naming_the_record(data: bytes) -> None:
    with pytest.raises(PggError, match="state record 'person:p9' does not decode"):
        decode_state({"person:p9": data})
    with pytest.raises(PggError, match="state record 'person:p9' does not decode") as info:
        check_records({"person:p9": data})
    assert type(info.value) is CorruptRecord and info.value.name == "person:p9"
    assert mapping_for(info.value).http_status == 500  # corrupt state, not the caller's input
    check_records({"person:p9": FOLDED_RECORD})


def test_encode_rejects_a_fold_that_dropped_nothing() -> None:
    track = _person(2)
    track.folded = Folded(1.0, 1.0, 1, 0, 2.0, 0.0, (0.0, 0.0), (1.0, 0.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="n_obs"):
        encode_person(track)


def test_a_fold_that_counted_nothing_has_no_prior() -> None:
    """The prior is the filter state after the last counted sample: none counted,
    none kept (all zeros in the record, None as :attr:`Folded.prior`)."""
    track = _person(2)
    track.folded = Folded(0.0, 0.0, 0, 5, 2.0, 0.0, (0.0, 0.0), (1.0, 0.0, 0.0, 1.0))
    data = encode_person(track)
    assert not any(data[FOLD_AT + FOLD_BYTES - PRIOR_BYTES:FOLD_AT + FOLD_BYTES])
    back = decode_person(data)
    assert back.folded == track.folded and back.folded.prior is None
    track.folded = Folded(0.0, 0.0, 0, 5, 2.0, 0.0, (0.0, 0.0), (1.0, 0.0, 0.0, 1.0),
                          prior_t_s=1.0)
    with pytest.raises(ValueError, match="no prior"):
        encode_person(track)


def test_negative_zero_off_diagonal_survives() -> None:
    track = _person(3)
    track.r_enu[1] = np.array([[1.0, 0.0], [-0.0, 1.0]])
    back = decode_person(encode_person(track))
    assert math.copysign(1.0, back.r_enu[1][1, 0]) == -1.0
    assert math.copysign(1.0, back.r_enu[1][0, 1]) == 1.0


def test_sizes_of_a_realistic_track() -> None:
    """A top-8 building belief and a 60-observation person stay below 4 KB of bytes."""
    belief = TrackBelief(np.arange(8, dtype=np.int64), np.full(8, math.log(1 / 9)),
                         math.log(1 / 9), -3.0, 40, 12.0, 40)
    state = RecordingState(beliefs={"building:b1": belief},
                           persons={"person:p1": _person(60)}, n_persons=1, windows_applied=9)
    records = encode_state(state)
    assert len(records["building:b1"]) == 40 + 16 * 8
    assert len(records["person:p1"]) == 8 + 128 + FOLD_BYTES + ORIGIN_BYTES + 9 + 48 * 60 == 3277
    assert len(records[META]) == 28
    _assert_state_equal(state, decode_state(records))


def test_meta_keeps_the_last_frame_time_and_reads_version_1() -> None:
    state = RecordingState(n_persons=3, windows_applied=7, t_last_s=1_766_000_020.95)
    records = encode_state(state)
    # hand-packed: format 2, 3 padding bytes, two int64 and a float64, little-endian
    assert records[META] == struct.pack("<B3xqqd", 2, 3, 7, 1_766_000_020.95)
    assert decode_state(records).t_last_s == 1_766_000_020.95
    assert decode_state(encode_state(RecordingState())).t_last_s is None
    # a record written before the time was kept: 20 bytes of version 1
    old = decode_state({META: struct.pack("<B3xqq", 1, 3, 7)})
    assert (old.n_persons, old.windows_applied, old.t_last_s) == (3, 7, None)
    check_records({META: struct.pack("<B3xqq", 1, 3, 7)})
    # a value inside a well-framed record is checked where it is decoded
    with pytest.raises(CorruptRecord, match="t_last_s is infinite"):
        decode_state({META: struct.pack("<B3xqqd", 2, 0, 1, math.inf)})


def test_empty_state_is_only_meta_and_missing_meta_is_fresh() -> None:
    assert set(encode_state(RecordingState())) == {META}
    fresh = decode_state({})
    assert (fresh.n_persons, fresh.windows_applied, fresh.beliefs, fresh.persons) == (0, 0, {}, {})


def _untracked_walk_records() -> dict[str, bytes]:
    """Records of every kind: a walk grounded without track ids (ByteTrack, re-ID)."""
    osm_map = load_map(BUNDLED_MAP)
    windows, _ = walk_windows(osm_map, WalkConfig(seed=5, n_windows=2))
    state = RecordingState()
    for window in windows:
        bare = [f.model_copy(update={"detections": [d.model_copy(update={"track_id": None})
                                                    for d in f.detections]})
                for f in window.frames]
        _, state = ground_window(osm_map, window.model_copy(update={"frames": bare}), state)
    return encode_state(state)


RECORDS = _untracked_walk_records()
PERSON = next(n for n in sorted(RECORDS) if n.startswith("person:"))
BUILDING = next(n for n in sorted(RECORDS) if n.startswith("building:"))
TRACKER = f"{TRACKER_PREFIX}person"
# header, Kalman, P's lower triangle, folded block
PSEUDONYM = 8 + 128 + (48 if RECORDS[PERSON][1] & 2 else 0) + FOLD_BYTES + ORIGIN_BYTES


def _with(name: str, edit: int | slice, value: bytes = b"") -> tuple[str, bytes]:
    """``RECORDS[name]`` with the byte at ``edit`` flipped, or the ``edit`` slice
    replaced by ``value``."""
    data = bytearray(RECORDS[name])
    if isinstance(edit, int):
        data[edit] ^= 0xFF
    else:
        data[edit] = value
    return name, bytes(data)


CORRUPT = [
    (META, b"\x01" * 7),
    (META, b"\x02" + bytes(19)),  # version 2 is 28 bytes
    (META, b"\x01" + bytes(27)),  # version 1 is 20
    (META, b"\x03" + bytes(27)),
    ("person:p", b"\x01" * 20),
    ("person:p", encode_person(_person(2))[:-8]),
    ("building:b", b"\x01" * 39),
    _with(PERSON, 0),  # person format
    _with(PERSON, 8),  # Kalman state format
    _with(PERSON, slice(-1, None)),  # truncated
    _with(PERSON, slice(PSEUDONYM, PSEUDONYM + 1), b"\xff"),  # pseudonym not UTF-8
    _with(BUILDING, 1),  # key count
    _with(BUILDING, slice(None, 0), b"\x00"),  # a byte too many
    _with(TRACKER, 0),
    _with(TRACKER, slice(-394, None)),  # a track short
    _with(GALLERY, 12),  # CRC mismatch
    _with(GALLERY, slice(None, 4), b"PGRX"),
]


@pytest.mark.parametrize(("name", "data"), CORRUPT)
def test_corrupt_records_raise_pgg_error_naming_the_record(name: str, data: bytes) -> None:
    with pytest.raises(PggError, match=name):
        decode_state({name: data})
    with pytest.raises(PggError, match=f"state record {name!r} does not decode") as info:
        check_records({**RECORDS, name: data})
    assert type(info.value) is CorruptRecord and info.value.name == name
    assert mapping_for(info.value).http_status == 500


def test_check_records_accepts_what_encode_state_writes_and_decode_trackers_reads_them() -> None:
    kinds = {n.split(":", 1)[0] for n in RECORDS}
    assert {META, GALLERY, "_tracker", "person", "building", "path"} <= kinds
    check_records(RECORDS)
    check_records({})
    trackers = decode_trackers(RECORDS)
    assert set(trackers.trackers) >= {"person", "building"}
    assert trackers.trackers == decode_state(RECORDS).trackers
    assert not (trackers.beliefs or trackers.persons or trackers.gallery)
    assert trackers.windows_applied == 0  # "_meta" is left out


def test_encode_rejects_inconsistent_history() -> None:
    track = _person(3)
    track.t_s.append(99.0)
    with pytest.raises(ValueError, match="lengths differ"):
        encode_person(track)


def _belief_bytes(keys: list[int], log_belief: list[float]) -> bytes:
    """A version-1 belief record written out by hand (module doc of pgg.grounding.belief)."""
    head = struct.pack("<BBxxIqddd", 1, len(keys), 3, 2, 1.5, math.log(0.1), -40.0)
    return (head + struct.pack(f"<{len(keys)}q", *keys)
            + struct.pack(f"<{len(log_belief)}d", *log_belief))


@pytest.mark.parametrize(("keys", "log_belief", "reason"), [
    ([5, 7], [math.log(0.5), math.nan], "finite"),
    ([5, 7], [math.log(0.5), math.inf], "finite"),
    ([5, 7], [-math.inf, math.log(0.5)], "finite"),
    ([5, 5], [math.log(0.4), math.log(0.5)], "unique"),
])
def test_belief_records_with_bad_values_do_not_decode(keys: list[int], log_belief: list[float],
                                                      reason: str) -> None:
    good = _belief_bytes([5, 7], [math.log(0.4), math.log(0.5)])
    belief = decode_state({"building:b": good}).beliefs["building:b"]
    assert belief.keys.tolist() == [5, 7] and belief.n_updates == 3 and belief.version == 2
    assert belief.log_belief.tolist() == [math.log(0.4), math.log(0.5)]
    assert belief.last_t_s == 1.5 and belief.null_log_belief == math.log(0.1)
    assert belief.keys.flags.writeable and belief.log_belief.flags.writeable
    with pytest.raises(PggError, match=f"'building:b' does not decode: .*{reason}"):
        decode_state({"building:b": _belief_bytes(keys, log_belief)})


def _bad_value(kind: str) -> PersonTrack:
    track = _person(4)
    if kind == "z":
        track.z_enu[2] = (math.nan, 0.0)
    elif kind == "r":
        track.r_enu[1] = np.full((2, 2), math.inf)
    elif kind == "t":
        track.t_s[3] = track.t_s[2]
    elif kind == "x":
        track.state.x[1] = math.nan
    else:
        track = replace(track, folded=Folded(math.nan, 1.0, 3, 5, 1.0, 0.0, (0.0, 0.0),
                                             (1.0, 0.0, 0.0, 1.0)))
    return track


@pytest.mark.parametrize("kind", ["z", "r", "t", "x", "folded"])
def test_person_records_with_values_no_encoder_writes_do_not_decode(kind: str) -> None:
    """Framed, but holding a NaN, an infinity or times out of order (store corruption):
    the record is refused by name when read, not by the smoother a window later."""
    data = encode_person(_bad_value(kind))
    with pytest.raises(PggError, match=r"'person:p' does not decode: person: (holds a value "
                                       r"that is not finite|observation times)"):
        decode_state({"person:p": data})
