# ruff: noqa
# mypy: ignore-errors
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class RigidTransform(_message.Message):
    __slots__ = ("translation_m", "rotation_xyzw")
    TRANSLATION_M_FIELD_NUMBER: _ClassVar[int]
    ROTATION_XYZW_FIELD_NUMBER: _ClassVar[int]
    translation_m: _containers.RepeatedScalarFieldContainer[float]
    rotation_xyzw: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, translation_m: _Optional[_Iterable[float]] = ..., rotation_xyzw: _Optional[_Iterable[float]] = ...) -> None: ...

class CameraInfo(_message.Message):
    __slots__ = ("width_px", "height_px", "fx_px", "fy_px", "cx_px", "cy_px", "distortion", "stereo_baseline_m", "body_from_camera")
    WIDTH_PX_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_PX_FIELD_NUMBER: _ClassVar[int]
    FX_PX_FIELD_NUMBER: _ClassVar[int]
    FY_PX_FIELD_NUMBER: _ClassVar[int]
    CX_PX_FIELD_NUMBER: _ClassVar[int]
    CY_PX_FIELD_NUMBER: _ClassVar[int]
    DISTORTION_FIELD_NUMBER: _ClassVar[int]
    STEREO_BASELINE_M_FIELD_NUMBER: _ClassVar[int]
    BODY_FROM_CAMERA_FIELD_NUMBER: _ClassVar[int]
    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion: _containers.RepeatedScalarFieldContainer[float]
    stereo_baseline_m: float
    body_from_camera: RigidTransform
    def __init__(self, width_px: _Optional[int] = ..., height_px: _Optional[int] = ..., fx_px: _Optional[float] = ..., fy_px: _Optional[float] = ..., cx_px: _Optional[float] = ..., cy_px: _Optional[float] = ..., distortion: _Optional[_Iterable[float]] = ..., stereo_baseline_m: _Optional[float] = ..., body_from_camera: _Optional[_Union[RigidTransform, _Mapping]] = ...) -> None: ...

class Pose(_message.Message):
    __slots__ = ("lat_deg", "lon_deg", "alt_m", "roll_rad", "pitch_rad", "yaw_rad", "sigma_pos_m", "sigma_yaw_rad")
    LAT_DEG_FIELD_NUMBER: _ClassVar[int]
    LON_DEG_FIELD_NUMBER: _ClassVar[int]
    ALT_M_FIELD_NUMBER: _ClassVar[int]
    ROLL_RAD_FIELD_NUMBER: _ClassVar[int]
    PITCH_RAD_FIELD_NUMBER: _ClassVar[int]
    YAW_RAD_FIELD_NUMBER: _ClassVar[int]
    SIGMA_POS_M_FIELD_NUMBER: _ClassVar[int]
    SIGMA_YAW_RAD_FIELD_NUMBER: _ClassVar[int]
    lat_deg: float
    lon_deg: float
    alt_m: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    sigma_pos_m: float
    sigma_yaw_rad: float
    def __init__(self, lat_deg: _Optional[float] = ..., lon_deg: _Optional[float] = ..., alt_m: _Optional[float] = ..., roll_rad: _Optional[float] = ..., pitch_rad: _Optional[float] = ..., yaw_rad: _Optional[float] = ..., sigma_pos_m: _Optional[float] = ..., sigma_yaw_rad: _Optional[float] = ...) -> None: ...

class Detection(_message.Message):
    __slots__ = ("label", "score", "bbox_xyxy_px", "depth_m", "track_id", "depth_sigma_m", "embedding", "point_px")
    LABEL_FIELD_NUMBER: _ClassVar[int]
    SCORE_FIELD_NUMBER: _ClassVar[int]
    BBOX_XYXY_PX_FIELD_NUMBER: _ClassVar[int]
    DEPTH_M_FIELD_NUMBER: _ClassVar[int]
    TRACK_ID_FIELD_NUMBER: _ClassVar[int]
    DEPTH_SIGMA_M_FIELD_NUMBER: _ClassVar[int]
    EMBEDDING_FIELD_NUMBER: _ClassVar[int]
    POINT_PX_FIELD_NUMBER: _ClassVar[int]
    label: str
    score: float
    bbox_xyxy_px: _containers.RepeatedScalarFieldContainer[float]
    depth_m: float
    track_id: str
    depth_sigma_m: float
    embedding: _containers.RepeatedScalarFieldContainer[float]
    point_px: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, label: _Optional[str] = ..., score: _Optional[float] = ..., bbox_xyxy_px: _Optional[_Iterable[float]] = ..., depth_m: _Optional[float] = ..., track_id: _Optional[str] = ..., depth_sigma_m: _Optional[float] = ..., embedding: _Optional[_Iterable[float]] = ..., point_px: _Optional[_Iterable[float]] = ...) -> None: ...

