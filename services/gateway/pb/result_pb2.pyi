# ruff: noqa
# mypy: ignore-errors
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class FactKind(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    FACT_KIND_UNSPECIFIED: _ClassVar[FactKind]
    FACT_KIND_BUILDING: _ClassVar[FactKind]
    FACT_KIND_PATH: _ClassVar[FactKind]
    FACT_KIND_PERSON: _ClassVar[FactKind]
    FACT_KIND_CAR: _ClassVar[FactKind]
    FACT_KIND_COUNT: _ClassVar[FactKind]
FACT_KIND_UNSPECIFIED: FactKind
FACT_KIND_BUILDING: FactKind
FACT_KIND_PATH: FactKind
FACT_KIND_PERSON: FactKind
FACT_KIND_CAR: FactKind
FACT_KIND_COUNT: FactKind

class CandidateEvidence(_message.Message):
    __slots__ = ("osm_id", "name", "probability", "address")
    OSM_ID_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    PROBABILITY_FIELD_NUMBER: _ClassVar[int]
    ADDRESS_FIELD_NUMBER: _ClassVar[int]
    osm_id: str
    name: str
    probability: float
    address: str
    def __init__(self, osm_id: _Optional[str] = ..., name: _Optional[str] = ..., probability: _Optional[float] = ..., address: _Optional[str] = ...) -> None: ...

class Fact(_message.Message):
    __slots__ = ("kind", "track_id", "osm_id", "name", "probability", "usage", "surface", "speed_kmh", "speed_sigma_kmh", "n_observations", "evidence", "distance_m", "bearing_deg", "address")
    KIND_FIELD_NUMBER: _ClassVar[int]
    TRACK_ID_FIELD_NUMBER: _ClassVar[int]
    OSM_ID_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    PROBABILITY_FIELD_NUMBER: _ClassVar[int]
    USAGE_FIELD_NUMBER: _ClassVar[int]
    SURFACE_FIELD_NUMBER: _ClassVar[int]
    SPEED_KMH_FIELD_NUMBER: _ClassVar[int]
    SPEED_SIGMA_KMH_FIELD_NUMBER: _ClassVar[int]
    N_OBSERVATIONS_FIELD_NUMBER: _ClassVar[int]
    EVIDENCE_FIELD_NUMBER: _ClassVar[int]
    DISTANCE_M_FIELD_NUMBER: _ClassVar[int]
    BEARING_DEG_FIELD_NUMBER: _ClassVar[int]
    ADDRESS_FIELD_NUMBER: _ClassVar[int]
    kind: FactKind
    track_id: str
    osm_id: str
    name: str
    probability: float
    usage: str
    surface: str
    speed_kmh: float
    speed_sigma_kmh: float
    n_observations: int
    evidence: _containers.RepeatedCompositeFieldContainer[CandidateEvidence]
    distance_m: float
    bearing_deg: float
    address: str
    def __init__(self, kind: _Optional[_Union[FactKind, str]] = ..., track_id: _Optional[str] = ..., osm_id: _Optional[str] = ..., name: _Optional[str] = ..., probability: _Optional[float] = ..., usage: _Optional[str] = ..., surface: _Optional[str] = ..., speed_kmh: _Optional[float] = ..., speed_sigma_kmh: _Optional[float] = ..., n_observations: _Optional[int] = ..., evidence: _Optional[_Iterable[_Union[CandidateEvidence, _Mapping]]] = ..., distance_m: _Optional[float] = ..., bearing_deg: _Optional[float] = ..., address: _Optional[str] = ...) -> None: ...

class AugmentationReport(_message.Message):
    __slots__ = ("path", "repairs", "repaired", "reason", "baseline", "baseline_reason")
    PATH_FIELD_NUMBER: _ClassVar[int]
    REPAIRS_FIELD_NUMBER: _ClassVar[int]
    REPAIRED_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    BASELINE_FIELD_NUMBER: _ClassVar[int]
    BASELINE_REASON_FIELD_NUMBER: _ClassVar[int]
    path: str
    repairs: int
    repaired: _containers.RepeatedScalarFieldContainer[str]
    reason: str
    baseline: str
    baseline_reason: str
    def __init__(self, path: _Optional[str] = ..., repairs: _Optional[int] = ..., repaired: _Optional[_Iterable[str]] = ..., reason: _Optional[str] = ..., baseline: _Optional[str] = ..., baseline_reason: _Optional[str] = ...) -> None: ...

class GroundedResult(_message.Message):
    __slots__ = ("window_id", "description", "facts", "counts", "skipped", "timings_ms", "augmentation")
    class CountsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: int
        def __init__(self, key: _Optional[str] = ..., value: _Optional[int] = ...) -> None: ...
    class SkippedEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: int
        def __init__(self, key: _Optional[str] = ..., value: _Optional[int] = ...) -> None: ...
    class TimingsMsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    WINDOW_ID_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTION_FIELD_NUMBER: _ClassVar[int]
    FACTS_FIELD_NUMBER: _ClassVar[int]
    COUNTS_FIELD_NUMBER: _ClassVar[int]
    SKIPPED_FIELD_NUMBER: _ClassVar[int]
    TIMINGS_MS_FIELD_NUMBER: _ClassVar[int]
    AUGMENTATION_FIELD_NUMBER: _ClassVar[int]
    window_id: str
    description: str
    facts: _containers.RepeatedCompositeFieldContainer[Fact]
    counts: _containers.ScalarMap[str, int]
    skipped: _containers.ScalarMap[str, int]
    timings_ms: _containers.ScalarMap[str, float]
    augmentation: AugmentationReport
    def __init__(self, window_id: _Optional[str] = ..., description: _Optional[str] = ..., facts: _Optional[_Iterable[_Union[Fact, _Mapping]]] = ..., counts: _Optional[_Mapping[str, int]] = ..., skipped: _Optional[_Mapping[str, int]] = ..., timings_ms: _Optional[_Mapping[str, float]] = ..., augmentation: _Optional[_Union[AugmentationReport, _Mapping]] = ...) -> None: ...
