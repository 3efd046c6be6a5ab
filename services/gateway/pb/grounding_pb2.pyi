# ruff: noqa
# mypy: ignore-errors
from services.gateway.pb import result_pb2 as _result_pb2
from services.gateway.pb import window_pb2 as _window_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class GroundWindowRequest(_message.Message):
    __slots__ = ("window",)
    WINDOW_FIELD_NUMBER: _ClassVar[int]
    window: _window_pb2.Window
    def __init__(self, window: _Optional[_Union[_window_pb2.Window, _Mapping]] = ...) -> None: ...

class Error(_message.Message):
    __slots__ = ("code", "title", "message", "field", "limit")
    CODE_FIELD_NUMBER: _ClassVar[int]
    TITLE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    FIELD_FIELD_NUMBER: _ClassVar[int]
    LIMIT_FIELD_NUMBER: _ClassVar[int]
    code: str
    title: str
    message: str
    field: str
    limit: str
    def __init__(self, code: _Optional[str] = ..., title: _Optional[str] = ..., message: _Optional[str] = ..., field: _Optional[str] = ..., limit: _Optional[str] = ...) -> None: ...

class StreamResponse(_message.Message):
    __slots__ = ("window_id", "result", "error", "duplicate")
    WINDOW_ID_FIELD_NUMBER: _ClassVar[int]
    RESULT_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    DUPLICATE_FIELD_NUMBER: _ClassVar[int]
    window_id: str
    result: _result_pb2.GroundedResult
    error: Error
    duplicate: bool
    def __init__(self, window_id: _Optional[str] = ..., result: _Optional[_Union[_result_pb2.GroundedResult, _Mapping]] = ..., error: _Optional[_Union[Error, _Mapping]] = ..., duplicate: _Optional[bool] = ...) -> None: ...

class FinalizeRequest(_message.Message):
    __slots__ = ("robot_id", "recording_id")
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    RECORDING_ID_FIELD_NUMBER: _ClassVar[int]
    robot_id: str
    recording_id: str
    def __init__(self, robot_id: _Optional[str] = ..., recording_id: _Optional[str] = ...) -> None: ...

class FinalizeResponse(_message.Message):
    __slots__ = ("robot_id", "recording_id", "windows_applied", "speeds", "matches")
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    RECORDING_ID_FIELD_NUMBER: _ClassVar[int]
    WINDOWS_APPLIED_FIELD_NUMBER: _ClassVar[int]
    SPEEDS_FIELD_NUMBER: _ClassVar[int]
    MATCHES_FIELD_NUMBER: _ClassVar[int]
    robot_id: str
    recording_id: str
    windows_applied: int
    speeds: _containers.RepeatedCompositeFieldContainer[_result_pb2.Fact]
    matches: _containers.RepeatedCompositeFieldContainer[_result_pb2.Fact]
    def __init__(self, robot_id: _Optional[str] = ..., recording_id: _Optional[str] = ..., windows_applied: _Optional[int] = ..., speeds: _Optional[_Iterable[_Union[_result_pb2.Fact, _Mapping]]] = ..., matches: _Optional[_Iterable[_Union[_result_pb2.Fact, _Mapping]]] = ...) -> None: ...
