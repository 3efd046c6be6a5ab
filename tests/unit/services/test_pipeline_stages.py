"""Pipeline stages: limits, wire records, remote error mapping, local == remote (in-process),
records passed through the gateway byte for byte and checked on the way back."""

from __future__ import annotations

import asyncio
import base64
import dataclasses
import json
from collections.abc import Callable
from typing import Any

import httpx
import pytest
from fastapi import FastAPI
from svc_helpers import AppClient

from pgg.errors import (
    Conflict,
    InvalidInput,
    NotFound,
    PggError,
    UpstreamUnavailable,
    mapping_for,
)
from pgg.grounding.window import GALLERY, TRACKER_PREFIX, touched_tracks
from pgg.osm.map import OsmMap
from pgg.pipeline import (
    LocalGrounding,
    Pipeline,
    RemoteAugmentation,
    RemoteGrounding,
    RemotePerception,
    RemoteStage,
    WindowLimits,
    check_limits,
    recording_key,
    records_from_wire,
    records_to_wire,
)
from pgg.schemas import EncodedImage, FrameImages, Window
from pgg.state import MemoryStore
from pgg.state.records import META, PERSON_PREFIX, CorruptRecord
from pgg.state.store import VersionConflict
from services.augmentation.app import create_app as augmentation_app
from services.common.problems import field_path, slug
from services.grounding.app import create_app as grounding_app
from services.perception.app import create_app as perception_app


@pytest.mark.parametrize(("loc", "path"), [
    (("body", "frames", 2, "pose", "lat_deg"), "frames[2].pose.lat_deg"),
    (("query", "format"), "format"),
    (("body",), "body"),
    (("camera", "distortion", 0), "camera.distortion[0]"),
])
def test_field_path(loc: tuple[int | str, ...], path: str) -> None:
    assert field_path(loc) == path


def test_slug() -> None:
    assert slug("upstream unavailable") == "upstream-unavailable"


def test_limits_pass_at_the_limit(walk: list[Window]) -> None:
    w = walk[0]
    most = max(len(f.detections) for f in w.frames)
    check_limits(w, WindowLimits(len(w.frames), most, w.camera.width_px * w.camera.height_px))
    with pytest.raises(InvalidInput, match="PGG_MAX_FRAMES"):
        check_limits(w, WindowLimits(max_frames=len(w.frames) - 1))


def test_records_wire_round_trip_and_bad_base64() -> None:
    records = {"_meta": b"\x00\x01\xff", "person:p1": bytes(range(256))}
    assert records_from_wire(records_to_wire(records)) == records
    with pytest.raises(InvalidInput) as info:
        records_from_wire({"x": "not base64!"})
    assert info.value.field == "records.x"


@pytest.mark.parametrize(("status", "body", "cls", "field"), [
    (422, {"detail": "frames[0].t_s: bad", "field": "frames[0].t_s"}, InvalidInput,
     "frames[0].t_s"),
    (404, {"detail": "gone"}, NotFound, None),
    (409, {"detail": "late"}, Conflict, None),
    (503, {"detail": "down"}, UpstreamUnavailable, None),
    (500, {"detail": "boom"}, PggError, None),
])
def test_remote_problem_maps_back_to_the_pgg_error(status: int, body: dict[str, str],
                                                   cls: type[PggError],
                                                   field: str | None) -> None:
    transport = httpx.MockTransport(lambda req: httpx.Response(status, json=body))
    stage = RemoteStage("grounding", "http://stage", transport=transport)
    with pytest.raises(PggError) as info:
        asyncio.run(stage.call("GET", "/healthz"))
    assert type(info.value) is cls
    if field is not None:
        assert isinstance(info.value, InvalidInput)
        assert info.value.field == field and info.value.reason == "bad"


