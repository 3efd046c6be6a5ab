"""Re-ID in window grounding: a person who comes back under a new track id keeps the
pseudonym when the detections carry embeddings; two persons at once never share one."""

from __future__ import annotations

from typing import Any

import numpy as np
from test_window import _map, _window

from pgg.grounding.persons import PersonTrack
from pgg.grounding.window import GALLERY, RecordingState, finalize, ground_window
from pgg.schemas import parse_window
from pgg.state.records import decode_state, encode_state

RED = [1.0, 0.0, 0.0, 0.2]
BLUE = [0.0, 1.0, 0.1, 0.0]


def _person(track: str, u: float, depth: float, emb: list[float] | None) -> dict[str, Any]:
    det: dict[str, Any] = {"label": "person", "bbox_xyxy_px": [u - 20, 300.0, u + 20, 500.0],
                           "depth_m": depth, "track_id": track}
    if emb is not None:
        det["embedding"] = emb
    return det


def _sequence(per_frame: list[list[dict[str, Any]]]) -> dict[str, Any]:
    window = _window(0.0, [], n_frames=len(per_frame))
    for i, (frame, dets) in enumerate(zip(window["frames"], per_frame, strict=True)):
        frame["t_s"] = 0.1 * i
        frame["detections"] = dets
    window["t_end_s"] = 0.1 * len(per_frame)
    return window


def test_a_returning_person_keeps_the_pseudonym() -> None:
    # p1 walks away (depth 10 -> 10.5 m), is lost, and comes back as p2, looking the same.
    frames = [[_person("p1", 500.0, 10.0 + 0.1 * i, RED)] for i in range(6)]
    frames += [[] for _ in range(3)]
    frames += [[_person("p2", 500.0, 11.0 + 0.1 * i, RED)] for i in range(6)]
    result, state = ground_window(_map(), parse_window(_sequence(frames)), RecordingState())
    assert {f.track_id for f in result.facts if f.kind == "person"} == {"Person_01"}
    assert state.n_persons == 1
    assert {t.pseudonym for t in state.persons.values()} == {"Person_01"}
    # Finalize smooths both tracks as one person's history: 12 observations.
    (fact,) = finalize(state)
    assert fact.track_id == "Person_01" and fact.n_observations == 12
    assert fact.speed_kmh is not None and 2.0 < fact.speed_kmh < 5.5  # ~1 m/s away


def test_two_persons_at_once_get_two_pseudonyms_even_if_alike() -> None:
    frames = [[_person("p1", 300.0, 10.0, RED), _person("p2", 700.0, 10.0, RED)]
              for _ in range(5)]
    result, state = ground_window(_map(), parse_window(_sequence(frames)), RecordingState())
    assert sorted(f.track_id for f in result.facts if f.kind == "person") == [
        "Person_01", "Person_02"]
    assert state.n_persons == 2


def test_a_different_looking_newcomer_is_a_new_person() -> None:
    frames = [[_person("p1", 500.0, 10.0, RED)] for _ in range(4)]
    frames += [[_person("p2", 500.0, 10.0, BLUE)] for _ in range(4)]
    _, state = ground_window(_map(), parse_window(_sequence(frames)), RecordingState())
    assert sorted(t.pseudonym for t in state.persons.values()) == ["Person_01", "Person_02"]


def test_without_embeddings_numbering_goes_on_and_the_gallery_round_trips() -> None:
    first = [[_person("p1", 500.0, 10.0, None)] for _ in range(3)]
    _, state = ground_window(_map(), parse_window(_sequence(first)), RecordingState())
    records = encode_state(state)
    assert GALLERY in records
    back = decode_state(records)
    assert back.gallery == state.gallery
    later = _sequence([[_person("p9", 500.0, 10.0, None)] for _ in range(3)])
    for frame in later["frames"]:
        frame["t_s"] += 10.0
    later["t_start_s"], later["t_end_s"], later["seq"] = 10.0, 11.0, 1
    later["window_id"] = "rec/1"
    result, state = ground_window(_map(), parse_window(later), back)
    assert [f.track_id for f in result.facts if f.kind == "person"] == ["Person_02"]


def test_a_recording_stored_before_the_gallery_continues_its_numbering() -> None:
    old = RecordingState(n_persons=4)
    frames = [[_person("p1", 500.0, 10.0, RED)] for _ in range(3)]
    result, state = ground_window(_map(), parse_window(_sequence(frames)), old)
    assert [f.track_id for f in result.facts if f.kind == "person"] == ["Person_05"]
    assert state.n_persons == 5
    assert np.isclose(np.linalg.norm(state.gallery.identities[0].embedding), 1.0, atol=1e-6)


def _walk(x0: float, t0: float, n: int, v_mps: float = 1.25) -> PersonTrack:
    """A track walking East at ``v_mps`` from (x0, 0), sampled at 20 Hz, exact positions."""
    from pgg.grounding.kalman import kalman_init

    t = [t0 + 0.05 * k for k in range(n)]
    z = [(x0 + v_mps * (tk - t0), 0.0) for tk in t]
    r = [np.eye(2) * 0.01 for _ in t]
    return PersonTrack(kalman_init(t[0], z[0], r[0]), t, z, r, "Person_01")


def test_re_id_never_joins_what_no_walker_could_be() -> None:
    """Two tracks bound to one pseudonym: A walks 0 -> 3.75 m in 3 s; B is seen 0.5 s
    later 100 m away (200 m/s), or overlapping A in time. Each is then smoothed apart and
    the speed is theirs, 4.5 km/h; one merged history would show a sprint between them."""
    from pgg.grounding.persons import person_segments

    a = _walk(0.0, 0.0, 60)
    far = _walk(100.0, 3.5, 60)
    overlapping = _walk(3.0, 2.0, 60)
    near = _walk(3.75 + 0.6, 3.5, 60)  # 0.6 m in 0.55 s: a walker
    assert [len(s) for s in person_segments([far, a])] == [1, 1]
    assert [len(s) for s in person_segments([a, overlapping])] == [1, 1]
    assert person_segments([near, a]) == [[a, near]]
    for b in (far, overlapping, near):
        state = RecordingState(persons={"person:a": a, "person:b": b})
        (fact,) = finalize(state)
        assert fact.track_id == "Person_01" and fact.n_observations == 120
        assert fact.speed_kmh is not None and abs(fact.speed_kmh - 4.5) < 0.3
