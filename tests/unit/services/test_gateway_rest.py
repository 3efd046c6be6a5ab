"""The gateway REST API in-process: results, exactly-once, every bad path as problem+json."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import httpx
import pytest
from fastapi import FastAPI
from svc_helpers import AppClient
from window_time import later

from pgg.osm.load import BUNDLED_MAP
from pgg.schemas import Window
from services.gateway.app import create_app
from services.gateway.settings import GatewaySettings

Make = Callable[[FastAPI], AppClient]
PROBLEM_KEYS = {"type", "title", "status", "detail", "instance"}


def _body(window: Window, **changes: Any) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(window.model_dump_json())
    data.update(changes)
    return data


def _problem(resp: Any, status: int, field: str | None = None) -> dict[str, Any]:
    assert resp.status_code == status, resp.text
    assert resp.headers["content-type"].startswith("application/problem+json")
    body: dict[str, Any] = resp.json()
    assert set(body) >= PROBLEM_KEYS
    assert body["status"] == status and body["type"].startswith("urn:pgg:problem:")
    if field is not None:
        assert body["field"] == field, body
        assert field in body["detail"]
    return body


@pytest.fixture
def api(make_client: Make) -> AppClient:
    return make_client(create_app(GatewaySettings()))


def test_every_accepted_recording_can_be_read_and_erased(api: AppClient,
                                                          walk: list[Window]) -> None:
    """Ids the REST paths can name: spaces and unicode are fine (percent-encoded); a
    '/' is refused when the window comes, since its recording could never be erased."""
    from urllib.parse import quote

    for robot, recording in (("robot 1", "run ä"), ("r:x", "a%2Fb")):
        body = _body(walk[0], robot_id=robot, recording_id=recording)
        assert api.post("/v1/windows", json=body).status_code == 200
        path = f"/v1/recordings/{quote(robot, safe='')}/{quote(recording, safe='')}"
        assert api.get(path + "/tracks").status_code == 200
        assert api.request("DELETE", path).status_code == 200
        assert api.get(path + "/tracks").status_code == 404
    refused = api.post("/v1/windows", json=_body(walk[0], robot_id="fleet/7"))
    _problem(refused, 422, "robot_id")


def test_window_returns_grounded_facts(api: AppClient, walk: list[Window]) -> None:
    resp = api.post("/v1/windows", json=_body(walk[0]))
    assert resp.status_code == 200, resp.text
    out = resp.json()
    assert out["window_id"] == walk[0].window_id and out["description"]
    building = next(f for f in out["facts"] if f["kind"] == "building" and f["osm_id"])
    assert building["osm_id"].startswith(("way/", "relation/"))
    assert 0.0 <= building["probability"] <= 1.0 and building["evidence"]
    assert {"perception", "grounding", "augmentation", "total"} <= set(out["timings_ms"])
    assert resp.headers["x-pgg-duplicate"] == "false"


def test_duplicate_window_gets_the_same_result(api: AppClient, walk: list[Window]) -> None:
    first = api.post("/v1/windows", json=_body(walk[0]))
    again = api.post("/v1/windows", json=_body(walk[0]))
    assert again.status_code == 200 and again.content == first.content
    assert again.headers["x-pgg-duplicate"] == "true"


def test_another_window_under_an_applied_window_id_is_409(api: AppClient,
                                                          walk: list[Window]) -> None:
    first = api.post("/v1/windows", json=_body(walk[0]))
    reused = _body(walk[1])
    reused["window_id"] = walk[0].window_id
    body = _problem(api.post("/v1/windows", json=reused), 409)
    assert f"seq {walk[0].seq}, not {walk[1].seq}" in body["detail"]
    again = api.post("/v1/windows", json=_body(walk[0]))
    assert again.content == first.content and again.headers["x-pgg-duplicate"] == "true"


def test_late_window_is_409(api: AppClient, walk: list[Window]) -> None:
    assert api.post("/v1/windows", json=_body(walk[1])).status_code == 200
    late = api.post("/v1/windows", json=_body(walk[0]))
    body = _problem(late, 409)
    assert "late windows are rejected" in body["detail"]
    assert body["title"] == "conflict"


def test_a_window_from_the_recordings_past_is_422_and_changes_nothing(
        api: AppClient, walk: list[Window]) -> None:
    """A next seq whose clock went back (a reset clock, an old window re-sent under a
    new id, overlapping windows) would count its observations twice or out of order."""
    for w in walk[:2]:
        assert api.post("/v1/windows", json=_body(w)).status_code == 200
    path = f"/v1/recordings/{walk[0].robot_id}/{walk[0].recording_id}/tracks"
    before = api.get(path).content
    # walk[2] under the clock of walk[0]: seq in order, times 6 s back
    back = _body(later(walk[2], walk[0].t_start_s - walk[2].t_start_s))
    body = _problem(api.post("/v1/windows", json=back), 422, "frames[0].t_s")
    last = walk[1].frames[-1].t_s
    assert f"precedes the recording's last applied frame at {last} s" in body["detail"]
    # overlapping the last window by half of it is refused the same way
    half = (walk[1].t_end_s - walk[1].t_start_s) / 2
    overlap = later(walk[2], walk[1].t_start_s + half - walk[2].t_start_s)
    _problem(api.post("/v1/windows", json=_body(overlap)), 422, "frames[0].t_s")
    assert api.get(path).content == before
    # a window that starts on the last applied frame (a shared boundary frame) is applied
    shared = _body(later(walk[2], last - walk[2].frames[0].t_s))
    assert api.post("/v1/windows", json=shared).status_code == 200
    assert api.get(path).json()["windows_applied"] == 3


@pytest.mark.parametrize(("mutate", "field"), [
    (lambda d: d["frames"][2]["pose"].update(lat_deg=91.0), "frames[2].pose.lat_deg"),
    (lambda d: d["frames"][0]["detections"][0].update(label="ufo"),
     "frames[0].detections[0].label"),
    (lambda d: d.pop("robot_id"), "robot_id"),
    (lambda d: d.update(colour="red"), "colour"),
    (lambda d: d["camera"].update(fx_px=-1.0), "camera.fx_px"),
    (lambda d: d.update(seq=-1), "seq"),
    (lambda d: d["frames"][3].update(t_s=d["t_end_s"] + 60.0), "frames[3].t_s"),
    (lambda d: d.update(t_end_s=d["t_start_s"] - 1.0), "t_end_s"),
    (lambda d: d.update(recording_id="a{b}"), "recording_id"),
    (lambda d: d["frames"][0]["detections"][0].update(bbox_xyxy_px=[-500, -500, -400, -400]),
     "frames[0].detections[0].bbox_xyxy_px"),
])
def test_invalid_window_names_the_field(api: AppClient, walk: list[Window],
                                        mutate: Callable[[dict[str, Any]], Any],
                                        field: str) -> None:
    data = _body(walk[0])
    mutate(data)
    _problem(api.post("/v1/windows", json=data), 422, field)


def test_malformed_json_is_422_on_body(api: AppClient) -> None:
    resp = api.post("/v1/windows", content=b"{not json",
                    headers={"content-type": "application/json"})
    _problem(resp, 422, "body")


@pytest.mark.parametrize(("settings", "field", "limit"), [
    ({"max_frames": 3}, "frames", "PGG_MAX_FRAMES=3"),
    ({"max_detections_per_frame": 0 + 1}, "frames[0].detections",
     "PGG_MAX_DETECTIONS_PER_FRAME=1"),
    ({"max_image_px": 1000}, "camera", "PGG_MAX_IMAGE_PX=1000"),
])
def test_window_limits_are_422_naming_the_limit(make_client: Make, walk: list[Window],
                                                settings: dict[str, int], field: str,
                                                limit: str) -> None:
    api = make_client(create_app(GatewaySettings(**settings)))  # type: ignore[arg-type]
    window = walk[0]
    if "max_detections_per_frame" in settings:  # make frame 0 carry two detections
        dets = [d for f in window.frames for d in f.detections][:2]
        frames = [window.frames[0].model_copy(update={"detections": dets}),
                  *window.frames[1:]]
        window = window.model_copy(update={"frames": frames})
    body = _problem(api.post("/v1/windows", json=_body(window)), 422, field)
    assert limit in body["detail"] and body["limit"] == limit.split("=")[0]


@pytest.mark.parametrize("chunked", [False, True])
def test_body_over_limit_is_413(make_client: Make, walk: list[Window], chunked: bool) -> None:
    api = make_client(create_app(GatewaySettings(max_body_bytes=1000)))
    raw = walk[0].model_dump_json().encode()

    async def chunks() -> Any:  # no content-length: the running count must trip
        yield raw[:600]
        yield raw[600:]

    content: Any = chunks() if chunked else raw
    resp = api.post("/v1/windows", content=content,
                    headers={"content-type": "application/json"})
    body = _problem(resp, 413, "body")
    assert body["limit"] == "PGG_MAX_BODY_BYTES" and "PGG_MAX_BODY_BYTES=1000" in body["detail"]


@pytest.mark.parametrize(("method", "path"), [
    ("POST", "/v1/recordings/robot-x/rec-y/finalize"),
    ("GET", "/v1/recordings/robot-x/rec-y/tracks"),
    ("DELETE", "/v1/recordings/robot-x/rec-y"),
])
def test_unknown_recording_is_404(api: AppClient, method: str, path: str) -> None:
    body = _problem(api.request(method, path), 404)
    assert "robot-x/rec-y" in body["detail"] and body["instance"] == path


def test_bad_recording_id_in_path_is_422(api: AppClient) -> None:
    _problem(api.get("/v1/recordings/r%7Bx/rec/tracks"), 422, "robot_id")
    _problem(api.get("/v1/recordings/r/a%C2%85b/tracks"), 422, "recording_id")  # C1 NEL


@pytest.mark.parametrize(("ids", "field", "reason"), [
    ({"robot_id": "a\x85b"}, "robot_id", "control characters, got U+0085"),
    ({"recording_id": "\x9b"}, "recording_id", "control characters, got U+009B"),
    ({"robot_id": "a\x7fb"}, "robot_id", "control characters, got U+007F"),
    ({"robot_id": "."}, "robot_id", "dot segment"),
    ({"recording_id": ".."}, "recording_id", "dot segment"),
])
def test_a_window_under_ids_no_route_can_name_is_422(api: AppClient, walk: list[Window],
                                                     ids: dict[str, str], field: str,
                                                     reason: str) -> None:
    """C1 control characters are control characters; "." and ".." are resolved away by
    URL clients (``DELETE /v1/recordings/../rec`` reaches ``/v1/rec``), so such a
    recording could never be read or erased."""
    body = _problem(api.post("/v1/windows", json=_body(walk[0], **ids)), 422, field)
    assert reason in body["detail"]


def test_unknown_route_and_method_are_problems(api: AppClient) -> None:
    _problem(api.get("/v1/nope"), 404)
    _problem(api.request("GET", "/v1/windows"), 405)


def test_recording_lifecycle(api: AppClient, walk: list[Window]) -> None:
    for w in walk:
        assert api.post("/v1/windows", json=_body(w)).status_code == 200
    base = f"/v1/recordings/{walk[0].robot_id}/{walk[0].recording_id}"
    tracks = api.get(f"{base}/tracks").json()
    assert tracks["windows_applied"] == len(walk) and tracks["n_persons"] == 1
    assert {f["kind"] for f in tracks["tracks"]} >= {"building", "path", "person"}
    final = api.post(f"{base}/finalize").json()
    assert [s["track_id"] for s in final["speeds"]] == ["Person_01"]
    assert 3.0 < final["speeds"][0]["speed_kmh"] < 7.0  # the walk's person: 5 km/h
    assert any(m["kind"] == "path" and m["track_id"] == "robot" for m in final["matches"])
    erased = api.request("DELETE", base).json()
    assert erased["deleted_keys"] > 0
    _problem(api.get(f"{base}/tracks"), 404)


def test_map_replace_and_bad_uploads(make_client: Make) -> None:
    api = make_client(create_app(GatewaySettings(max_map_bytes=2_000_000)))
    before = api.get("/v1/maps").json()
    assert before["buildings"] > 100
    bad = api.request("PUT", "/v1/maps", params={"format": "osm"}, content=b"<osm><broken")
    _problem(bad, 422, "map")
    assert api.get("/v1/maps").json() == before  # the old map stays
    _problem(api.request("PUT", "/v1/maps", params={"format": "shp"}, content=b"x"), 422,
             "format")
    _problem(api.request("PUT", "/v1/maps", content=b"x"), 422, "format")  # missing
    big = api.request("PUT", "/v1/maps", params={"format": "osm"}, content=b" " * 2_000_001)
    assert _problem(big, 413)["limit"] == "PGG_MAX_MAP_BYTES"
    ok = api.request("PUT", "/v1/maps", params={"format": "osm.gz"},
                     content=BUNDLED_MAP.read_bytes())
    assert ok.status_code == 200, ok.text
    assert ok.json()["buildings"] == before["buildings"]
    assert ok.json()["loaded_at_unix_s"] >= before["loaded_at_unix_s"]


_BAD_COORDINATE = (b'<osm version="0.6"><node id="1" lat="abc" lon="9.5"/>'
                   b'<node id="2" lat="47.1" lon="9.5001"/><node id="3" lat="47.1001" '
                   b'lon="9.5001"/><way id="1"><nd ref="1"/><nd ref="2"/><nd ref="3"/>'
                   b'<nd ref="1"/><tag k="building" v="yes"/></way></osm>')


@pytest.mark.parametrize(("fmt", "content", "reason"), [
    ("osm", _BAD_COORDINATE, "wrong format for coordinate: 'abc'"),
    ("osm", _BAD_COORDINATE.replace(b'"abc"', b'"1e400"'), "lat='1e400'"),
    ("geojson", b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
    ("geojson", b"[]", "expected a FeatureCollection or a Feature object"),
])
def test_a_malformed_map_upload_is_422_at_map(api: AppClient, fmt: str, content: bytes,
                                              reason: str) -> None:
    """Not a 500: a malformed coordinate or JSON document is the uploader's error."""
    before = api.get("/v1/maps").json()
    body = _problem(api.request("PUT", "/v1/maps", params={"format": fmt}, content=content),
                    422, "map")
    assert reason in body["detail"]
    assert api.get("/v1/maps").json() == before


