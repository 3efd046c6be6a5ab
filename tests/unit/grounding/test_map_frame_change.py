"""A map replaced under an open recording: its person tracks come over to the new frame.

A map's ENU frame is centred on its features, so a replacement with another extent
(an updated extract) has another origin. Person tracks keep positions, velocities
and covariances in the frame they were grounded in, and their records name it;
grounding on another map's frame carries them over first
(:func:`pgg.grounding.persons.in_frame`). Before, old and new positions were mixed:
a walker at 4 km/h read 450 km/h after a 530 m shift of the origin.

Oracles: PROJ (through :class:`pgg.geo.EnuFrame`) for the rigid motion between two
frames; for the recording, the same windows grounded on one map throughout.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pgg.demo import SAMPLE
from pgg.geo import EnuFrame, frame_change
from pgg.grounding import window as win
from pgg.grounding.kalman import KalmanState
from pgg.grounding.persons import PersonTrack, in_frame
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.schemas import Fact
from pgg.sim import read_recording
from pgg.stages import state_facts
from pgg.state.records import decode_state, encode_state

A = (47.1383493, 9.5233054, 0.0)  # the bundled map's own frame
B = (47.1433493, 9.5303054, 0.0)  # ~0.5 km north-east of it


@pytest.mark.parametrize("to", [B, (46.9, 9.9, 120.0)])
def test_frame_change_is_the_motion_proj_gives(to: tuple[float, float, float]) -> None:
    rng = np.random.default_rng(3)
    src, dst = EnuFrame(*A), EnuFrame(*to)
    enu = rng.uniform(-800.0, 800.0, (50, 3)) * np.array([1.0, 1.0, 0.05])
    lla = src.to_geodetic(enu)
    want = dst.from_geodetic(lla[:, 0], lla[:, 1], lla[:, 2])
    m, t = frame_change(A, to)
    np.testing.assert_allclose(enu @ m.T + t, want, atol=1e-6)
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)


def test_in_frame_moves_positions_and_turns_velocities_and_covariances() -> None:
    src, dst = EnuFrame(*A), EnuFrame(*B)
    x = np.array([120.0, 1.1, -40.0, 0.6])  # [e, ve, n, vn]
    p = np.diag([0.5, 0.1, 0.8, 0.2])
    p[0, 2] = p[2, 0] = 0.3
    z = [(120.0, -40.0), (121.1, -39.4)]
    r = [np.array([[0.5, 0.1], [0.1, 0.9]])] * 2
    track = PersonTrack(KalmanState(x, p, 10.0, 2), [9.0, 10.0], z, r, "Person_01",
                        frame_origin=A)
    moved = in_frame(track, B)
    assert moved.frame_origin == B and track.frame_origin == A  # a copy
    lla = src.to_geodetic(np.array([[e, n, 0.0] for e, n in z]))
    want = dst.from_geodetic(lla[:, 0], lla[:, 1], lla[:, 2])[:, :2]
    np.testing.assert_allclose(moved.z_enu, want, atol=1e-3)  # the planes' tilt: < 1 mm
    np.testing.assert_allclose(moved.state.x[[0, 2]], want[0], atol=1e-3)
    # a velocity is the difference of two positions a second apart
    ahead = src.to_geodetic(np.array([[x[0] + x[1], x[2] + x[3], 0.0]]))
    step = dst.from_geodetic(ahead[:, 0], ahead[:, 1], ahead[:, 2])[0, :2] - want[0]
    np.testing.assert_allclose(moved.state.x[[1, 3]], step, atol=1e-3)
    assert np.hypot(*moved.state.x[[1, 3]]) == pytest.approx(np.hypot(x[1], x[3]), rel=1e-7)
    # the covariances keep their spread (a rotation about the vertical, nearly)
    assert np.trace(moved.state.P) == pytest.approx(np.trace(p), rel=1e-6)
    assert np.linalg.eigvalsh(moved.r_enu[0]) == pytest.approx(np.linalg.eigvalsh(r[0]),
                                                               rel=1e-6)
    # a track of the frame already, or of none, is left as it is
    assert in_frame(moved, B) is moved
    unknown = in_frame(PersonTrack(KalmanState(x, p, 10.0, 2)), B)
    assert unknown.frame_origin == B and unknown.state.x.tolist() == x.tolist()


@pytest.mark.parametrize(("to", "up_m"), [((47.2283, 9.5233, 0.0), 455.0),
                                          ((47.1383, 9.6553, 0.0), 2000.0)])
def test_in_frame_carries_points_at_their_height(to: tuple[float, float, float],
                                                 up_m: float) -> None:
    """Map frames lie on the ellipsoid and people walk on the ground hundreds of metres
    above it: 10 km apart, the frames' tilt turns 455 m of height into 0.7 m of
    east/north (2,000 m: 3.1 m), which the track's up_m carries over."""
    src, dst = EnuFrame(*A), EnuFrame(*to)
    z = [(120.0, -40.0), (121.1, -39.4), (122.3, -38.9)]
    x = np.array([122.3, 1.1, -38.9, 0.6])
    track = PersonTrack(KalmanState(x, np.eye(4), 10.0, 3), [9.0, 9.5, 10.0], z,
                        [np.eye(2)] * 3, "Person_01", frame_origin=A, up_m=up_m)
    moved = in_frame(track, to)
    lla = src.to_geodetic(np.array([[e, n, up_m] for e, n in z]))
    want = dst.from_geodetic(lla[:, 0], lla[:, 1], lla[:, 2])
    np.testing.assert_allclose(moved.z_enu, want[:, :2], atol=1e-3)
    np.testing.assert_allclose(moved.state.x[[0, 2]], want[-1, :2], atol=1e-3)
    assert moved.up_m == pytest.approx(want[-1, 2], abs=1e-3)
    flat = in_frame(replace(track, up_m=0.0), to)  # as if on the ellipsoid
    assert np.max(np.abs(np.subtract(flat.z_enu, want[:, :2]))) > 0.5


