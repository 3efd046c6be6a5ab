"""Compose the stages of a window: perception -> grounding (projection inside) -> augmentation.

Each stage sits behind a small protocol and is either *local* (an in-process
call into the core) or *remote* (an ``httpx.AsyncClient`` to that stage's
service), chosen by :class:`PipelineConfig` alone; the results are identical
either way. State lives in a :class:`pgg.state.StateStore`; a window is read,
computed in Python and committed atomically, exactly once by ``window_id``
(:func:`pgg.state.apply.apply_records`: the stored record bytes go to the
grounding stage as they are, so a remote one forwards them undecoded).

The stage protocols, local stages, limits and wire models live in
:mod:`pgg.stages`; the httpx clients of the remote stages in
:mod:`pgg.stage_clients` (the core's HTTP client module). Their names are
re-exported here.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pgg.augment.llm import LlmSettings
from pgg.augment.rewrite import AugmentSettings
from pgg.augment.vlm import VlmSettings
from pgg.errors import NotFound
from pgg.grounding.config import config_by_name
from pgg.grounding.window import (
    GroundingConfig,
    RecordingState,
    touched_tracks,
    tracker_tracks,
)
from pgg.osm.isolated import MapLoadLimits
from pgg.osm.load import BUNDLED_MAP
from pgg.perception.models import MODEL_NAMES, ModelSet
from pgg.perception.stage import PerceptionConfig
from pgg.schemas import AugmentationReport, GroundedResult, Window
from pgg.stage_clients import (
    RemoteAugmentation,
    RemoteGrounding,
    RemotePerception,
    RemoteStage,
)
from pgg.stages import (
    MAP_FORMATS,
    AugmentationStage,
    AugmentRequest,
    AugmentResponse,
    FactsRequest,
    FactsResponse,
    FinalizeResult,
    GroundingStage,
    GroundRequest,
    GroundResponse,
    LocalAugmentation,
    LocalGrounding,
    LocalPerception,
    MapInfo,
    PerceptionStage,
    TracksResult,
    WindowLimits,
    check_limits,
    records_from_wire,
    records_to_wire,
    state_facts,
)
from pgg.state import RecordingKey, StateStore, store_from_url
from pgg.state.apply import apply_records
from pgg.state.maps import MapRegistry, registry_from_url
from pgg.state.records import decode_state, decode_trackers

# --------------------------------------------------------------------------- pipeline


@dataclass(frozen=True)
class Submitted:
    """A processed window: the stored result JSON and whether it was a duplicate."""

    body: bytes
    duplicate: bool
    skipped: Mapping[str, int] = field(default_factory=dict)
    """Detections skipped, per reason, by this call's grounding (empty for a duplicate)."""
    augmentation: AugmentationReport | None = None
    """How this call's description was produced (None for a duplicate)."""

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
    """What every transport (REST, gRPC, CLI) calls; stages and store are injected.

    With a map registry (``maps``: the Redis deployments, where several gateways
    and grounding replicas serve one fleet) a replaced map is published there,
    and every grounding call names the fleet's current map, read from the
    registry at most every ``map_check_s`` seconds, so that a stage holding
    another one follows it (:meth:`pgg.stages.LocalGrounding.use_map`). A
    replacement reaches every replica within about ``map_check_s``.
    """

    def __init__(self, store: StateStore, grounding: GroundingStage, *,
                 perception: PerceptionStage | None = None,
                 augmentation: AugmentationStage | None = None,
                 config: GroundingConfig | None = None, limits: WindowLimits | None = None,
                 finished_ttl_s: float = 86400.0, maps: MapRegistry | None = None,
                 map_check_s: float = 1.0) -> None:
        self.store = store
        self.grounding = grounding
        self.perception: PerceptionStage = perception or LocalPerception()
        self.augmentation: AugmentationStage = augmentation or LocalAugmentation()
        self.config = config or GroundingConfig()
        self.limits = limits or WindowLimits()
        self.finished_ttl_s = finished_ttl_s
        self.maps = maps
        self.map_check_s = map_check_s
        self._fleet_map: str | None = None
        self._fleet_map_at = -math.inf

    async def fleet_map(self) -> str | None:
        """SHA-256 of the fleet's current map (None: no registry, or none published),
        cached for ``map_check_s``.

        Raises:
            UpstreamUnavailable: the registry is down.
        """
        if self.maps is None:
            return None
        now = time.monotonic()
        if now - self._fleet_map_at >= self.map_check_s:
            self._fleet_map, self._fleet_map_at = await self.maps.current(), now
        return self._fleet_map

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

        # The records go to the grounding stage as read and come back as it encodes
        # them: the remote stage forwards them undecoded (the local one decodes).
        fleet_map = await self.fleet_map()
        skipped: dict[str, int] = {}
        report: list[AugmentationReport] = []  # the applied attempt's, for the metrics

        async def compute(records: Mapping[str, bytes]) -> tuple[bytes, dict[str, bytes]]:
            t2 = time.perf_counter()
            result, new_records = await self.grounding.ground_records(seen, records,
                                                                      map_sha256=fleet_map)
            t3 = time.perf_counter()
            skipped.clear()  # a retried attempt's (after a version conflict) replaces it
            skipped.update(result.skipped)
            augmented = await self.augmentation.augment(seen, result.facts, result.counts)
            report[:] = [augmented.report]
            t4 = time.perf_counter()
            timings = {"perception": (t1 - t0) * 1e3, "grounding": (t3 - t2) * 1e3,
                       "augmentation": (t4 - t3) * 1e3, "total": (t4 - t0) * 1e3}
            grounded = GroundedResult(window_id=result.window_id,
                                      description=augmented.description,
                                      facts=result.facts, counts=result.counts,
                                      skipped=result.skipped, augmentation=augmented.report,
                                      timings_ms={k: round(v, 3) for k, v in timings.items()})
            return grounded.model_dump_json().encode(), new_records

        body, duplicate = await apply_records(
            self.store, key, seen, compute, touched_tracks(seen, self.config),
            more=lambda records: tracker_tracks(seen, decode_trackers(records), self.config))
        return Submitted(body, duplicate, {} if duplicate else skipped,
                         None if duplicate or not report else report[0])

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
        facts = await self.grounding.facts(state, smoothed=True,
                                           map_sha256=await self.fleet_map())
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
        facts = await self.grounding.facts(state, smoothed=False,
                                           map_sha256=await self.fleet_map())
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
        """The grounding stage's map, once it holds the fleet's."""
        return await self.grounding.map_info(map_sha256=await self.fleet_map())

    async def replace_map(self, data: bytes, fmt: str) -> MapInfo:
        """Swap the grounding stage's map; with a registry, publish it to the fleet.

        The stage validates the file first (a bad one changes nothing anywhere).

        Raises:
            InvalidInput: unknown format or unreadable map.
            UpstreamUnavailable: the stage or the registry is down. With the registry
                down after the stage accepted the map, this stage holds the new map
                and the others the old one until the upload is repeated.
        """
        info = await self.grounding.replace_map(data, fmt)
        if self.maps is not None:
            sha = await self.maps.publish(data, fmt)
            self._fleet_map, self._fleet_map_at = sha, time.monotonic()
        return info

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

    async def is_ready(self) -> bool:
        """Whether every check of :meth:`readiness` is ``"ok"`` (what ``/readyz`` and the
        gRPC health status say)."""
        return all(v.startswith("ok") for v in (await self.readiness()).values())

    async def close(self) -> None:
        await self.perception.close()
        await self.grounding.close()
        await self.augmentation.close()
        await self.store.close()
        if self.maps is not None:
            await self.maps.close()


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
    result_ttl_s: float = 600.0
    recording_ttl_s: float = 7 * 86400.0
    finished_ttl_s: float = 86400.0
    map_check_s: float = 1.0  # how often the fleet's map is read from the registry
    stage_timeout_s: float = 10.0
    max_batch: int = 32  # in-process grounding: most windows grounded together
    person_history_max: int | None = 64  # GroundingConfig.person_history_max
    person_window_speed: Literal["smoothed", "filter"] = "smoothed"
    name_languages: tuple[str, ...] = ()  # GroundingConfig.name_languages
    llm: LlmSettings | None = None  # None: the template rewrite (no LLM)
    augment: AugmentSettings | None = None  # the checked rewrite's policy (None: defaults)
    # a remote augmentation stage is waited for stage_timeout_s plus this: its own VLM and
    # LLM deadlines (it answers with the template at the latter)
    augmentation_budget_s: float = 75.0
    model_dir: str | Path | None = None  # None: the weight-free perception defaults
    vlm: VlmSettings | None = None  # None: no VLM baseline for windows without a description
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    model_names: tuple[str, ...] = MODEL_NAMES  # loaded from model_dir
    map_limits: MapLoadLimits = field(default_factory=MapLoadLimits)  # a replacement map's load


