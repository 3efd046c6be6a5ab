"""The window schema's caps on frames and detections (2000, 1000): ``PGG_MAX_FRAMES`` and
``PGG_MAX_DETECTIONS_PER_FRAME`` lower them, never raise them (a start-up error says so),
and a list over a cap is 422 naming the setting, over REST and gRPC alike."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import pytest
from fastapi import FastAPI
from pydantic import ValidationError
from svc_helpers import AppClient

from pgg.errors import InvalidInput
from pgg.schemas import MAX_DETECTIONS_PER_FRAME, MAX_FRAMES, Window
from services.gateway import grpc_convert
from services.gateway.app import create_app
from services.gateway.pb import window_pb2
from services.gateway.settings import GatewaySettings

Make = Callable[[FastAPI], AppClient]
CAPS = [("frames", "PGG_MAX_FRAMES", 2000), ("frames[0].detections",
                                             "PGG_MAX_DETECTIONS_PER_FRAME", 1000)]


def test_the_caps_are_the_published_ones() -> None:
    """Written out by hand: openapi.json publishes them as maxItems."""
    assert (MAX_FRAMES, MAX_DETECTIONS_PER_FRAME) == (2000, 1000)


def _over_cap(window: Window, field: str) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(window.model_dump_json())
    if field == "frames":
        data["frames"] = [dict(data["frames"][0], detections=[])
                          for _ in range(MAX_FRAMES + 1)]
    else:
        detection = next(d for f in data["frames"] for d in f["detections"])
        data["frames"][0]["detections"] = [detection] * (MAX_DETECTIONS_PER_FRAME + 1)
    return data


@pytest.mark.parametrize(("field", "setting", "cap"), CAPS)
def test_a_list_over_the_cap_is_422_naming_the_setting_on_rest_and_grpc(
        make_client: Make, walk: list[Window], field: str, setting: str, cap: int) -> None:
    api = make_client(create_app(GatewaySettings()))
    data = _over_cap(walk[0], field)
    resp = api.post("/v1/windows", json=data)
    assert resp.status_code == 422, resp.text
    assert resp.headers["content-type"].startswith("application/problem+json")
    body = resp.json()
    assert (body["field"], body["limit"]) == (field, setting)
    assert body["detail"] == (f"{field}: {cap + 1} {field.rsplit('.', 1)[-1]} exceed the "
                              f"window schema's cap of {cap} ({setting} may lower this "
                              "limit, not raise it)")
    with pytest.raises(InvalidInput) as err:
        grpc_convert.window_from_proto(window_pb2.Window(**data))
    assert (err.value.field, err.value.limit, err.value.message) == (
        field, setting, body["detail"])
    stream_error = grpc_convert.error_to_proto(err.value)
    assert (stream_error.field, stream_error.limit) == (field, setting)


@pytest.mark.parametrize(("field", "setting", "cap"), CAPS)
def test_a_setting_above_the_cap_fails_at_start_up_naming_it(
        monkeypatch: pytest.MonkeyPatch, field: str, setting: str, cap: int) -> None:
    monkeypatch.setenv(setting, str(cap + 1))
    with pytest.raises(ValidationError) as err:
        create_app()
    assert f"{setting}={cap + 1}" in str(err.value) and f"set at most {cap}" in str(err.value)
    monkeypatch.setenv(setting, str(cap))  # the cap itself, and lower, are fine
    name = setting.removeprefix("PGG_").lower()
    assert getattr(GatewaySettings(), name) == cap
    monkeypatch.setenv(setting, "5")
    assert getattr(GatewaySettings().pipeline_config().limits, name) == 5
