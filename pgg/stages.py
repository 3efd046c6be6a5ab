"""Stage protocols, their in-process implementations, limits and the stage wire models.

A remote stage service and its client (:mod:`pgg.stage_clients`) speak these JSON
models: window plus base64 state records in, facts plus new records out, so the
grounding service stays stateless.
"""

from __future__ import annotations

import asyncio
import base64
import tempfile
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated, Literal, Protocol

from pydantic import BaseModel, ConfigDict, Field

from pgg.augment.llm import ChatClient, LlmSettings
from pgg.augment.rewrite import AugmentSettings, augment
from pgg.augment.template import template_description
from pgg.augment.vlm import VlmClient, VlmSettings
from pgg.errors import InvalidInput, PggError, UpstreamUnavailable
from pgg.grounding.feature_geometry import prepare_map
from pgg.grounding.persons import in_frame
from pgg.grounding.window import (
    GroundingConfig,
    RecordingState,
    WindowResult,
    facts_for,
    finalize,
    ground_windows,
)
from pgg.osm.isolated import MapLoadLimits, load_map_isolated
from pgg.osm.load import load_map
from pgg.osm.map import OsmMap
from pgg.perception.stage import ImagePerception
from pgg.schemas import MAX_DETECTIONS_PER_FRAME, MAX_FRAMES, AugmentationReport, Fact, Window
from pgg.state.maps import MapRegistry, map_sha256
from pgg.state.records import decode_state, encode_state

MAP_FORMATS: dict[str, str] = {
    "osm": ".osm", "osm.gz": ".osm.gz", "osm.bz2": ".osm.bz2", "pbf": ".osm.pbf",
    "osm.pbf": ".osm.pbf", "geojson": ".geojson", "json": ".json"}
"""Upload format names (``PUT /v1/maps?format=``) -> the file suffix :func:`load_map` reads."""


# --------------------------------------------------------------------------- limits


@dataclass(frozen=True)
class WindowLimits:
    """Per-window limits a transport enforces after parsing (operator-facing names).

    ``max_frames`` and ``max_detections_per_frame`` at most the schema's caps
    (:data:`pgg.schemas.MAX_FRAMES`, :data:`pgg.schemas.MAX_DETECTIONS_PER_FRAME`),
    which hold above them.
    """

    max_frames: int = MAX_FRAMES
    max_detections_per_frame: int = MAX_DETECTIONS_PER_FRAME
    max_image_px: int = 50_000_000
    max_image_bytes: int = 16 * 1024 * 1024
    max_images_per_window: int = 200
    max_lidar_points: int = 500_000


def _over(field: str, what: str, setting: str, limit: int) -> InvalidInput:
    """The error of a window over one limit: ``"<what> the limit <setting>=<limit>"``."""
    return InvalidInput(field, f"{what} the limit {setting}={limit}", limit=setting)


def _check_media(window: Window, limits: WindowLimits) -> None:
    n_images = 0
    for i, frame in enumerate(window.frames):
        if frame.images is not None:
            for cam in ("left", "right", "depth"):
                image = getattr(frame.images, cam)
                if image is None:
                    continue
                n_images += 1
                if len(image.data) > limits.max_image_bytes:
                    raise _over(f"frames[{i}].images.{cam}", f"{len(image.data)} bytes exceed",
                                "PGG_MAX_IMAGE_BYTES", limits.max_image_bytes)
        if frame.lidar is not None:
            n_points = len(frame.lidar.points_xyz_f32) // 12
            if n_points > limits.max_lidar_points:
                raise _over(f"frames[{i}].lidar.points_xyz_f32", f"{n_points} points exceed",
                            "PGG_MAX_LIDAR_POINTS", limits.max_lidar_points)
    if n_images > limits.max_images_per_window:
        raise _over("frames", f"{n_images} images exceed", "PGG_MAX_IMAGES_PER_WINDOW",
                    limits.max_images_per_window)