def test_unreachable_stage_is_upstream_unavailable() -> None:
    def refuse(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("connection refused", request=request)

    stage = RemoteStage("perception", "http://stage", transport=httpx.MockTransport(refuse))
    with pytest.raises(UpstreamUnavailable, match="perception stage at http://stage"):
        asyncio.run(stage.call("GET", "/healthz"))


@pytest.mark.parametrize("described", [True, False])
def test_augmentation_request_leaves_out_detections(walk: list[Window],
                                                    described: bool) -> None:
    """The augmentation stage gets the window without detections and LiDAR, and
    without images unless it has to describe the window itself (no description)."""
    w = _with_images(walk)[0].model_copy(
        update={"description": "A person walks." if described else None})
    sent: list[dict[str, Any]] = []

    def answer(request: httpx.Request) -> httpx.Response:
        sent.append(json.loads(request.content))
        assert request.headers["content-type"] == "application/json"
        return httpx.Response(200, json={"description": "ok"})

    stage = RemoteAugmentation("http://a", transport=httpx.MockTransport(answer))
    out = asyncio.run(stage.augment(w, [], {"car": 2}))
    assert out.description == "ok"
    body = sent[0]
    assert body["counts"] == {"car": 2} and body["facts"] == []
    frames = body["window"]["frames"]
    assert [f["t_s"] for f in frames] == [f.t_s for f in w.frames]
    assert [f["pose"] for f in frames] == [f.pose.model_dump() for f in w.frames]
    assert not any("detections" in f or "lidar" in f for f in frames)
    assert ("images" in frames[0]) is (not described)
    assert body["window"]["description"] == w.description
    # what the service reads: the window as sent, detections and LiDAR empty
    slim = Window.model_validate(body["window"])
    assert all(not f.detections and f.lidar is None for f in slim.frames)
    assert (slim.frames[0].images == w.frames[0].images) is (not described)


def _with_images(walk: list[Window]) -> list[Window]:
    """The walk with a (black) left image on each window's first frame, whose persons
    lose their depth: perception then places them on the ground plane (the camera
    mounted 1.2 m above the body origin, which is on the ground)."""
    import cv2
    import numpy as np

    cam = walk[0].camera
    ok, png = cv2.imencode(".png", np.zeros((cam.height_px, cam.width_px, 3), np.uint8))
    assert ok
    out = []
    for w in walk:
        first = w.frames[0]
        dets = [d.model_copy(update={"depth_m": None}) if d.label == "person" else d
                for d in first.detections]
        images = FrameImages(left=EncodedImage(data=png.tobytes()))
        frame = first.model_copy(update={"detections": dets, "images": images})
        mount = w.camera.body_from_camera.model_copy(update={"translation_m": (0.0, 0.0, 1.2)})
        camera = w.camera.model_copy(update={"body_from_camera": mount})
        out.append(w.model_copy(update={"frames": [frame, *w.frames[1:]], "camera": camera}))
    return out


@pytest.mark.parametrize("images", [False, True])
def test_local_and_remote_stages_agree_in_process(
        make_client: Callable[[FastAPI], AppClient], vaduz: OsmMap,
        walk: list[Window], images: bool) -> None:
    """The stage services over ASGI give the same results as the in-process stages
    (with images too: remote perception returns what local perception makes)."""
    if images:
        walk = _with_images(walk)
        assert any(d.depth_m is None for d in walk[0].frames[0].detections)
        from pgg.perception.stage import perceive_window
        seen = perceive_window(walk[0]).frames[0].detections
        assert all(d.depth_m is not None and d.point_px is not None
                   for d in seen if d.label == "person")
    g = make_client(grounding_app())
    p = make_client(perception_app())
    a = make_client(augmentation_app())

    async def run(remote: bool) -> tuple[list[str], str, str]:
        def t(c: AppClient) -> httpx.ASGITransport:
            return httpx.ASGITransport(app=c.app)

        if remote:
            pipe = Pipeline(MemoryStore(), RemoteGrounding("http://g", transport=t(g)),
                            perception=RemotePerception("http://p", transport=t(p)),
                            augmentation=RemoteAugmentation("http://a", transport=t(a)))
        else:
            pipe = Pipeline(MemoryStore(), LocalGrounding(vaduz))
        out = []
        for w in walk:
            res = await pipe.process(w)
            out.append(res.model_copy(update={"timings_ms": {}}).model_dump_json())
        key = recording_key(walk[0].robot_id, walk[0].recording_id)
        final = (await pipe.finalize(key)).model_dump_json()
        tracks = (await pipe.tracks(key)).model_dump_json()
        await pipe.close()
        return out, final, tracks

    # The stage apps' lifespans run on their clients' loops; the ASGI calls below run
    # on this one, which is fine: the stages hold no loop-bound state.
    assert g.app.state.stage is not None
    assert asyncio.run(run(remote=True)) == asyncio.run(run(remote=False))


def _without_track_ids(window: Window) -> Window:
    """The window as a robot without a tracker sends it: the gateway then reads the
    stored trackers and, in a second read, the tracks they may continue."""
    frames = [f.model_copy(update={"detections": [d.model_copy(update={"track_id": None})
                                                  for d in f.detections]})
              for f in window.frames]
    return window.model_copy(update={"frames": frames})


@pytest.mark.parametrize("track_ids", [True, False])
def test_remote_grounding_stores_the_local_record_bytes(
        make_client: Callable[[FastAPI], AppClient], vaduz: OsmMap, walk: list[Window],
        track_ids: bool) -> None:
    """The gateway passes the records between the store and the grounding service
    undecoded; what it stores is byte for byte what the in-process stage stores."""
    windows = walk if track_ids else [_without_track_ids(w) for w in walk]
    g = make_client(grounding_app())
    key = recording_key(walk[0].robot_id, walk[0].recording_id)

    async def run(remote: bool) -> dict[str, bytes]:
        grounding = (RemoteGrounding("http://g", transport=httpx.ASGITransport(app=g.app))
                     if remote else LocalGrounding(vaduz))
        pipe = Pipeline(MemoryStore(), grounding)
        for w in windows:
            assert not (await pipe.submit(w)).duplicate
        stored = await pipe.store.tracks(key)
        await pipe.close()
        return stored

    local = asyncio.run(run(remote=False))
    assert asyncio.run(run(remote=True)) == local
    kinds = {n.split(":", 1)[0] for n in local}
    assert {META, GALLERY, "person", "building", "path"} <= kinds
    assert (f"{TRACKER_PREFIX}person" in local) is not track_ids


def _first(records: dict[str, str], prefix: str) -> str:
    return next(n for n in sorted(records) if n.startswith(prefix))


def _truncate_person(records: dict[str, str]) -> None:
    name = _first(records, PERSON_PREFIX)
    records[name] = base64.b64encode(base64.b64decode(records[name])[:-8]).decode()


def _meta_format_3(records: dict[str, str]) -> None:
    records[META] = base64.b64encode(b"\x03" + base64.b64decode(records[META])[1:]).decode()


def _flip_gallery_byte(records: dict[str, str]) -> None:
    raw = bytearray(base64.b64decode(records[GALLERY]))
    raw[10] ^= 0xFF
    records[GALLERY] = base64.b64encode(bytes(raw)).decode()


def _drop_meta(records: dict[str, str]) -> None:
    del records[META]


def _meta_not_base64(records: dict[str, str]) -> None:
    records[META] = "not base64!"


@pytest.mark.parametrize(("corrupt", "match"), [
    (_truncate_person, r"state record 'person:\S+' does not decode: person: "),
    (_meta_format_3, r"state record '_meta' does not decode: _meta: expected 28 bytes of "
                     r"version 2 or 20 of version 1"),
    (_flip_gallery_byte, r"state record '_gallery' does not decode: .*checksum mismatch"),
    (_drop_meta, r"the state records lack '_meta'"),
    (_meta_not_base64, r"records\._meta: not valid base64"),
])
def test_corrupt_records_from_the_grounding_service_are_rejected_and_nothing_is_stored(
        make_client: Callable[[FastAPI], AppClient], walk: list[Window],
        corrupt: Callable[[dict[str, str]], None], match: str) -> None:
    g = make_client(grounding_app())
    inner = httpx.ASGITransport(app=g.app)

    async def corrupting(request: httpx.Request) -> httpx.Response:
        resp = await inner.handle_async_request(request)
        body = json.loads(await resp.aread())
        if request.url.path == "/v1/ground":
            corrupt(body["records"])
        return httpx.Response(resp.status_code, json=body)

    store = MemoryStore()
    key = recording_key(walk[0].robot_id, walk[0].recording_id)
    healthy = Pipeline(store, RemoteGrounding("http://g", transport=inner))
    broken = Pipeline(store, RemoteGrounding("http://g",
                                             transport=httpx.MockTransport(corrupting)))

    async def scenario() -> None:
        await healthy.submit(walk[0])
        before = await store.tracks(key)
        names = sorted({*before, *touched_tracks(walk[1])})
        versions = (await store.read(key, walk[1].window_id, names)).versions
        with pytest.raises(PggError, match=match) as info:
            await broken.submit(walk[1])
        assert type(info.value) is PggError  # a 500, not the caller's 422
        assert info.value.message.startswith("grounding stage at http://g returned bad state "
                                             "records: ")
        after = await store.read(key, walk[1].window_id, names)
        assert await store.tracks(key) == before
        assert after.versions == versions and after.cached_result is None
        assert not (await healthy.submit(walk[1])).duplicate  # the window was not applied
        await healthy.grounding.close()
        await broken.grounding.close()

    asyncio.run(scenario())


def test_corrupt_stored_records_are_a_500_with_a_remote_stage_as_with_a_local_one(
        make_client: Callable[[FastAPI], AppClient], walk: list[Window],
        vaduz: OsmMap) -> None:
    """The grounding service answers 422 at ``records.<name>`` for a record it cannot
    decode (its caller's input); the gateway that sent it from its own store reports
    the corrupt record, as its in-process stage does, not an invalid window."""
    g = make_client(grounding_app())
    inner = httpx.ASGITransport(app=g.app)

    async def scenario(grounding: Any) -> CorruptRecord:
        store = MemoryStore()
        key = recording_key(walk[0].robot_id, walk[0].recording_id)
        pipe = Pipeline(store, grounding)
        await pipe.submit(walk[0])
        records = await store.tracks(key)
        name = _first({n: "" for n in records}, PERSON_PREFIX)
        records[name] = records[name][:-8]  # truncated in the store
        await store.erase(key)
        snap = await store.read(key, "seed", sorted(records))
        await store.commit(key, "seed", walk[0].seq, snap.versions, records, b"{}")
        with pytest.raises(CorruptRecord) as info:
            await pipe.submit(walk[1])
        assert info.value.name == name
        return info.value

    local = asyncio.run(scenario(LocalGrounding(vaduz)))
    remote = asyncio.run(scenario(RemoteGrounding("http://g", transport=inner)))
    assert mapping_for(remote).http_status == mapping_for(local).http_status == 500
    assert remote.message.startswith("state record 'person:")


def test_the_skipped_counts_are_the_committed_attempts(walk: list[Window],
                                                       vaduz: OsmMap) -> None:
    """A commit that loses a race is grounded again; what ``/metrics`` counts as
    skipped is the attempt that was stored, not the sum of both."""
    class RacyStore(MemoryStore):
        lost = False

        async def commit(self, *args: Any, **kw: Any) -> Any:
            if not self.lost:
                self.lost = True
                return VersionConflict(names=())
            return await super().commit(*args, **kw)

    class Counting(LocalGrounding):
        calls = 0

        async def ground_records(self, *args: Any, **kw: Any) -> Any:
            result, records = await super().ground_records(*args, **kw)
            self.calls += 1
            result = dataclasses.replace(result, skipped={**result.skipped,
                                                          f"attempt_{self.calls}": 1})
            return result, records

    grounding = Counting(vaduz)
    pipe = Pipeline(RacyStore(), grounding)
    done = asyncio.run(pipe.submit(walk[0]))
    assert grounding.calls == 2
    assert dict(done.skipped) == done.result.skipped
    assert "attempt_2" in done.skipped and "attempt_1" not in done.skipped
