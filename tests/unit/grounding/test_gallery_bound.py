"""The re-ID gallery holds the persons of the last ``reid_memory_s``, not of the whole
recording.

The gallery is one record per recording, read, decoded, encoded and written with
every window that has persons. Kept whole it grew by ~70 B per person for the
recording's life: 72 KB and 12 ms of decode and encode a window after 1,000 persons.
Identities that can no longer be matched (no embedding, unseen for ``reid_memory_s``)
are now dropped; a track of one that comes back keeps its person record's pseudonym.
What a window reports is unchanged, to the byte (the oracle: the same recordings
grounded with retirement switched off).
"""

from __future__ import annotations

import numpy as np
import pytest
from window_time import later

from pgg.demo import SAMPLE
from pgg.errors import InvalidInput
from pgg.grounding import window as win
from pgg.grounding.reid import Gallery, Identity, assign_many
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.schemas import Window
from pgg.sim import ScenarioConfig, read_recording, simulate


def _ident(name: str, emb: tuple[float, ...], last: float, track: str) -> Identity:
    return Identity(name, emb, 3, last - 1.0, last, track)


def test_retire_drops_what_cannot_be_matched_and_keeps_the_numbering() -> None:
    g = Gallery((_ident("Person_01", (), 10.0, "person:a"),
                 _ident("Person_02", (1.0, 0.0), 10.0, "person:b"),
                 _ident("Person_03", (), 500.0, "person:c")),
                {"person:a": "Person_01", "person:a2": "Person_01", "person:b": "Person_02",
                 "person:c": "Person_03"}, next_index=4)
    out = g.retire(100.0)
    # Person_01: no embedding, unseen since 10 s; Person_02 still has its embedding
    # (forget drops it first, when it is as old); Person_03 was seen after the horizon
    assert [i.pseudonym for i in out.identities] == ["Person_02", "Person_03"]
    assert dict(out.tracks) == {"person:b": "Person_02", "person:c": "Person_03"}
    assert out.next_index == 4
    assert g.retire(5.0) is g  # nothing that old
    gone = g.forget(100.0).retire(100.0)
    assert [i.pseudonym for i in gone.identities] == ["Person_03"]
    # a new track is Person_04, never a reused number
    names, after = assign_many(gone, [("person:d", None, 700.0)])
    assert names == ["Person_04"] and after.next_index == 5


def test_restore_binds_a_returning_track_to_its_pseudonym() -> None:
    g = Gallery((_ident("Person_03", (), 500.0, "person:c"),), {"person:c": "Person_03"}, 4)
    back = g.restore("person:a", "Person_01", 10.0)
    assert back.tracks["person:a"] == "Person_01"
    assert back.identity("Person_01") == Identity("Person_01", (), 0, 10.0, 10.0, "person:a")
    names, after = assign_many(back, [("person:a", [0.0, 1.0], 900.0)])
    assert names == ["Person_01"] and after.next_index == 4
    assert after.identity("Person_01").embedding == (0.0, 1.0)
    # a second track of a live identity is only bound
    both = back.restore("person:c2", "Person_03", 400.0)
    assert len(both.identities) == 2 and both.tracks["person:c2"] == "Person_03"
    with pytest.raises(InvalidInput, match="bound already"):
        back.restore("person:a", "Person_01", 10.0)


def _ground(windows: list[Window], retire: bool, monkeypatch: pytest.MonkeyPatch,
            ) -> tuple[list[list[str]], win.RecordingState]:
    osm_map = load_map(BUNDLED_MAP)
    with monkeypatch.context() as m:
        if not retire:
            m.setattr(Gallery, "retire", lambda self, horizon_s: self)
        state = win.RecordingState()
        out = []
        for w in windows:
            result, state = win.ground_window(osm_map, w, state)
            out.append([f.model_dump_json() for f in result.facts])
    return out, state


def test_tracks_back_after_the_memory_keep_their_pseudonyms(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The sample's second minute 700 s later (> reid_memory_s): its continuing tracks
    are those of persons whose identities were retired in between."""
    windows = read_recording(SAMPLE).windows
    gap = [*windows[:20], *(later(w, 700.0) for w in windows[20:])]
    kept, state_kept = _ground(gap, retire=False, monkeypatch=monkeypatch)
    pruned, state = _ground(gap, retire=True, monkeypatch=monkeypatch)
    assert pruned == kept
    assert state.gallery is not None and state_kept.gallery is not None
    assert len(state.gallery.identities) < len(state_kept.gallery.identities)
    assert state.n_persons == state_kept.n_persons
    # some track of the first minute was seen again after the gap, and kept its name
    first = {n for w in windows[:20] for f in w.frames for d in f.detections
             if d.label == "person" for n in [f"person:{d.track_id}"]}
    second = {n for w in windows[20:] for f in w.frames for d in f.detections
              if d.label == "person" for n in [f"person:{d.track_id}"]}
    back = first & second & set(state.persons)
    assert back
    for name in back:
        assert state.gallery.tracks[name] == state.persons[name].pseudonym


def test_a_long_recording_keeps_a_bounded_gallery(monkeypatch: pytest.MonkeyPatch) -> None:
    osm_map = load_map(BUNDLED_MAP)
    windows = simulate(osm_map, ScenarioConfig(), seed=7, minutes=11.0).windows
    kept, state_kept = _ground(windows, retire=False, monkeypatch=monkeypatch)
    pruned, state = _ground(windows, retire=True, monkeypatch=monkeypatch)
    assert pruned == kept
    assert state.n_persons == state_kept.n_persons > 60
    assert state.gallery is not None and state_kept.gallery is not None
    # only persons seen within reid_memory_s (600 s) of the last window with persons
    # (where the gallery was last updated) are kept
    t_last = max(f.t_s for w in windows for f in w.frames
                 if any(d.label == "person" for d in f.detections))
    horizon = t_last - win.GroundingConfig().reid_memory_s - (windows[0].t_end_s
                                                              - windows[0].t_start_s)
    assert all(i.last_t_s >= horizon for i in state.gallery.identities)
    assert any(i.last_t_s < horizon for i in state_kept.gallery.identities)
    assert len(state.gallery.identities) < len(state_kept.gallery.identities)
    assert len(state.gallery.to_bytes()) < len(state_kept.gallery.to_bytes())
    assert np.all(np.diff([int(i.pseudonym.split("_")[1])
                           for i in state.gallery.identities]) > 0)
