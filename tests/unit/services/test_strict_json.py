"""Window bodies are read strictly, as the OpenAPI document types them: ``true`` or a
numeric string is no number (pydantic's lax mode took ``false`` as 0.0); an integral
number may carry a fraction (``2448.0``). A 405 names every method of the path."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import pytest
from fastapi import FastAPI
from svc_helpers import AppClient

from pgg.schemas import Window
from services.gateway.app import create_app
from services.gateway.settings import GatewaySettings

Make = Callable[[FastAPI], AppClient]
JSON = {"content-type": "application/json"}


@pytest.fixture
def api(make_client: Make) -> AppClient:
    return make_client(create_app(GatewaySettings()))


def _body(window: Window, recording: str) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(window.model_dump_json())
    data.update(recording_id=recording, window_id=f"{recording}/0")
    return data


@pytest.mark.parametrize(("path", "value", "field"), [
    (("frames", 0, "pose", "sigma_yaw_rad"), False, "frames[0].pose.sigma_yaw_rad"),
    (("frames", 0, "pose", "lat_deg"), "47.14", "frames[0].pose.lat_deg"),
    (("camera", "width_px"), True, "camera.width_px"),
    (("camera", "width_px"), "2448", "camera.width_px"),
    (("camera", "width_px"), 2448.5, "camera.width_px"),
    (("seq",), True, "seq"),
    (("seq",), 2**63, "seq"),   # stored as a signed 64-bit integer
    (("seq",), 1e19, "seq"),
])
def test_a_wrong_json_type_is_422_naming_the_field(api: AppClient, walk: list[Window],
                                                   path: tuple[Any, ...], value: Any,
                                                   field: str) -> None:
    data = _body(walk[0], "typed")
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    resp = api.post("/v1/windows", content=json.dumps(data), headers=JSON)
    assert resp.status_code == 422, resp.text
    assert resp.json()["field"] == field
    assert api.get(f"/v1/recordings/{walk[0].robot_id}/typed/tracks").status_code == 404


def test_integral_numbers_may_carry_a_fraction(api: AppClient, walk: list[Window]) -> None:
    data = _body(walk[0], "floats")
    data["camera"]["width_px"] = float(data["camera"]["width_px"])
    data["seq"] = float(data["seq"])
    data["frames"][0]["pose"]["alt_m"] = int(data["frames"][0]["pose"]["alt_m"])  # int -> float
    resp = api.post("/v1/windows", content=json.dumps(data), headers=JSON)
    assert resp.status_code == 200, resp.text


def test_a_405_names_every_method_of_the_path(api: AppClient) -> None:
    resp = api.request("DELETE", "/v1/maps")
    assert resp.status_code == 405
    assert resp.headers["allow"] == "GET, HEAD, PUT"  # two routes share the path (HEAD as GET)
    assert api.request("PUT", "/v1/windows").headers["allow"] == "POST"
