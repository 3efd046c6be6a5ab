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


def test_augmentation_writes_the_template(make_client: Make, walk: list[Window]) -> None:
    api = make_client(augmentation_app())
    body = {"window": json.loads(walk[0].model_dump_json()), "facts": [], "counts": {"car": 2}}
    resp = api.post("/v1/augment", json=body)
    assert resp.json() == {"description": "The robot moves. In view: 2 cars.",
                           "report": {"path": "template", "repairs": 0, "repaired": [],
                                      "reason": None, "baseline": "robot"}}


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
