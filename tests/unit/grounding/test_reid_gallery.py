"""Re-ID gallery: hand-worked sequences, temporal consistency, wire format round trips."""

from __future__ import annotations

import math
import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pgg.errors import InvalidInput
from pgg.grounding.reid import Gallery, Identity, ReidConfig, assign, assign_many

RED = [1.0, 0.0, 0.0, 0.0]
RED_ISH = [0.98, 0.05, 0.0, 0.0]  # cosine 0.9987 with RED
GREEN = [0.0, 1.0, 0.0, 0.0]
BLUE = [0.0, 0.0, 1.0, 0.0]


def test_person_who_leaves_and_returns_with_a_new_track_keeps_the_pseudonym() -> None:
    g = Gallery.empty()
    names = []
    for t in (0.0, 0.1, 0.2):
        name, g = assign(g, "person:1", RED, t)
        names.append(name)
    name, g = assign(g, "person:2", GREEN, 0.2)
    names.append(name)
    name, g = assign(g, "person:9", RED_ISH, 5.0)  # back after 4.8 s, new track id
    names.append(name)
    assert names == ["Person_01"] * 3 + ["Person_02", "Person_01"]
    assert g.tracks == {"person:1": "Person_01", "person:2": "Person_02",
                        "person:9": "Person_01"}
    ident = g.identity("Person_01")
    assert (ident.n_updates, ident.first_t_s, ident.last_t_s, ident.last_track) == (
        4, 0.0, 5.0, "person:9")
    assert g.next_index == 3


@pytest.mark.parametrize("order", [(0, 1), (1, 0)])
def test_two_people_in_one_frame_never_share_an_identity(order: tuple[int, int]) -> None:
    rows = [("person:1", RED, 1.0), ("person:2", RED_ISH, 1.0)]
    names, g = assign_many(Gallery.empty(), [rows[i] for i in order])
    assert sorted(names) == ["Person_01", "Person_02"]
    # One frame later both are bound and keep their names.
    names2, _ = assign_many(g, [("person:2", RED_ISH, 1.1), ("person:1", RED, 1.1)])
    assert names2 == [g.tracks["person:2"], g.tracks["person:1"]]


def test_continuing_track_claims_its_identity_before_a_new_track_of_the_same_frame() -> None:
    # person:1 is seen at t = 0 and t = 1 in this very call; person:5 (a look-alike) appears
    # at t = 1 and is listed first. person:1 must keep Person_01; person:5 is someone else.
    rows = [("person:5", RED_ISH, 1.0), ("person:1", RED, 0.0), ("person:1", RED, 1.0)]
    names, g = assign_many(Gallery.empty(), rows)
    assert names == ["Person_02", "Person_01", "Person_01"]
    assert g.identity("Person_01").last_track == "person:1"


def test_threshold_boundary_is_inclusive() -> None:
    # unit((3, 4)) = (0.6, 0.8) exactly; its cosine with (1, 0) is exactly 0.6.
    g = assign(Gallery.empty(), "a", [1.0, 0.0], 0.0)[1]
    assert assign(g, "b", [3.0, 4.0], 1.0, ReidConfig(threshold=0.6))[0] == "Person_01"
    assert assign(g, "b", [3.0, 4.0], 1.0,
                  ReidConfig(threshold=math.nextafter(0.6, 1.0)))[0] == "Person_02"


@pytest.mark.parametrize(("min_gap_s", "want"), [(0.0, "Person_01"), (0.4, "Person_01"),
                                                 (0.5, "Person_02"), (2.0, "Person_02")])
def test_min_gap(min_gap_s: float, want: str) -> None:
    # Person_01 last seen by track a at t = 1.0; track b arrives at 1.5. Blocked when
    # 1.0 >= 1.5 - min_gap_s, i.e. min_gap_s >= 0.5.
    cfg = ReidConfig(min_gap_s=min_gap_s)
    g = assign(Gallery.empty(), "a", RED, 1.0, cfg)[1]
    assert assign(g, "b", RED, 1.5, cfg)[0] == want


