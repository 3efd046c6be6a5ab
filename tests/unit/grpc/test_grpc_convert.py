"""Proto <-> pydantic conversion: the messages mirror pgg.schemas field by field."""

from __future__ import annotations

import copy
import json
import math
import typing
from typing import Any

import grpc
import pytest
from google.protobuf.descriptor import Descriptor, FieldDescriptor
from pydantic import BaseModel

from pgg.errors import ERROR_TABLE, Conflict, InvalidInput, NotFound, PggError, UpstreamUnavailable
from pgg.pipeline import FinalizeResult
from pgg.schemas import (
    AugmentationReport,
    CameraInfo,
    CandidateEvidence,
    DepthImage,
    Detection,
    EncodedImage,
    Fact,
    Frame,
    FrameImages,
    GroundedResult,
    LidarScan,
    Pose,
    RigidTransform,
    Window,
    parse_window,
)
from services.gateway import grpc_convert
from services.gateway.pb import grounding_pb2, result_pb2, window_pb2

# The DESIGN.md §5 example window, with a second frame that leaves every optional unset.
WINDOW: dict[str, Any] = {
    "robot_id": "wheelchair-01", "recording_id": "campus-run-7",
    "window_id": "campus-run-7/0042", "seq": 42, "t_start_s": 126.0, "t_end_s": 129.0,
    "camera": {"width_px": 2448, "height_px": 2048, "fx_px": 2200.0, "fy_px": 2200.0,
               "cx_px": 1224.0, "cy_px": 1024.0, "distortion": [0.01, 0.0, 0.0, 0.0, 0.0],
               "stereo_baseline_m": 0.46,
               "body_from_camera": {"translation_m": [0.3, 0.0, 1.2],
                                    "rotation_xyzw": [0.5, -0.5, 0.5, -0.5]}},
    "frames": [
        {"t_s": 126.05,
         "pose": {"lat_deg": 47.1410, "lon_deg": 9.5209, "alt_m": 455.0, "roll_rad": 0.0,
                  "pitch_rad": 0.0, "yaw_rad": 1.57, "sigma_pos_m": 1.5, "sigma_yaw_rad": 0.03},
         "detections": [{"label": "building", "score": 0.91,
                         "bbox_xyxy_px": [100, 200, 900, 1100], "depth_m": 42.0,
                         "track_id": "b3"},
                        {"label": "traffic light", "bbox_xyxy_px": [10, 20, 30, 40]}]},
        {"t_s": 126.25, "pose": {"lat_deg": 0.0, "lon_deg": 0.0}},
    ],
    "description": "A person is walking along a paved path near a building.",
}

RESULT = GroundedResult(
    window_id="w/1", description="Person_01 walks at 4.8 km/h past the Rathaus.",
    facts=[
        Fact(kind="building", track_id="b3", osm_id="way/1", name="Rathaus", probability=0.93,
             usage="townhall", n_observations=12,
             evidence=[CandidateEvidence(osm_id="way/1", name="Rathaus", probability=0.93),
                       CandidateEvidence(osm_id="way/2", name=None, probability=0.07)]),
        Fact(kind="path", track_id="robot", osm_id="way/9", surface="paving_stones",
             probability=1.0),
        Fact(kind="person", track_id="Person_01", speed_kmh=4.8, speed_sigma_kmh=0.4,
             n_observations=30),
        Fact(kind="car", track_id="c1", n_observations=0),
        Fact(kind="count", track_id="dog", n_observations=2),
        Fact(kind="building", track_id="b4", osm_id="way/2", address="Städtle 32",
             probability=0.88, usage="yes", n_observations=5,
             evidence=[CandidateEvidence(osm_id="way/2", name=None, probability=0.88,
                                         address="Städtle 32")]),
    ],
    counts={"person": 1, "dog": 2}, skipped={"no_depth": 3},
    timings_ms={"grounding": 1.25, "total": 2.5})


def _proto(data: dict[str, Any]) -> window_pb2.Window:
    return window_pb2.Window(**data)


# ------------------------------------------------------------------ the messages mirror the models

MIRRORS: list[tuple[type[BaseModel], Descriptor]] = [
    (Window, window_pb2.Window.DESCRIPTOR), (CameraInfo, window_pb2.CameraInfo.DESCRIPTOR),
    (RigidTransform, window_pb2.RigidTransform.DESCRIPTOR), (Pose, window_pb2.Pose.DESCRIPTOR),
    (Frame, window_pb2.Frame.DESCRIPTOR), (Detection, window_pb2.Detection.DESCRIPTOR),
    (Fact, result_pb2.Fact.DESCRIPTOR),
    (CandidateEvidence, result_pb2.CandidateEvidence.DESCRIPTOR),
    (GroundedResult, result_pb2.GroundedResult.DESCRIPTOR),
    (AugmentationReport, result_pb2.AugmentationReport.DESCRIPTOR),
    (EncodedImage, window_pb2.EncodedImage.DESCRIPTOR),
    (DepthImage, window_pb2.DepthImage.DESCRIPTOR),
    (FrameImages, window_pb2.FrameImages.DESCRIPTOR),
    (LidarScan, window_pb2.LidarScan.DESCRIPTOR),
    (FinalizeResult, grounding_pb2.FinalizeResponse.DESCRIPTOR),
]