def _person_speeds(facts: list[Fact]) -> dict[str, float | None]:
    return {f.track_id: f.speed_kmh for f in facts if f.kind == "person"}


def test_a_recording_survives_its_map_being_replaced() -> None:
    windows = read_recording(SAMPLE).windows[:24]
    one, other = load_map(BUNDLED_MAP), load_map(BUNDLED_MAP, origin=B[:2])
    assert one.frame.origin == A and other.frame.origin == B
    cfg = win.GroundingConfig()
    base = win.RecordingState()
    swapped = win.RecordingState()
    n_speeds = 0
    for i, w in enumerate(windows):
        result, base = win.ground_window(one, w, base, cfg)
        # the second half on the replacement, through the records a store keeps
        result2, swapped = win.ground_window(one if i < 12 else other, w, swapped, cfg)
        swapped = decode_state(encode_state(swapped))
        want, got = _person_speeds(result.facts), _person_speeds(result2.facts)
        assert want.keys() == got.keys(), i
        for track, speed in want.items():
            if speed is not None:
                assert got[track] == pytest.approx(speed, abs=0.01), (i, track)
                n_speeds += i >= 12
        assert {(f.kind, f.track_id, f.osm_id) for f in result.facts if f.kind != "person"} \
            == {(f.kind, f.track_id, f.osm_id) for f in result2.facts if f.kind != "person"}
    assert n_speeds > 20
    assert {t.frame_origin for t in swapped.persons.values()} == {B}
    final = _person_speeds(state_facts(one, base, cfg, smoothed=True))
    assert final and _person_speeds(state_facts(other, swapped, cfg, smoothed=True)) \
        == pytest.approx(final, abs=0.01)
    # records still of the old frame are carried over where the facts are read, too
    half = win.RecordingState()
    for w in windows[:12]:
        _, half = win.ground_window(one, w, half, cfg)
    assert _person_speeds(state_facts(other, half, cfg, smoothed=True)) == pytest.approx(
        _person_speeds(state_facts(one, half, cfg, smoothed=True)), abs=0.01)