def test_the_map_limit_holds_under_a_root_path(make_client: Make) -> None:
    """Behind a proxy that mounts the API under a prefix (uvicorn --root-path), a map
    upload is held to PGG_MAX_MAP_BYTES, not to the smaller window body limit."""
    size = len(BUNDLED_MAP.read_bytes())
    api = make_client(create_app(GatewaySettings(max_body_bytes=size // 2,
                                                 max_map_bytes=size + 10)))

    async def put(content: bytes) -> httpx.Response:
        transport = httpx.ASGITransport(app=api.app, root_path="/pgg")
        async with httpx.AsyncClient(transport=transport, base_url="http://t") as client:
            return await client.put("/pgg/v1/maps", params={"format": "osm.gz"},
                                    content=content)

    ok = api.run(put(BUNDLED_MAP.read_bytes()))
    assert ok.status_code == 200, ok.text
    over = api.run(put(b" " * (size + 11)))
    assert _problem(over, 413)["limit"] == "PGG_MAX_MAP_BYTES"


def test_health_ready_and_metrics(api: AppClient, walk: list[Window]) -> None:
    assert api.get("/healthz").json()["status"] == "ok"
    ready = api.get("/readyz").json()
    assert ready["status"] == "ready" and set(ready["checks"]) == {
        "state_store", "perception", "grounding", "augmentation"}
    api.post("/v1/windows", json=_body(walk[0]))
    api.post("/v1/windows", json=_body(walk[0]))
    api.post("/v1/windows", json={"robot_id": "r"})
    text = api.get("/metrics").text
    assert 'pgg_windows_total{outcome="applied"} 1.0' in text
    assert 'pgg_windows_total{outcome="duplicate"} 1.0' in text
    assert 'route="/v1/windows"' in text and "pgg_http_request_duration_seconds_bucket" in text
    assert 'pgg_errors_total{service="gateway",type="invalid-input"} 1.0' in text
    assert 'pgg_state_store_seconds_count{op="commit"} 1.0' in text
    assert ('pgg_augmentations_total{baseline="robot",fallback="disabled",path="template"} 1.0'
            in text)  # the duplicate is not counted again