def test_bound_track_keeps_its_name_and_the_mean_moves_by_momentum() -> None:
    g = assign(Gallery.empty(), "a", [1.0, 0.0], 0.0)[1]
    name, g2 = assign(g, "a", [0.0, 2.0], 1.0, ReidConfig(momentum=0.9))
    assert name == "Person_01"
    # 0.9 (1, 0) + 0.1 (0, 1) = (0.9, 0.1), / sqrt(0.82) = (0.993884, 0.110432)
    np.testing.assert_allclose(g2.identity("Person_01").embedding, [0.993884, 0.110432],
                               atol=1e-6)
    assert g.identity("Person_01").embedding == (1.0, 0.0)  # the input gallery is untouched


def test_new_track_without_embedding_always_gets_a_new_identity() -> None:
    g = assign(Gallery.empty(), "a", RED, 0.0)[1]
    name, g = assign(g, "b", None, 5.0)
    assert name == "Person_02"
    assert g.identity("Person_02").embedding == ()
    # A bound track whose identity has no embedding adopts the first one it gets.
    _, g = assign(g, "b", [0.0, 0.0, 3.0, 4.0], 6.0)
    np.testing.assert_allclose(g.identity("Person_02").embedding, [0, 0, 0.6, 0.8], atol=1e-7)


def test_zero_and_other_length_embeddings_do_not_match() -> None:
    g = assign(Gallery.empty(), "a", RED, 0.0)[1]
    assert assign(g, "b", [0.0, 0.0, 0.0, 0.0], 5.0)[0] == "Person_02"  # zero = None
    assert assign(g, "c", [1.0, 0.0], 5.0)[0] == "Person_02"  # another model's length


def test_pseudonyms_follow_first_appearance_in_time() -> None:
    rows = [("c", BLUE, 3.0), ("a", RED, 1.0), ("b", GREEN, 2.0), ("a", RED, 4.0)]
    names, g = assign_many(Gallery.empty(), rows)
    assert names == ["Person_03", "Person_01", "Person_02", "Person_01"]
    assert [i.pseudonym for i in g.identities] == ["Person_01", "Person_02", "Person_03"]


def test_best_of_several_matches_wins() -> None:
    g = assign_many(Gallery.empty(), [("a", RED, 0.0), ("b", [0.8, 0.6, 0.0, 0.0], 0.0)])[1]
    assert assign(g, "c", [0.9, 0.45, 0.0, 0.0], 9.0)[0] == "Person_02"  # 0.98 beats 0.89


def test_bad_input() -> None:
    with pytest.raises(InvalidInput) as err:
        assign(Gallery.empty(), "", RED, 0.0)
    assert err.value.field == "track"
    with pytest.raises(InvalidInput) as err:
        assign(Gallery.empty(), "a", [1.0, math.nan], 0.0)
    assert err.value.field == "embedding"
    with pytest.raises(InvalidInput) as err:
        assign(Gallery.empty(), "a", RED, math.inf)
    assert err.value.field == "t_s"
    with pytest.raises(InvalidInput) as err:
        assign_many(Gallery.empty(), [("a", RED, 0.0), ("b", RED, math.nan)])
    assert err.value.field == "rows[1].t_s"
    for kwargs in ({"threshold": 1.5}, {"min_gap_s": -1.0}, {"momentum": 1.0}):
        with pytest.raises(InvalidInput):
            ReidConfig(**kwargs)


def _sample_gallery() -> Gallery:
    rows = [("person:1", RED, 0.0), ("person:2", GREEN, 0.0), ("person:3", None, 0.5),
            ("Zoë", RED_ISH, 7.25)]
    return assign_many(Gallery.empty(), rows)[1]