def build_pipeline(cfg: PipelineConfig) -> Pipeline:
    """Build the stages and the store named by ``cfg`` (loads the map for local grounding).

    Raises:
        InvalidInput: unknown model, or an unreadable map.
    """
    config = GroundingConfig(association=config_by_name(cfg.model),
                             person_history_max=cfg.person_history_max,
                             person_window_speed=cfg.person_window_speed,
                             name_languages=cfg.name_languages)
    store = store_from_url(cfg.redis_url, result_ttl_s=cfg.result_ttl_s,
                           recording_ttl_s=cfg.recording_ttl_s)
    maps = registry_from_url(cfg.redis_url)
    t = cfg.stage_timeout_s
    grounding: GroundingStage = (
        RemoteGrounding(cfg.grounding_url, cfg.model, timeout_s=t) if cfg.grounding_url
        else LocalGrounding.from_path(cfg.map_path, config, max_batch=cfg.max_batch, maps=maps,
                                      map_limits=cfg.map_limits))
    perception: PerceptionStage = (
        RemotePerception(cfg.perception_url, timeout_s=t) if cfg.perception_url
        else LocalPerception(cfg.perception,
                             models=(ModelSet.load(cfg.model_dir, names=cfg.model_names)
                                     if cfg.model_dir else None)))
    augmentation: AugmentationStage = (
        RemoteAugmentation(cfg.augmentation_url, timeout_s=t + cfg.augmentation_budget_s)
        if cfg.augmentation_url else LocalAugmentation(cfg.llm, cfg.augment, vlm=cfg.vlm))
    return Pipeline(store, grounding, perception=perception, augmentation=augmentation,
                    config=config, limits=cfg.limits, finished_ttl_s=cfg.finished_ttl_s,
                    maps=maps, map_check_s=cfg.map_check_s)

__all__ = [
    "MAP_FORMATS",
    "AugmentRequest",
    "AugmentResponse",
    "AugmentationStage",
    "FactsRequest",
    "FactsResponse",
    "FinalizeResult",
    "GroundRequest",
    "GroundResponse",
    "GroundingStage",
    "LocalAugmentation",
    "LocalGrounding",
    "LocalPerception",
    "MapInfo",
    "PerceptionStage",
    "Pipeline",
    "PipelineConfig",
    "RemoteAugmentation",
    "RemoteGrounding",
    "RemotePerception",
    "RemoteStage",
    "Submitted",
    "TracksResult",
    "WindowLimits",
    "build_pipeline",
    "check_limits",
    "recording_key",
    "records_from_wire",
    "records_to_wire",
    "state_facts",
]