class EncodedImage(_message.Message):
    __slots__ = ("data",)
    DATA_FIELD_NUMBER: _ClassVar[int]
    data: bytes
    def __init__(self, data: _Optional[bytes] = ...) -> None: ...

class DepthImage(_message.Message):
    __slots__ = ("encoding", "data", "width_px", "height_px")
    ENCODING_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    WIDTH_PX_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_PX_FIELD_NUMBER: _ClassVar[int]
    encoding: str
    data: bytes
    width_px: int
    height_px: int
    def __init__(self, encoding: _Optional[str] = ..., data: _Optional[bytes] = ..., width_px: _Optional[int] = ..., height_px: _Optional[int] = ...) -> None: ...

class FrameImages(_message.Message):
    __slots__ = ("left", "right", "depth")
    LEFT_FIELD_NUMBER: _ClassVar[int]
    RIGHT_FIELD_NUMBER: _ClassVar[int]
    DEPTH_FIELD_NUMBER: _ClassVar[int]
    left: EncodedImage
    right: EncodedImage
    depth: DepthImage
    def __init__(self, left: _Optional[_Union[EncodedImage, _Mapping]] = ..., right: _Optional[_Union[EncodedImage, _Mapping]] = ..., depth: _Optional[_Union[DepthImage, _Mapping]] = ...) -> None: ...

class LidarScan(_message.Message):
    __slots__ = ("points_xyz_f32", "body_from_lidar")
    POINTS_XYZ_F32_FIELD_NUMBER: _ClassVar[int]
    BODY_FROM_LIDAR_FIELD_NUMBER: _ClassVar[int]
    points_xyz_f32: bytes
    body_from_lidar: RigidTransform
    def __init__(self, points_xyz_f32: _Optional[bytes] = ..., body_from_lidar: _Optional[_Union[RigidTransform, _Mapping]] = ...) -> None: ...

class Frame(_message.Message):
    __slots__ = ("t_s", "pose", "detections", "images", "lidar")
    T_S_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    DETECTIONS_FIELD_NUMBER: _ClassVar[int]
    IMAGES_FIELD_NUMBER: _ClassVar[int]
    LIDAR_FIELD_NUMBER: _ClassVar[int]
    t_s: float
    pose: Pose
    detections: _containers.RepeatedCompositeFieldContainer[Detection]
    images: FrameImages
    lidar: LidarScan
    def __init__(self, t_s: _Optional[float] = ..., pose: _Optional[_Union[Pose, _Mapping]] = ..., detections: _Optional[_Iterable[_Union[Detection, _Mapping]]] = ..., images: _Optional[_Union[FrameImages, _Mapping]] = ..., lidar: _Optional[_Union[LidarScan, _Mapping]] = ...) -> None: ...

class Window(_message.Message):
    __slots__ = ("robot_id", "recording_id", "window_id", "seq", "t_start_s", "t_end_s", "camera", "frames", "description")
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    RECORDING_ID_FIELD_NUMBER: _ClassVar[int]
    WINDOW_ID_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    T_START_S_FIELD_NUMBER: _ClassVar[int]
    T_END_S_FIELD_NUMBER: _ClassVar[int]
    CAMERA_FIELD_NUMBER: _ClassVar[int]
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTION_FIELD_NUMBER: _ClassVar[int]
    robot_id: str
    recording_id: str
    window_id: str
    seq: int
    t_start_s: float
    t_end_s: float
    camera: CameraInfo
    frames: _containers.RepeatedCompositeFieldContainer[Frame]
    description: str
    def __init__(self, robot_id: _Optional[str] = ..., recording_id: _Optional[str] = ..., window_id: _Optional[str] = ..., seq: _Optional[int] = ..., t_start_s: _Optional[float] = ..., t_end_s: _Optional[float] = ..., camera: _Optional[_Union[CameraInfo, _Mapping]] = ..., frames: _Optional[_Iterable[_Union[Frame, _Mapping]]] = ..., description: _Optional[str] = ...) -> None: ...