def check_limits(window: Window, limits: WindowLimits) -> None:
    """Reject a window over a limit.

    Raises:
        InvalidInput: naming the field (``frames``, ``frames[i].detections``,
            ``camera``, ``frames[i].images.<camera>``, ``frames[i].lidar...``)
            and, in its message and ``limit``, the setting that bounds it.
    """
    if len(window.frames) > limits.max_frames:
        raise _over("frames", f"{len(window.frames)} frames exceed", "PGG_MAX_FRAMES",
                    limits.max_frames)
    for i, frame in enumerate(window.frames):
        if len(frame.detections) > limits.max_detections_per_frame:
            raise _over(f"frames[{i}].detections", f"{len(frame.detections)} detections exceed",
                        "PGG_MAX_DETECTIONS_PER_FRAME", limits.max_detections_per_frame)
    px = window.camera.width_px * window.camera.height_px
    if px > limits.max_image_px:
        raise _over("camera", f"image of {window.camera.width_px}x{window.camera.height_px} "
                              f"= {px} px exceeds", "PGG_MAX_IMAGE_PX", limits.max_image_px)
    _check_media(window, limits)


# --------------------------------------------------------------------------- wire models


class _Wire(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MapInfo(_Wire):
    """The map a grounding stage holds."""

    source: str | None
    """The file the stage loaded (start-up), or how the map came: ``"PUT /v1/maps
    (pbf)"``, ``"map registry"``."""
    origin_lat_deg: float
    origin_lon_deg: float
    buildings: int
    named_buildings: int
    paths: int
    loaded_at_unix_s: float
    sha256: str | None = None
    """SHA-256 of the map's file (hex): the map's identity across replicas."""


SHA256_PATTERN = r"^[0-9a-f]{64}$"
"""A map file's SHA-256 as pgg names it (:func:`pgg.state.maps.map_sha256`)."""
Sha256Hex = Annotated[str, Field(pattern=SHA256_PATTERN)]
"""A map file's SHA-256, 64 lowercase hex digits (:func:`pgg.state.maps.map_sha256`)."""


class GroundRequest(_Wire):
    """Remote grounding input: the window and the partial state as base64 records."""

    model: str
    window: Window
    records: dict[str, str]
    map_sha256: Sha256Hex | None = None
    """The fleet's map (:mod:`pgg.state.maps`); None: the stage's own."""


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
    map_sha256: Sha256Hex | None = None


class FactsResponse(_Wire):
    facts: list[Fact]


class AugmentRequest(_Wire):
    window: Window
    facts: list[Fact]
    counts: dict[str, int]


class AugmentResponse(_Wire):
    """The grounded description and how it was produced."""

    description: str
    report: AugmentationReport = AugmentationReport()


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
    """Detections, depth and re-ID embeddings from the window's images and LiDAR."""

    async def perceive(self, window: Window) -> Window: ...
    async def health(self) -> None: ...
    async def close(self) -> None: ...


class GroundingStage(Protocol):
    """Projection + OSM association + person speeds; holds the map.

    :meth:`ground_records` is :meth:`ground` on the state's records
    (:mod:`pgg.state.records`): ``encode_state`` of the new state for
    ``decode_state(records)``, so a stage that only forwards records (the remote
    one) need not decode them. ``map_sha256`` names the fleet's map
    (:mod:`pgg.state.maps`); a stage that holds another follows the registry first.
    """

    async def ground(self, window: Window, state: RecordingState,
                     ) -> tuple[WindowResult, RecordingState]: ...
    async def ground_records(self, window: Window, records: Mapping[str, bytes], *,
                             map_sha256: str | None = None,
                             ) -> tuple[WindowResult, dict[str, bytes]]: ...
    async def facts(self, state: RecordingState, *, smoothed: bool,
                    map_sha256: str | None = None) -> list[Fact]: ...
    async def map_info(self, *, map_sha256: str | None = None) -> MapInfo: ...
    async def replace_map(self, data: bytes, fmt: str) -> MapInfo: ...
    async def health(self) -> None: ...
    async def close(self) -> None: ...


class AugmentationStage(Protocol):
    """The grounded description (template until the LLM issue lands)."""

    async def augment(self, window: Window, facts: list[Fact], counts: dict[str, int],
                      ) -> AugmentResponse: ...
    async def health(self) -> None: ...
    async def close(self) -> None: ...


def state_facts(osm_map: OsmMap, state: RecordingState, config: GroundingConfig, *,
                smoothed: bool) -> list[Fact]:
    """Facts of every track in ``state``: OSM matches, then person speeds.

    With ``smoothed`` the speeds are RTS-smoothed over the whole history
    (persons with one observation are left out), else the filter's current ones.
    Person tracks of another map's frame (the map was replaced) are carried over
    to ``osm_map``'s first (:func:`pgg.grounding.persons.in_frame`).
    """
    origin = osm_map.frame.origin
    state = replace(state, persons={name: in_frame(track, origin)
                                    for name, track in state.persons.items()})
    matches = facts_for(osm_map, {n: n.split(":", 1)[0] for n in state.beliefs}, state.beliefs, {},
                        languages=config.name_languages)
    if smoothed:
        persons = finalize(state, config)
    else:
        persons = facts_for(osm_map, dict.fromkeys(state.persons, "person"), {}, state.persons)
    return matches + sorted(persons, key=lambda f: f.track_id)


LocalPerception = ImagePerception
"""The in-process perception stage (:class:`pgg.perception.stage.ImagePerception`):
images and LiDAR to detections with depth; detections-only windows pass through."""


class LocalAugmentation:
    """Rewrite the description in process.

    The baseline is the robot's description; where it sent none and a VLM is
    configured, the VLM's sentence about the window's frames (``baseline="vlm"``;
    a VLM failure leaves ``"none"``). The rewrite is the checked LLM path when a
    chat client is configured (repaired, else the complete template rewrite).
    Without an LLM: a VLM baseline is kept and completed with every fact
    (:func:`~pgg.augment.template.complete_description`); otherwise the template.

    Args:
        llm: the rewrite LLM; None for the template rewrite.
        settings: repair, deadline and prompt policy of the rewrite.
        vlm: the describing VLM; None to leave bare windows without a baseline.
    """

    def __init__(self, llm: LlmSettings | None = None,
                 settings: AugmentSettings | None = None,
                 vlm: VlmSettings | None = None) -> None:
        self._client = ChatClient(llm) if llm is not None else None
        self._vlm = VlmClient(vlm) if vlm is not None else None
        self._settings = settings

    async def augment(self, window: Window, facts: list[Fact], counts: dict[str, int],
                      ) -> AugmentResponse:
        baseline, source, why = await self._baseline(window)
        if self._client is None and source != "vlm":
            return AugmentResponse(description=template_description(facts, counts),
                                   report=AugmentationReport(baseline=source,
                                                             baseline_reason=why))
        done = await augment(baseline, facts, counts, self._client, self._settings)
        return AugmentResponse(description=done.text, report=AugmentationReport(
            path=done.path, repairs=done.repairs, repaired=list(done.repaired),
            reason=done.reason, baseline=source, baseline_reason=why))

    async def _baseline(self, window: Window,
                        ) -> tuple[str | None, Literal["robot", "vlm", "none"], str | None]:
        """The baseline, where it came from and, where the VLM gave none, why."""
        if window.description and window.description.strip():
            return window.description, "robot", None
        if self._vlm is None:
            return None, "none", None
        described = await self._vlm.describe(window)
        if described.text is None:
            return None, "none", f"VLM: {described.reason or 'no description'}"
        return described.text, "vlm", None

    async def health(self) -> None:
        return None

    async def close(self) -> None:
        if self._client is not None:
            await self._client.aclose()
        if self._vlm is not None:
            await self._vlm.aclose()


MAP_RETRY_S = 60.0
"""How long a grounding stage answers with the first failure, without a second try,
when the fleet's map does not load here (a time or memory limit this replica has and
another had not): every window of the fleet names the map, and each would otherwise
start a loader child of its own, for up to ``PGG_MAP_LOAD_TIMEOUT_S``."""


class LocalGrounding:
    """In-process grounding on a map that :meth:`replace_map` swaps atomically.

    Concurrent calls are grounded together: a call queues its window, and the
    queue is flushed from the event loop once the calls ready at the same time
    have joined it (two loop turns later), up to ``max_batch`` windows per
    :func:`~pgg.grounding.window.ground_windows` call, grouped by config. A lone
    call waits for nothing; under load the windows that arrived while a batch was
    computed form the next one. Results and errors are each window's own, the
    same as :func:`~pgg.grounding.window.ground_window` alone.

    A call that names a map (``map_sha256``) other than the one held makes the
    stage follow the registry's current map first (:meth:`use_map`).

    A replacement map (:meth:`replace_map`, :meth:`use_map`) is parsed in a child
    process (:func:`pgg.osm.isolated.load_map_isolated`, bounded by ``map_limits``)
    and indexed in a thread, so the event loop serves windows on the old map
    meanwhile; parsing holds the GIL, indexing mostly does not.

    Args:
        osm_map: the map.
        config: the stage's grounding config (a call may override it).
        max_batch: most windows per batch (1: no batching).
        on_batch: called with each batch's size (metrics); an attribute, settable.
        map_sha256: SHA-256 of ``osm_map``'s file (:func:`pgg.state.maps.map_sha256`);
            None: unknown.
        maps: the fleet's map registry; None: this stage holds its own map only.
        map_limits: time, memory and inflation bounds of loading a replacement map.
        on_map_swap: called in a worker thread once a replacement map is in and the
            old one dropped (a service hands the freed heap back to the OS:
            :func:`services.common.gc_tuning.after_map_swap`); an attribute, settable.
    """

    def __init__(self, osm_map: OsmMap, config: GroundingConfig | None = None, *,
                 max_batch: int = 32, on_batch: Callable[[int], None] | None = None,
                 map_sha256: str | None = None, maps: MapRegistry | None = None,
                 map_limits: MapLoadLimits | None = None,
                 on_map_swap: Callable[[], None] | None = None) -> None:
        if not (isinstance(max_batch, int) and max_batch >= 1):
            raise InvalidInput("max_batch", f"must be an int >= 1, got {max_batch!r}")
        self._map = osm_map
        self._sha = map_sha256
        self._maps = maps
        self._map_limits = map_limits or MapLoadLimits()
        self._config = config or GroundingConfig()
        prepare_map(osm_map, self._config.association)
        self._loaded_at = time.time()
        self._source: str | None = None  # None: the map's own file
        self._swap = asyncio.Lock()
        # (sha, until when, message) of a fleet map that did not load here
        self._failed_map: tuple[str, float, str] | None = None
        self._max_batch = max_batch
        self.on_batch = on_batch
        self.on_map_swap = on_map_swap
        self._queue: list[_Queued] = []
        self._flushing = False

    @classmethod
    def from_path(cls, path: str | Path, config: GroundingConfig | None = None, *,
                  max_batch: int = 32, on_batch: Callable[[int], None] | None = None,
                  maps: MapRegistry | None = None,
                  map_limits: MapLoadLimits | None = None) -> LocalGrounding:
        """The stage on the map file at ``path``, named by its SHA-256.

        Raises:
            InvalidInput: an unreadable map.
        """
        return cls(load_map(path), config, max_batch=max_batch, on_batch=on_batch,
                   map_sha256=map_sha256(Path(path).read_bytes()), maps=maps,
                   map_limits=map_limits)

    @property
    def osm_map(self) -> OsmMap:
        return self._map

    async def ground(self, window: Window, state: RecordingState, *,
                     config: GroundingConfig | None = None,
                     ) -> tuple[WindowResult, RecordingState]:
        """Ground on the current map (``config`` overrides the stage's own, per request)."""
        loop = asyncio.get_running_loop()
        queued = _Queued(window, state, config or self._config, loop.create_future())
        self._queue.append(queued)
        if not self._flushing:
            self._flushing = True
            # One turn for the callbacks ready now to start their requests, one for
            # those requests to reach this queue.
            loop.call_soon(loop.call_soon, self._flush)
        return await queued.future

    def _flush(self) -> None:
        self._flushing = False
        queue, self._queue = self._queue, []
        groups: dict[int, list[_Queued]] = {}
        configs: list[GroundingConfig] = []
        for q in queue:
            # configs are few (per model); equal ones batch together
            k = next((i for i, c in enumerate(configs) if c is q.config or c == q.config),
                     None)
            if k is None:
                k = len(configs)
                configs.append(q.config)
            groups.setdefault(k, []).append(q)
        for k, members in groups.items():
            for start in range(0, len(members), self._max_batch):
                self._run(configs[k], members[start:start + self._max_batch])

    def _run(self, config: GroundingConfig, batch: list[_Queued]) -> None:
        live = [q for q in batch if not q.future.done()]  # a cancelled caller
        if not live:
            return
        if self.on_batch is not None:
            self.on_batch(len(live))
        outs = ground_windows(self._map, [(q.window, q.state) for q in live], config)
        for q, out in zip(live, outs, strict=True):
            if q.future.done():
                continue
            if isinstance(out, Exception):
                q.future.set_exception(out)
            else:
                q.future.set_result(out)

    async def ground_records(self, window: Window, records: Mapping[str, bytes], *,
                             config: GroundingConfig | None = None,
                             map_sha256: str | None = None,
                             ) -> tuple[WindowResult, dict[str, bytes]]:
        """:meth:`ground` on the partial state's records; the new state's records out.

        Raises:
            PggError: a record that does not decode.
            UpstreamUnavailable: the fleet's map cannot be fetched (:meth:`use_map`).
        """
        await self.use_map(map_sha256)
        result, new_state = await self.ground(window, decode_state(records), config=config)
        return result, encode_state(new_state)

    async def facts(self, state: RecordingState, *, smoothed: bool,
                    config: GroundingConfig | None = None,
                    map_sha256: str | None = None) -> list[Fact]:
        await self.use_map(map_sha256)
        return state_facts(self._map, state, config or self._config, smoothed=smoothed)

    async def use_map(self, sha256: str | None) -> None:
        """Follow the fleet's map when a caller names one other than the one held.

        The caller's name may be a little stale (a gateway caches it for a second),
        so the registry decides: the stage swaps in the registry's *current* map,
        or keeps its own if that is current. Maps only move forward: callers
        naming an old and a new map cannot make the stage swap back and forth.
        Queued windows are grounded on the map held when their batch runs.

        Raises:
            UpstreamUnavailable: no registry to fetch from, the registry is down, or
                it no longer holds the file.
            PggError: the registry's file does not load (a bug or a corrupted file).
        """
        if sha256 is None or sha256 == self._sha:
            return
        async with self._swap:
            if sha256 == self._sha:  # another call swapped it in meanwhile
                return
            if self._maps is None:
                raise UpstreamUnavailable(
                    f"the fleet's map is {sha256[:12]}, this grounding stage holds "
                    f"{(self._sha or 'an unnamed map')[:12]} and has no map registry to fetch "
                    "it from (set PGG_REDIS_URL on every grounding replica)")
            current = await self._maps.current()
            if current is None or current == self._sha:
                return  # the caller's name is stale (or nothing was ever published)
            file = await self._maps.fetch(current)
            if file is None or file.format not in MAP_FORMATS:
                raise UpstreamUnavailable(f"the fleet's map {current[:12]} is not in the map "
                                          "registry (expired or never stored)")
            failed = self._failed_map
            if failed is not None and failed[0] == current and time.monotonic() < failed[1]:
                raise PggError(failed[2])  # no second child for every window meanwhile
            try:
                new_map = await asyncio.to_thread(_load_bytes, file.data,
                                                  MAP_FORMATS[file.format], self._config,
                                                  self._map_limits)
            except PggError as exc:
                message = f"the fleet's map {current[:12]} does not load here: {exc}"
                self._failed_map = (current, time.monotonic() + MAP_RETRY_S, message)
                raise PggError(message) from exc
            self._failed_map = None
            self._map, self._loaded_at, self._sha = new_map, time.time(), current
            self._source = "map registry"
            del new_map
        await self._swapped()

    async def map_info(self, *, map_sha256: str | None = None) -> MapInfo:
        """The map held (after following the fleet's ``map_sha256``, see :meth:`use_map`)."""
        await self.use_map(map_sha256)
        s = self._map.summary()
        origin: dict[str, float] = s["origin"]  # type: ignore[assignment]
        return MapInfo(source=self._source or s["source"], origin_lat_deg=origin["lat_deg"],  # type: ignore[arg-type]
                       origin_lon_deg=origin["lon_deg"], buildings=s["buildings"],  # type: ignore[arg-type]
                       named_buildings=s["named_buildings"], paths=s["paths"],  # type: ignore[arg-type]
                       loaded_at_unix_s=self._loaded_at, sha256=self._sha)

    async def replace_map(self, data: bytes, fmt: str) -> MapInfo:
        """Load ``data`` as a ``fmt`` file; swap only if it loads (else the old map stays).

        This stage alone: :meth:`pgg.pipeline.Pipeline.replace_map` publishes the map
        to the fleet once a stage has accepted it.

        Raises:
            InvalidInput: ``format`` unknown, or ``map`` unreadable / empty / over a
                limit of ``map_limits``.
            PggError: the loader process failed for a reason not the file's.
        """
        suffix = MAP_FORMATS.get(fmt)
        if suffix is None:
            raise InvalidInput("format", f"unknown map format {fmt!r}; valid: "
                                         f"{', '.join(MAP_FORMATS)}")
        async with self._swap:
            new_map = await asyncio.to_thread(_load_bytes, data, suffix, self._config,
                                              self._map_limits)
            self._map, self._loaded_at, self._sha = new_map, time.time(), map_sha256(data)
            self._source = f"PUT /v1/maps ({fmt})"  # not the temporary file it was read from
            del new_map
        await self._swapped()
        return await self.map_info()

    async def _swapped(self) -> None:
        """After a swap, with the old map gone (nothing else holds it): the hook."""
        if self.on_map_swap is not None:
            await asyncio.to_thread(self.on_map_swap)

    async def health(self) -> None:
        return None

    async def close(self) -> None:
        return None


@dataclass(frozen=True)
class _Queued:
    """A window waiting in :class:`LocalGrounding`'s queue."""

    window: Window
    state: RecordingState
    config: GroundingConfig
    future: asyncio.Future[tuple[WindowResult, RecordingState]]


def _load_bytes(data: bytes, suffix: str, config: GroundingConfig,
                limits: MapLoadLimits) -> OsmMap:
    """The map in ``data`` (a ``suffix`` file), prepared for ``config`` (in a thread: the
    event loop serves the windows meanwhile, on the old map); parsed in a child process."""
    with tempfile.TemporaryDirectory(prefix="pgg-map-") as tmp:
        path = Path(tmp) / f"upload{suffix}"
        path.write_bytes(data)
        osm_map = load_map_isolated(path, limits)
    prepare_map(osm_map, config.association)
    return osm_map
