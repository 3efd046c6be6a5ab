"""Compose the stages of a window: perception -> grounding (projection inside) -> augmentation.

Each stage sits behind a small protocol and is either *local* (an in-process
call into the core) or *remote* (an ``httpx.AsyncClient`` to that stage's
service), chosen by :class:`PipelineConfig` alone; the results are identical
either way. State lives in a :class:`pgg.state.StateStore`; a window is read,
computed in Python and committed atomically, exactly once by ``window_id``
(:func:`pgg.state.apply.apply_window`).

This is the one client module of the core: the remote stages speak the JSON
wire models defined here (window plus base64 state records in, facts plus new
records out), so the grounding service stays stateless.
"""

from __future__ import annotations

import asyncio
import base64
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import httpx
from pydantic import BaseModel, ConfigDict

from pgg.augment.template import template_description
from pgg.errors import ERROR_TABLE, InvalidInput, NotFound, PggError, UpstreamUnavailable
from pgg.grounding.config import config_by_name
from pgg.grounding.window import (
    GroundingConfig,
    RecordingState,
    WindowResult,
    facts_for,
    finalize,
    ground_window,
    touched_tracks,
)
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.osm.map import OsmMap
from pgg.schemas import Fact, GroundedResult, Window
from pgg.state import RecordingKey, StateStore, store_from_url
from pgg.state.apply import apply_window
from pgg.state.records import decode_state, encode_state

MAP_FORMATS: dict[str, str] = {
    "osm": ".osm", "osm.gz": ".osm.gz", "osm.bz2": ".osm.bz2", "pbf": ".osm.pbf",
    "osm.pbf": ".osm.pbf", "geojson": ".geojson", "json": ".json"}
"""Upload format names (``PUT /v1/maps?format=``) -> the file suffix :func:`load_map` reads."""


# --------------------------------------------------------------------------- limits


@dataclass(frozen=True)
class WindowLimits:
    """Per-window limits a transport enforces after parsing (operator-facing names)."""

    max_frames: int = 2000
    max_detections_per_frame: int = 1000
    max_image_px: int = 50_000_000


def check_limits(window: Window, limits: WindowLimits) -> None:
    """Reject a window over a limit.

    Raises:
        InvalidInput: naming the field (``frames``, ``frames[i].detections``,
            ``camera``) and the setting that bounds it.
    """
    if len(window.frames) > limits.max_frames:
        raise InvalidInput("frames", f"{len(window.frames)} frames exceed the limit "
                                     f"PGG_MAX_FRAMES={limits.max_frames}")
    for i, frame in enumerate(window.frames):
        if len(frame.detections) > limits.max_detections_per_frame:
            raise InvalidInput(f"frames[{i}].detections",
                               f"{len(frame.detections)} detections exceed the limit "
                               f"PGG_MAX_DETECTIONS_PER_FRAME={limits.max_detections_per_frame}")
    px = window.camera.width_px * window.camera.height_px
    if px > limits.max_image_px:
        raise InvalidInput("camera", f"image of {window.camera.width_px}x"
                                     f"{window.camera.height_px} = {px} px exceeds the limit "
                                     f"PGG_MAX_IMAGE_PX={limits.max_image_px}")


# --------------------------------------------------------------------------- wire models