@pytest.mark.parametrize(("model", "descriptor"), MIRRORS, ids=lambda m: getattr(m, "__name__", ""))
def test_message_fields_mirror_the_model(model: type[BaseModel], descriptor: Descriptor) -> None:
    assert [f.name for f in descriptor.fields] == list(model.model_fields)


@pytest.mark.parametrize(("model", "descriptor"), MIRRORS, ids=lambda m: getattr(m, "__name__", ""))
def test_presence_follows_the_model_defaults(model: type[BaseModel],
                                             descriptor: Descriptor) -> None:
    for name, info in model.model_fields.items():
        field = descriptor.fields_by_name[name]
        if field.is_repeated or field.type == FieldDescriptor.TYPE_MESSAGE:
            continue  # empty / unset means "default" or "missing", decided by the model
        nullable = type(None) in typing.get_args(info.annotation)
        defaulted = not info.is_required() and name != "n_observations"
        assert field.has_presence == (nullable or defaulted), name


def test_fact_kinds_match_the_model_literal() -> None:
    kinds = typing.get_args(Fact.model_fields["kind"].annotation)
    names = [v.name for v in result_pb2.FactKind.DESCRIPTOR.values if v.number != 0]
    assert names == [f"FACT_KIND_{k.upper()}" for k in kinds]


# ------------------------------------------------------------------ windows


def test_window_round_trip() -> None:
    window = parse_window(WINDOW)
    message = grpc_convert.window_to_proto(window)
    assert grpc_convert.window_from_proto(message) == window
    again = window_pb2.Window.FromString(message.SerializeToString())
    assert grpc_convert.window_from_proto(again) == window


def test_images_lidar_and_embeddings_travel_as_raw_bytes() -> None:
    data = json.loads(json.dumps(WINDOW))
    raw = bytes(range(256))  # not UTF-8, not base64: raw bytes end to end
    data["frames"][0]["images"] = {"left": {"data": raw}, "depth": {
        "encoding": "float32_m", "data": b"\0" * 16, "width_px": 2, "height_px": 2}}
    data["frames"][0]["lidar"] = {"points_xyz_f32": b"\1" * 24}
    data["frames"][0]["detections"][0]["embedding"] = [0.5, -0.25]
    window = parse_window(data)
    message = grpc_convert.window_to_proto(window)
    assert message.frames[0].images.left.data == raw
    again = window_pb2.Window.FromString(message.SerializeToString())
    back = grpc_convert.window_from_proto(again)
    assert back == window
    assert back.frames[0].images is not None and back.frames[0].images.left is not None
    assert back.frames[0].images.left.data == raw


def test_unset_optionals_take_the_model_defaults_not_zero() -> None:
    window = grpc_convert.window_from_proto(_proto(WINDOW))
    pose = window.frames[1].pose
    assert (pose.sigma_pos_m, pose.sigma_yaw_rad, pose.alt_m) == (1.0, 0.02, 0.0)
    det = window.frames[0].detections[1]
    assert (det.score, det.depth_m, det.track_id) == (1.0, None, None)
    assert window.frames[1].detections == []
    bare = copy.deepcopy(WINDOW)
    del bare["camera"]["body_from_camera"], bare["camera"]["distortion"]
    del bare["camera"]["stereo_baseline_m"], bare["description"]
    camera = grpc_convert.window_from_proto(_proto(bare)).camera
    assert camera.body_from_camera == RigidTransform()
    assert camera.distortion == (0.0,) * 5 and camera.stereo_baseline_m is None


def test_zero_is_kept_where_the_field_is_set() -> None:
    data = copy.deepcopy(WINDOW)
    data["frames"][0]["pose"]["sigma_pos_m"] = 0.0
    data["camera"]["body_from_camera"]["translation_m"] = [0.0, 0.0, 0.0]
    window = grpc_convert.window_from_proto(_proto(data))
    assert window.frames[0].pose.sigma_pos_m == 0.0


def _set(path: str, value: Any) -> dict[str, Any]:
    data = copy.deepcopy(WINDOW)
    *parents, leaf = path.replace("[", ".").replace("]", "").split(".")
    node: Any = data
    for part in parents:
        node = node[int(part)] if part.isdigit() else node[part]
    if value is _DELETE:
        del node[leaf]
    else:
        node[leaf] = value
    return data


_DELETE = object()