def test_bytes_round_trip_and_layout_by_hand() -> None:
    g = _sample_gallery()
    data = g.to_bytes()
    assert Gallery.from_bytes(data) == g
    assert Gallery.from_bytes(data).to_bytes() == data
    magic, fmt, reserved, next_index, n_ident, n_tracks = struct.unpack_from("<4sHHIII", data)
    assert (magic, fmt, reserved, next_index, n_ident, n_tracks) == (b"PGRG", 1, 0, 4, 3, 4)
    # First identity: u16 length 9, "Person_01", then <IddI = 2 updates, 0.0, 7.25, dim 4.
    assert data[20:22] == b"\x09\x00" and data[22:31] == b"Person_01"
    assert struct.unpack_from("<IddI", data, 31) == (2, 0.0, 7.25, 4)
    assert struct.unpack_from("<I", data, len(data) - 4)[0] == zlib.crc32(data[:-4])
    # Deterministic: the same bindings inserted in another order encode identically.
    shuffled = Gallery(g.identities, dict(reversed(list(g.tracks.items()))), g.next_index)
    assert shuffled.to_bytes() == data
    assert Gallery.empty().to_bytes() == Gallery.from_bytes(Gallery.empty().to_bytes()).to_bytes()


@pytest.mark.parametrize("mangle", [
    lambda d: d[:-1],                                  # truncated
    lambda d: d + b"\x00",                             # trailing byte
    lambda d: d[:30] + bytes([d[30] ^ 0x01]) + d[31:],  # one flipped bit
    lambda d: b"XXXX" + d[4:],                         # bad magic
    lambda d: b"",
])
def test_corrupt_bytes_raise_invalid_input(mangle: object) -> None:
    data = _sample_gallery().to_bytes()
    with pytest.raises(InvalidInput) as err:
        Gallery.from_bytes(mangle(data), field="recordings[r1].gallery")  # type: ignore[operator]
    assert err.value.field == "recordings[r1].gallery"


def test_valid_crc_over_bad_structure_still_raises() -> None:
    # A well-checksummed payload whose track points at identity 7 of 0.
    body = struct.pack("<4sHHIII", b"PGRG", 1, 0, 1, 0, 1) + b"\x01\x00a" + struct.pack("<I", 7)
    with pytest.raises(InvalidInput, match="corrupt"):
        Gallery.from_bytes(body + struct.pack("<I", zlib.crc32(body)))


_TEXT = st.text(st.characters(codec="utf-8"), max_size=12)
_F32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
_F64 = st.floats(allow_nan=False, allow_infinity=False)


@st.composite
def galleries(draw: st.DrawFn) -> Gallery:
    n = draw(st.integers(0, 5))
    names = draw(st.lists(_TEXT, min_size=n, max_size=n, unique=True))
    idents = tuple(Identity(name, tuple(draw(st.lists(_F32, max_size=8))),
                            draw(st.integers(0, 2**32 - 1)), draw(_F64), draw(_F64),
                            draw(_TEXT)) for name in names)
    tracks = draw(st.dictionaries(_TEXT, st.sampled_from(names), max_size=6)) if names else {}
    return Gallery(idents, tracks, draw(st.integers(0, 2**32 - 1)))


@settings(max_examples=200, deadline=None)
@given(galleries())
def test_bytes_round_trip_property(g: Gallery) -> None:
    data = g.to_bytes()
    back = Gallery.from_bytes(data)
    assert back == g
    assert back.to_bytes() == data


@settings(max_examples=200, deadline=None)
@given(galleries(), st.data())
def test_any_single_byte_change_is_detected(g: Gallery, data: st.DataObject) -> None:
    raw = bytearray(g.to_bytes())
    i = data.draw(st.integers(0, len(raw) - 1))
    raw[i] ^= data.draw(st.integers(1, 255))  # CRC-32 catches every burst of <= 32 bits
    with pytest.raises(InvalidInput):
        Gallery.from_bytes(bytes(raw))
