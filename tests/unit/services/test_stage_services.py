"""The stage services alone: their routes, settings and problem+json."""

from __future__ import annotations

import base64
import json
from collections.abc import Callable

import pytest
from fastapi import FastAPI
from svc_helpers import AppClient

from pgg.schemas import Window
from services.augmentation.app import create_app as augmentation_app
from services.augmentation.settings import AugmentationSettings
from services.gateway.settings import GatewaySettings
from services.grounding.app import create_app as grounding_app
from services.grounding.settings import GroundingSettings
from services.perception.app import create_app as perception_app
from services.perception.settings import PerceptionSettings

Make = Callable[[FastAPI], AppClient]


def test_settings_read_the_pgg_prefix(monkeypatch: pytest.MonkeyPatch) -> None:
    assert (GatewaySettings().port, GroundingSettings().port, PerceptionSettings().port,
            AugmentationSettings().port) == (8080, 8081, 8082, 8083)
    monkeypatch.setenv("PGG_PORT", "9999")
    monkeypatch.setenv("PGG_GROUNDING_URL", "http://g:8081")
    monkeypatch.setenv("PGG_MAX_FRAMES", "7")
    s = GatewaySettings()
    assert s.port == 9999 and s.pipeline_config().grounding_url == "http://g:8081"
    assert s.pipeline_config().limits.max_frames == 7
    assert GatewaySettings().pipeline_config().redis_url is None


def test_perception_passes_the_window_through(make_client: Make, walk: list[Window]) -> None:
    api = make_client(perception_app())
    resp = api.post("/v1/perceive", content=walk[0].model_dump_json(),
                    headers={"content-type": "application/json"})
    assert resp.status_code == 200 and Window.model_validate_json(resp.content) == walk[0]
    assert api.get("/healthz").json() == {"status": "ok", "service": "perception"}


@pytest.mark.parametrize(("settings", "field", "limit"), [
    ({}, "camera", "PGG_MAX_IMAGE_PX=50000000"),  # the default, as at the gateway
    ({"max_image_px": 1000}, "camera", "PGG_MAX_IMAGE_PX=1000"),
    ({"max_frames": 3}, "frames", "PGG_MAX_FRAMES=3"),
])
def test_perception_applies_the_window_limits(make_client: Make, walk: list[Window],
                                              settings: dict[str, int], field: str,
                                              limit: str) -> None:
    # A client that calls the perception service directly (its images are the costliest
    # input) meets the gateway's limits: a 20000 x 20000 px camera with images of that
    # size passed before, decoded in full.
    api = make_client(perception_app(PerceptionSettings(**settings)))  # type: ignore[arg-type]
    window = walk[0]
    if not settings:
        window = window.model_copy(update={"camera": window.camera.model_copy(
            update={"width_px": 20000, "height_px": 20000})})
    resp = api.post("/v1/perceive", content=window.model_dump_json(),
                    headers={"content-type": "application/json"})
    body = resp.json()
    assert resp.status_code == 422 and body["field"] == field
    assert limit in body["detail"] and body["limit"] == limit.split("=")[0]


def test_augmentation_writes_the_template(make_client: Make, walk: list[Window]) -> None:
    api = make_client(augmentation_app())
    body = {"window": json.loads(walk[0].model_dump_json()), "facts": [], "counts": {"car": 2}}
    resp = api.post("/v1/augment", json=body)
    assert resp.json() == {"description": "The robot moves. In view: 2 cars.",
                           "report": {"path": "template", "repairs": 0, "repaired": [],
                                      "reason": None, "baseline": "robot",
                           "baseline_reason": None}}
    assert ('pgg_augmentations_total{baseline="robot",fallback="disabled",path="template"} 1.0'
            in api.get("/metrics").text)


def test_augmentation_service_counts_llm_failures(make_client: Make, walk: list[Window]) -> None:
    api = make_client(augmentation_app(AugmentationSettings(llm_url="http://127.0.0.1:9")))
    body = {"window": json.loads(walk[0].model_dump_json()), "facts": [], "counts": {"car": 2}}
    assert api.post("/v1/augment", json=body).json()["report"]["path"] == "template"
    assert ('pgg_augmentations_total{baseline="robot",fallback="unavailable",path="template"} '
            '1.0') in api.get("/metrics").text