def test_llm_failures_show_in_the_metrics(make_client: Make, walk: list[Window]) -> None:
    """An LLM that cannot be reached costs no window, and /metrics says why the template
    answered (before, nothing in /metrics told an LLM outage from a healthy LLM)."""
    api = make_client(create_app(GatewaySettings(llm_url="http://127.0.0.1:9")))
    done = api.post("/v1/windows", json=_body(walk[0]))
    assert done.status_code == 200, done.text
    report = done.json()["augmentation"]
    assert report["path"] == "template" and report["reason"].startswith("UpstreamUnavailable")
    text = api.get("/metrics").text
    assert ('pgg_augmentations_total{baseline="robot",fallback="unavailable",path="template"} '
            '1.0') in text


def test_readyz_fails_when_a_remote_stage_is_down(make_client: Make) -> None:
    settings = GatewaySettings(augmentation_url="http://127.0.0.1:9", stage_timeout_s=0.5)
    body = _problem(make_client(create_app(settings)).get("/readyz"), 503)
    assert "augmentation" in body["detail"] and body["title"] == "upstream unavailable"


def test_remote_stage_down_fails_window_with_503(make_client: Make,
                                                  walk: list[Window]) -> None:
    settings = GatewaySettings(augmentation_url="http://127.0.0.1:9", stage_timeout_s=0.5)
    api = make_client(create_app(settings))
    body = _problem(api.post("/v1/windows", json=_body(walk[0])), 503)
    assert "augmentation stage" in body["detail"]
    # Nothing was committed: a retry once the stage is back is a first application.
    assert api.get(f"/v1/recordings/{walk[0].robot_id}/{walk[0].recording_id}/tracks"
                   ).status_code == 404