class _Wire(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MapInfo(_Wire):
    """The map a grounding stage holds."""

    source: str | None
    origin_lat_deg: float
    origin_lon_deg: float
    buildings: int
    named_buildings: int
    paths: int
    loaded_at_unix_s: float


class GroundRequest(_Wire):
    """Remote grounding input: the window and the partial state as base64 records."""

    model: str
    window: Window
    records: dict[str, str]


class GroundResponse(_Wire):
    """Remote grounding output: the window's facts and the new state records."""

    window_id: str
    facts: list[Fact]
    counts: dict[str, int]
    skipped: dict[str, int]
    records: dict[str, str]


class FactsRequest(_Wire):
    """Facts of a stored recording: current (``smoothed=False``) or RTS-smoothed."""

    model: str
    records: dict[str, str]
    smoothed: bool


class FactsResponse(_Wire):
    facts: list[Fact]


class AugmentRequest(_Wire):
    window: Window
    facts: list[Fact]
    counts: dict[str, int]


class AugmentResponse(_Wire):
    description: str


class FinalizeResult(_Wire):
    """A finished recording: RTS-smoothed person speeds and the final OSM matches."""

    robot_id: str
    recording_id: str
    windows_applied: int
    speeds: list[Fact]
    matches: list[Fact]


class TracksResult(_Wire):
    """Every stored track of a recording, as its current fact."""

    robot_id: str
    recording_id: str
    windows_applied: int
    n_persons: int
    tracks: list[Fact]


def records_to_wire(records: Mapping[str, bytes]) -> dict[str, str]:
    """State records as base64 text (JSON-safe, no pickles)."""
    return {name: base64.b64encode(data).decode("ascii") for name, data in records.items()}


def records_from_wire(records: Mapping[str, str]) -> dict[str, bytes]:
    """Inverse of :func:`records_to_wire`.

    Raises:
        InvalidInput: naming ``records.<name>`` if it is not base64.
    """
    out: dict[str, bytes] = {}
    for name, text in records.items():
        try:
            out[name] = base64.b64decode(text, validate=True)
        except ValueError as exc:
            raise InvalidInput(f"records.{name}", "not valid base64") from exc
    return out


# --------------------------------------------------------------------------- stages


class PerceptionStage(Protocol):
    """Detections from images (pass-through until the perception issue lands)."""

    async def perceive(self, window: Window) -> Window: ...
    async def health(self) -> None: ...
    async def close(self) -> None: ...


class GroundingStage(Protocol):
    """Projection + OSM association + person speeds; holds the map."""

    async def ground(self, window: Window, state: RecordingState,
                     ) -> tuple[WindowResult, RecordingState]: ...
    async def facts(self, state: RecordingState, *, smoothed: bool) -> list[Fact]: ...
    async def map_info(self) -> MapInfo: ...
    async def replace_map(self, data: bytes, fmt: str) -> MapInfo: ...
    async def health(self) -> None: ...
    async def close(self) -> None: ...


class AugmentationStage(Protocol):
    """The grounded description (template until the LLM issue lands)."""

    async def augment(self, window: Window, facts: list[Fact], counts: dict[str, int]) -> str: ...
    async def health(self) -> None: ...
    async def close(self) -> None: ...


def state_facts(osm_map: OsmMap, state: RecordingState, config: GroundingConfig, *,
                smoothed: bool) -> list[Fact]:
    """Facts of every track in ``state``: OSM matches, then person speeds.

    With ``smoothed`` the speeds are RTS-smoothed over the whole history
    (persons with one observation are left out), else the filter's current ones.
    """
    matches = facts_for(osm_map, {n: n.split(":", 1)[0] for n in state.beliefs}, state.beliefs, {})
    if smoothed:
        persons = finalize(state, config)
    else:
        persons = facts_for(osm_map, dict.fromkeys(state.persons, "person"), {}, state.persons)
    return matches + sorted(persons, key=lambda f: f.track_id)


class LocalPerception:
    async def perceive(self, window: Window) -> Window:
        return window

    async def health(self) -> None:
        return None

    async def close(self) -> None:
        return None


class LocalAugmentation:
    async def augment(self, window: Window, facts: list[Fact], counts: dict[str, int]) -> str:
        return template_description(facts, counts)

    async def health(self) -> None:
        return None

    async def close(self) -> None:
        return None


class LocalGrounding:
    """In-process grounding on a map that :meth:`replace_map` swaps atomically."""

    def __init__(self, osm_map: OsmMap, config: GroundingConfig | None = None) -> None:
        self._map = osm_map
        self._config = config or GroundingConfig()
        self._loaded_at = time.time()
        self._swap = asyncio.Lock()

    @property
    def osm_map(self) -> OsmMap:
        return self._map

    async def ground(self, window: Window, state: RecordingState, *,
                     config: GroundingConfig | None = None,
                     ) -> tuple[WindowResult, RecordingState]:
        """Ground on the current map (``config`` overrides the stage's own, per request)."""
        return ground_window(self._map, window, state, config or self._config)

    async def facts(self, state: RecordingState, *, smoothed: bool,
                    config: GroundingConfig | None = None) -> list[Fact]:
        return state_facts(self._map, state, config or self._config, smoothed=smoothed)

    async def map_info(self) -> MapInfo:
        s = self._map.summary()
        origin: dict[str, float] = s["origin"]  # type: ignore[assignment]
        return MapInfo(source=s["source"], origin_lat_deg=origin["lat_deg"],  # type: ignore[arg-type]
                       origin_lon_deg=origin["lon_deg"], buildings=s["buildings"],  # type: ignore[arg-type]
                       named_buildings=s["named_buildings"], paths=s["paths"],  # type: ignore[arg-type]
                       loaded_at_unix_s=self._loaded_at)

    async def replace_map(self, data: bytes, fmt: str) -> MapInfo:
        """Load ``data`` as a ``fmt`` file; swap only if it loads (else the old map stays).

        Raises:
            InvalidInput: ``format`` unknown, or ``map`` unreadable / empty.
        """
        suffix = MAP_FORMATS.get(fmt)
        if suffix is None:
            raise InvalidInput("format", f"unknown map format {fmt!r}; valid: "
                                         f"{', '.join(MAP_FORMATS)}")
        async with self._swap:
            new_map = await asyncio.to_thread(_load_bytes, data, suffix)
            self._map, self._loaded_at = new_map, time.time()
        return await self.map_info()

    async def health(self) -> None:
        return None

    async def close(self) -> None:
        return None


def _load_bytes(data: bytes, suffix: str) -> OsmMap:
    with tempfile.TemporaryDirectory(prefix="pgg-map-") as tmp:
        path = Path(tmp) / f"upload{suffix}"
        path.write_bytes(data)
        return load_map(path)


class RemoteStage:
    """An httpx client to one stage service; upstream problems map back to pgg errors."""

    def __init__(self, name: str, url: str, *, timeout_s: float = 10.0,
                 transport: httpx.AsyncBaseTransport | None = None) -> None:
        self.name, self.url = name, url.rstrip("/")
        self._client = httpx.AsyncClient(base_url=self.url, timeout=timeout_s,
                                         transport=transport)

    async def call(self, method: str, path: str, body: BaseModel | bytes | None = None,
                   params: Mapping[str, str] | None = None) -> bytes:
        content = body.model_dump_json().encode() if isinstance(body, BaseModel) else body
        headers = {"content-type": "application/json"} if isinstance(body, BaseModel) else {}
        try:
            resp = await self._client.request(method, path, content=content, params=params,
                                              headers=headers)
        except httpx.HTTPError as exc:
            raise UpstreamUnavailable(f"{self.name} stage at {self.url}: "
                                      f"{type(exc).__name__}: {exc}") from exc
        if resp.status_code >= 400:
            raise _upstream_error(self.name, resp)
        return resp.content

    async def health(self) -> None:
        await self.call("GET", "/healthz")

    async def close(self) -> None:
        await self._client.aclose()


def _upstream_error(stage: str, resp: httpx.Response) -> PggError:
    """Rebuild the pgg error a stage service reported as problem+json."""
    try:
        problem: dict[str, Any] = resp.json()
    except ValueError:
        problem = {}
    detail = str(problem.get("detail") or resp.text[:200] or resp.reason_phrase)
    by_status = {m.http_status: cls for cls, m in ERROR_TABLE.items() if cls is not PggError}
    cls = by_status.get(resp.status_code)
    if cls is InvalidInput:
        fld = str(problem.get("field") or "body")
        return InvalidInput(fld, detail.removeprefix(f"{fld}: "))
    if cls is not None:
        return cls(detail)
    return PggError(f"{stage} stage answered {resp.status_code}: {detail}")


class RemotePerception(RemoteStage):
    def __init__(self, url: str, **kw: Any) -> None:
        super().__init__("perception", url, **kw)

    async def perceive(self, window: Window) -> Window:
        return Window.model_validate_json(await self.call("POST", "/v1/perceive", window))


class RemoteAugmentation(RemoteStage):
    def __init__(self, url: str, **kw: Any) -> None:
        super().__init__("augmentation", url, **kw)

    async def augment(self, window: Window, facts: list[Fact], counts: dict[str, int]) -> str:
        req = AugmentRequest(window=window, facts=facts, counts=counts)
        out = await self.call("POST", "/v1/augment", req)
        return AugmentResponse.model_validate_json(out).description


class RemoteGrounding(RemoteStage):
    def __init__(self, url: str, model: str = "default", **kw: Any) -> None:
        super().__init__("grounding", url, **kw)
        self.model = model

    async def ground(self, window: Window, state: RecordingState,
                     ) -> tuple[WindowResult, RecordingState]:
        req = GroundRequest(model=self.model, window=window,
                            records=records_to_wire(encode_state(state)))
        out = GroundResponse.model_validate_json(await self.call("POST", "/v1/ground", req))
        result = WindowResult(out.window_id, out.facts, out.counts, out.skipped)
        return result, decode_state(records_from_wire(out.records))

    async def facts(self, state: RecordingState, *, smoothed: bool) -> list[Fact]:
        req = FactsRequest(model=self.model, records=records_to_wire(encode_state(state)),
                           smoothed=smoothed)
        return FactsResponse.model_validate_json(await self.call("POST", "/v1/facts", req)).facts

    async def map_info(self) -> MapInfo:
        return MapInfo.model_validate_json(await self.call("GET", "/v1/maps"))

    async def replace_map(self, data: bytes, fmt: str) -> MapInfo:
        out = await self.call("PUT", "/v1/maps", data, params={"format": fmt})
        return MapInfo.model_validate_json(out)


# --------------------------------------------------------------------------- pipeline


@dataclass(frozen=True)
class Submitted:
    """A processed window: the stored result JSON and whether it was a duplicate."""

    body: bytes
    duplicate: bool

    @property
    def result(self) -> GroundedResult:
        return GroundedResult.model_validate_json(self.body)


def recording_key(robot_id: str, recording_id: str) -> RecordingKey:
    """A validated :class:`RecordingKey`.

    Raises:
        InvalidInput: naming ``robot_id`` or ``recording_id``.
    """
    return RecordingKey(robot_id, recording_id)


class Pipeline:
    """What every transport (REST, gRPC, CLI) calls; stages and store are injected."""

    def __init__(self, store: StateStore, grounding: GroundingStage, *,
                 perception: PerceptionStage | None = None,
                 augmentation: AugmentationStage | None = None,
                 config: GroundingConfig | None = None, limits: WindowLimits | None = None,
                 finished_ttl_s: float = 86400.0) -> None:
        self.store = store
        self.grounding = grounding
        self.perception: PerceptionStage = perception or LocalPerception()
        self.augmentation: AugmentationStage = augmentation or LocalAugmentation()
        self.config = config or GroundingConfig()
        self.limits = limits or WindowLimits()
        self.finished_ttl_s = finished_ttl_s

    async def submit(self, window: Window) -> Submitted:
        """Ground one window exactly once; a duplicate ``window_id`` gets the stored result.

        Raises:
            InvalidInput: over a limit or bad geometry. Conflict: a late window
            (seq not after the last applied). UpstreamUnavailable: store or stage down.
        """
        check_limits(window, self.limits)
        key = recording_key(window.robot_id, window.recording_id)
        t0 = time.perf_counter()
        seen = await self.perception.perceive(window)
        t1 = time.perf_counter()

        async def compute(state: RecordingState) -> tuple[bytes, RecordingState]:
            t2 = time.perf_counter()
            result, new_state = await self.grounding.ground(seen, state)
            t3 = time.perf_counter()
            text = await self.augmentation.augment(seen, result.facts, result.counts)
            t4 = time.perf_counter()
            timings = {"perception": (t1 - t0) * 1e3, "grounding": (t3 - t2) * 1e3,
                       "augmentation": (t4 - t3) * 1e3, "total": (t4 - t0) * 1e3}
            grounded = GroundedResult(window_id=result.window_id, description=text,
                                      facts=result.facts, counts=result.counts,
                                      skipped=result.skipped,
                                      timings_ms={k: round(v, 3) for k, v in timings.items()})
            return grounded.model_dump_json().encode(), new_state

        body, duplicate = await apply_window(self.store, key, seen, compute,
                                             touched_tracks(seen, self.config))
        return Submitted(body, duplicate)

    async def process(self, window: Window) -> GroundedResult:
        """:meth:`submit` returning the parsed :class:`GroundedResult`."""
        return (await self.submit(window)).result

    async def _state(self, key: RecordingKey) -> RecordingState:
        records = await self.store.tracks(key)
        if not records:
            raise NotFound(f"recording {key.robot_id}/{key.recording_id} has no stored state "
                           "(never posted, erased or expired)")
        return decode_state(records)

    async def finalize(self, key: RecordingKey) -> FinalizeResult:
        """RTS-smoothed speeds and final matches; the recording then expires after the TTL.

        Raises:
            NotFound: unknown (or erased / expired) recording.
        """
        state = await self._state(key)
        facts = await self.grounding.facts(state, smoothed=True)
        await self.store.finish(key, self.finished_ttl_s)
        return FinalizeResult(robot_id=key.robot_id, recording_id=key.recording_id,
                              windows_applied=state.windows_applied,
                              speeds=[f for f in facts if f.kind == "person"],
                              matches=[f for f in facts if f.kind != "person"])

    async def tracks(self, key: RecordingKey) -> TracksResult:
        """Current fact of every stored track.

        Raises:
            NotFound: unknown recording.
        """
        state = await self._state(key)
        facts = await self.grounding.facts(state, smoothed=False)
        return TracksResult(robot_id=key.robot_id, recording_id=key.recording_id,
                            windows_applied=state.windows_applied, n_persons=state.n_persons,
                            tracks=facts)

    async def erase(self, key: RecordingKey) -> int:
        """Delete every stored key of the recording (personal data); returns the count.

        Raises:
            NotFound: nothing was stored.
        """
        n = await self.store.erase(key)
        if n == 0:
            raise NotFound(f"recording {key.robot_id}/{key.recording_id} has no stored state")
        return n

    async def map_info(self) -> MapInfo:
        return await self.grounding.map_info()

    async def replace_map(self, data: bytes, fmt: str) -> MapInfo:
        return await self.grounding.replace_map(data, fmt)

    async def readiness(self) -> dict[str, str]:
        """Check the store and each stage; check name -> ``"ok"`` or the failure."""
        checks: dict[str, str] = {}
        try:
            checks["state_store"] = f"ok ({await self.store.ping() * 1e3:.2f} ms)"
        except Exception as exc:  # a readiness probe reports, never raises
            checks["state_store"] = f"{type(exc).__name__}: {exc}"
        stages: dict[str, Any] = {"perception": self.perception, "grounding": self.grounding,
                                  "augmentation": self.augmentation}
        for name, stage in stages.items():
            try:
                await stage.health()
                checks[name] = "ok"
            except Exception as exc:
                checks[name] = f"{type(exc).__name__}: {exc}"
        return checks

    async def close(self) -> None:
        await self.perception.close()
        await self.grounding.close()
        await self.augmentation.close()
        await self.store.close()


@dataclass(frozen=True)
class PipelineConfig:
    """Everything :func:`build_pipeline` needs; a stage URL of ``None`` means local."""

    map_path: str | Path = BUNDLED_MAP
    model: str = "default"
    redis_url: str | None = None
    perception_url: str | None = None
    grounding_url: str | None = None
    augmentation_url: str | None = None
    limits: WindowLimits = field(default_factory=WindowLimits)
    result_ttl_s: float = 3600.0
    recording_ttl_s: float = 7 * 86400.0
    finished_ttl_s: float = 86400.0
    stage_timeout_s: float = 10.0


def build_pipeline(cfg: PipelineConfig) -> Pipeline:
    """Build the stages and the store named by ``cfg`` (loads the map for local grounding).

    Raises:
        InvalidInput: unknown model, or an unreadable map.
    """
    config = GroundingConfig(association=config_by_name(cfg.model))
    store = store_from_url(cfg.redis_url, result_ttl_s=cfg.result_ttl_s,
                           recording_ttl_s=cfg.recording_ttl_s)
    t = cfg.stage_timeout_s
    grounding: GroundingStage = (
        RemoteGrounding(cfg.grounding_url, cfg.model, timeout_s=t) if cfg.grounding_url
        else LocalGrounding(load_map(cfg.map_path), config))
    perception: PerceptionStage = (RemotePerception(cfg.perception_url, timeout_s=t)
                                   if cfg.perception_url else LocalPerception())
    augmentation: AugmentationStage = (RemoteAugmentation(cfg.augmentation_url, timeout_s=t)
                                       if cfg.augmentation_url else LocalAugmentation())
    return Pipeline(store, grounding, perception=perception, augmentation=augmentation,
                    config=config, limits=cfg.limits, finished_ttl_s=cfg.finished_ttl_s)