INVALID: list[tuple[str, Any, str, str]] = [
    ("frames[0].pose.lat_deg", 95.0, "frames[0].pose.lat_deg", "less than or equal to 90"),
    ("frames[1].t_s", math.nan, "frames[1].t_s", "finite"),
    ("frames[1].t_s", 126.0, "frames[1].t_s", "precedes frames[0].t_s 126.05"),
    ("frames[1].t_s", 130.0, "frames[1].t_s", "outside the window's t_start_s .. t_end_s"),
    ("t_end_s", 125.0, "t_end_s", "precedes t_start_s 126.0"),
    ("frames[0].detections[0].bbox_xyxy_px", [900, 200, 100, 1100],
     "frames[0].detections[0].bbox_xyxy_px", "x1 > x0"),
    ("frames[0].detections[1].label", "unicorn", "frames[0].detections[1].label",
     "unknown label"),
    ("frames[0].detections[0].score", 1.5, "frames[0].detections[0].score", "1"),
    ("camera.body_from_camera.translation_m", [0.3, 0.0],
     "camera.body_from_camera.translation_m[2]", "required"),
    ("camera.body_from_camera.rotation_xyzw", [0.0, 0.0, 0.0, 2.0],
     "camera.body_from_camera.rotation_xyzw", "unit quaternion"),
    ("camera.width_px", 0, "camera.width_px", "greater than 0"),
    ("camera", _DELETE, "camera", "required"),
    ("frames", _DELETE, "frames", "required"),
    ("robot_id", "", "robot_id", "at least 1"),
    ("seq", -1, "seq", "greater than or equal to 0"),
]


@pytest.mark.parametrize(("path", "value", "field", "reason"), INVALID,
                         ids=[row[0] + ("-missing" if row[1] is _DELETE else "")
                              for row in INVALID])
def test_invalid_window_names_the_field(path: str, value: Any, field: str, reason: str) -> None:
    with pytest.raises(InvalidInput) as err:
        grpc_convert.window_from_proto(_proto(_set(path, value)))
    assert err.value.field == field
    assert reason in err.value.reason


def test_message_data_keeps_plain_zeros_and_drops_unset() -> None:
    pose = window_pb2.Pose(lat_deg=0.0, lon_deg=0.0, yaw_rad=0.0)
    assert grpc_convert.message_data(pose) == {"lat_deg": 0.0, "lon_deg": 0.0, "yaw_rad": 0.0}


# ------------------------------------------------------------------ results


def test_result_round_trip() -> None:
    message = grpc_convert.result_to_proto(RESULT)
    assert message.facts[0].kind == result_pb2.FACT_KIND_BUILDING
    assert not message.facts[0].evidence[1].HasField("name")
    assert not message.facts[2].HasField("osm_id")
    wire = result_pb2.GroundedResult.FromString(message.SerializeToString())
    assert grpc_convert.result_from_proto(wire) == RESULT


def test_unknown_fact_kind_names_the_field() -> None:
    message = grpc_convert.result_to_proto(RESULT)
    message.facts[1].kind = result_pb2.FACT_KIND_UNSPECIFIED
    with pytest.raises(InvalidInput) as err:
        grpc_convert.result_from_proto(message)
    assert err.value.field == "facts[1].kind"


def test_finalize_round_trip() -> None:
    result = FinalizeResult(robot_id="r", recording_id="rec", windows_applied=7,
                            speeds=[RESULT.facts[2]], matches=RESULT.facts[:2])
    message = grpc_convert.finalize_to_proto(result)
    assert message.windows_applied == 7 and len(message.matches) == 2
    assert grpc_convert.finalize_from_proto(message) == result


# ------------------------------------------------------------------ errors

# Written out by hand (the REST statuses' gRPC counterparts), not read from ERROR_TABLE.
STATUS: list[tuple[PggError, grpc.StatusCode]] = [
    (InvalidInput("frames[0].t_s", "bad"), grpc.StatusCode.INVALID_ARGUMENT),
    (NotFound("no such recording"), grpc.StatusCode.NOT_FOUND),
    (Conflict("late window"), grpc.StatusCode.ABORTED),
    (UpstreamUnavailable("state store: down"), grpc.StatusCode.UNAVAILABLE),
    (PggError("other"), grpc.StatusCode.INTERNAL),
]


@pytest.mark.parametrize(("error", "code"), STATUS, ids=lambda v: type(v).__name__)
def test_status_code_follows_the_error_table(error: PggError, code: grpc.StatusCode) -> None:
    assert grpc_convert.status_code(error) is code


def test_every_table_entry_names_a_grpc_status() -> None:
    for mapping in ERROR_TABLE.values():
        assert grpc.StatusCode[mapping.grpc_code].name == mapping.grpc_code


def test_error_message_carries_the_field_only_for_invalid_input() -> None:
    invalid = grpc_convert.error_to_proto(InvalidInput("frames[2].pose.lat_deg", "too big"))
    assert (invalid.code, invalid.title, invalid.field) == (
        "INVALID_ARGUMENT", "invalid input", "frames[2].pose.lat_deg")
    assert invalid.message == "frames[2].pose.lat_deg: too big"
    late = grpc_convert.error_to_proto(Conflict("window seq 3 is not after 5"))
    assert (late.code, late.title) == ("ABORTED", "conflict") and not late.HasField("field")