def _with_left_image(window: Window, data: str) -> dict[str, Any]:
    body = _body(window)
    body["frames"][1]["images"] = {"left": {"data": data}}
    return body


def test_a_corrupt_image_is_422_naming_frame_and_camera(api: AppClient,
                                                       walk: list[Window]) -> None:
    import base64
    body = _problem(api.post("/v1/windows", json=_with_left_image(
        walk[0], base64.b64encode(b"\xff\xd8\xff\xe0 truncated").decode())), 422,
        "frames[1].images.left")
    assert "decodable" in body["detail"]
    # Not base64 at all: the schema says so, naming the data field.
    _problem(api.post("/v1/windows", json=_with_left_image(walk[0], "%%%")), 422,
             "frames[1].images.left.data")
    # Nothing was stored: the same window id without the image is applied normally.
    ok = api.post("/v1/windows", json=_body(walk[0]))
    assert ok.status_code == 200 and ok.headers.get("x-pgg-duplicate") != "true"


def test_image_bytes_over_the_limit_are_422_naming_the_limit(make_client: Make,
                                                            walk: list[Window]) -> None:
    import base64
    api = make_client(create_app(GatewaySettings(max_image_bytes=100)))
    body = _problem(api.post("/v1/windows", json=_with_left_image(
        walk[0], base64.b64encode(b"x" * 101).decode())), 422, "frames[1].images.left")
    assert "PGG_MAX_IMAGE_BYTES=100" in body["detail"] and body["limit"] == "PGG_MAX_IMAGE_BYTES"