def test_grounding_is_stateless_and_names_bad_fields(make_client: Make,
                                                     walk: list[Window]) -> None:
    api = make_client(grounding_app())
    req = {"model": "default", "window": json.loads(walk[0].model_dump_json()), "records": {}}
    first = api.post("/v1/ground", json=req).json()
    assert first["window_id"] == walk[0].window_id and "_meta" in first["records"]
    assert base64.b64decode(first["records"]["_meta"])
    again = api.post("/v1/ground", json=req).json()
    assert again == first  # same input, same output: nothing kept between calls
    bad_model = api.post("/v1/ground", json={**req, "model": "nope"})
    assert bad_model.status_code == 422 and bad_model.json()["field"] == "association_model"
    bad_window = json.loads(walk[0].model_dump_json())
    bad_window["frames"][1]["t_s"] = "soon"
    resp = api.post("/v1/ground", json={**req, "window": bad_window})
    assert resp.status_code == 422 and resp.json()["field"] == "window.frames[1].t_s"
    bad_rec = api.post("/v1/ground", json={**req, "records": {"_meta": "!!"}})
    assert bad_rec.status_code == 422 and bad_rec.json()["field"] == "records._meta"
    facts = api.post("/v1/facts", json={"model": "default", "records": first["records"],
                                        "smoothed": False}).json()["facts"]
    assert any(f["kind"] == "path" and f["track_id"] == "robot" for f in facts)
    assert api.get("/v1/maps").json()["buildings"] > 100


@pytest.mark.parametrize("route", ["/v1/ground", "/v1/facts"])
@pytest.mark.parametrize(("name", "data"), [
    ("person:t1", b""),                    # well-formed base64 of a record too short
    ("_meta", b"\x01" + bytes(30)),        # a padded counter record
    ("building:t2", b"\x07" + bytes(64)),  # an unknown version
])
def test_a_record_that_does_not_decode_is_the_callers_bad_input(
        make_client: Make, walk: list[Window], route: str, name: str, data: bytes) -> None:
    api = make_client(grounding_app())
    req: dict[str, object] = {"model": "default", "smoothed": False,
                              "records": {name: base64.b64encode(data).decode()}}
    if route == "/v1/ground":
        req = {"model": "default", "window": json.loads(walk[0].model_dump_json()),
               "records": req["records"]}
    resp = api.post(route, json=req)
    assert resp.status_code == 422, resp.text  # not a 500: the records are the request's
    assert resp.json()["field"] == f"records.{name}"


@pytest.mark.parametrize("sha", ["", "AAA", "F" * 64, "0" * 63])
def test_a_malformed_map_name_is_422(make_client: Make, walk: list[Window], sha: str) -> None:
    api = make_client(grounding_app())
    resp = api.get("/v1/maps", params={"map_sha256": sha})
    assert resp.status_code == 422 and resp.json()["field"] == "map_sha256"
    req = {"model": "default", "window": json.loads(walk[0].model_dump_json()), "records": {},
           "map_sha256": sha}
    ground = api.post("/v1/ground", json=req)
    assert ground.status_code == 422 and ground.json()["field"] == "map_sha256"


def test_person_settings_reach_the_grounding(monkeypatch: pytest.MonkeyPatch, make_client: Make,
                                             walk: list[Window]) -> None:
    """PGG_PERSON_HISTORY_MAX / PGG_PERSON_WINDOW_SPEED set what the grounding service
    (and an embedded gateway) keep and report; bad values fail at start-up, named."""
    from pgg.grounding.window import GroundingConfig, RecordingState, ground_window
    from pgg.osm.load import BUNDLED_MAP, load_map
    from pgg.stages import records_from_wire
    from pgg.state.records import encode_state

    assert GroundingSettings().grounding_config(
        GroundingConfig().association).person_history_max == 64
    monkeypatch.setenv("PGG_PERSON_HISTORY_MAX", "0")
    monkeypatch.setenv("PGG_PERSON_WINDOW_SPEED", "filter")
    gw = GatewaySettings().pipeline_config()
    assert (gw.person_history_max, gw.person_window_speed) == (None, "filter")
    api = make_client(grounding_app())
    want = GroundingConfig(person_history_max=None, person_window_speed="filter")
    state, records = RecordingState(), {}
    vaduz = load_map(BUNDLED_MAP)
    for w in walk:
        req = {"model": "default", "window": json.loads(w.model_dump_json()),
               "records": {k: base64.b64encode(v).decode() for k, v in records.items()}}
        got = api.post("/v1/ground", json=req).json()
        result, state = ground_window(vaduz, w, state, want)
        records = records_from_wire(got["records"])
        assert records == encode_state(state)
        assert got["facts"] == [json.loads(f.model_dump_json()) for f in result.facts]
    for name, value in (("PGG_PERSON_HISTORY_MAX", "5"), ("PGG_PERSON_WINDOW_SPEED", "kalman")):
        monkeypatch.setenv(name, value)
        with pytest.raises(ValueError, match=name[4:].lower()):
            GroundingSettings()
        monkeypatch.delenv(name)