def test_a_remote_augmentation_stage_is_waited_for_up_to_its_deadlines(
        make_client: Make, walk: list[Window]) -> None:
    """The augmentation service answers with the template at its LLM deadline; the gateway
    must wait that long, not only its stage timeout (a slow LLM made every window a 503
    at 10 s while the stage would have answered at 60 s)."""
    import socket
    import threading
    import time

    answer = json.dumps({"description": "The robot moves.", "report": {
        "path": "template", "reason": "LLM exceeded the 1 s deadline"}}).encode()
    listener = socket.create_server(("127.0.0.1", 0))
    port = listener.getsockname()[1]

    def serve() -> None:  # one slow augmentation answer per connection
        while True:
            try:
                conn, _ = listener.accept()
            except OSError:
                return
            with conn:
                data = b""
                while b"\r\n\r\n" not in data:
                    data += conn.recv(65536)
                head, _, body = data.partition(b"\r\n\r\n")
                length = int(next(line.split(b":")[1] for line in head.split(b"\r\n")
                                  if line.lower().startswith(b"content-length")))
                while len(body) < length:
                    body += conn.recv(65536)
                time.sleep(1.0)  # the LLM deadline passing in the stage
                conn.sendall(b"HTTP/1.1 200 OK\r\ncontent-type: application/json\r\n"
                             b"content-length: %d\r\nconnection: close\r\n\r\n" % len(answer)
                             + answer)

    threading.Thread(target=serve, daemon=True).start()
    try:
        settings = GatewaySettings(augmentation_url=f"http://127.0.0.1:{port}",
                                   stage_timeout_s=0.5, llm_deadline_s=1.0, vlm_deadline_s=0.5)
        done = make_client(create_app(settings)).post("/v1/windows", json=_body(walk[0]))
        assert done.status_code == 200, done.text
        assert done.json()["augmentation"]["reason"] == "LLM exceeded the 1 s deadline"
    finally:
        listener.close()
