"""Clients of the stage services (the core's HTTP client module).

Each client implements the same protocol as its local stage
(:mod:`pgg.stages`); upstream problems map back to pgg errors.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import httpx
from pydantic import BaseModel

from pgg.errors import ERROR_TABLE, InvalidInput, PggError, UpstreamUnavailable
from pgg.grounding.window import (
    RecordingState,
    WindowResult,
)
from pgg.http1 import Http1Error, Http1Pool
from pgg.perception.stage import needs_perception
from pgg.schemas import Fact, Window
from pgg.stages import (
    AugmentRequest,
    AugmentResponse,
    FactsRequest,
    FactsResponse,
    GroundRequest,
    GroundResponse,
    MapInfo,
    records_from_wire,
    records_to_wire,
)
from pgg.state.records import META, CorruptRecord, check_records, decode_state, encode_state


class RemoteStage:
    """A client of one stage service; upstream problems map back to pgg errors.

    Plain ``http://`` URLs go through :class:`pgg.http1.Http1Pool` (keep-alive
    HTTP/1.1 over asyncio streams: a fraction of httpx's CPU per call); other
    URLs, or an injected ``transport`` (tests run stage apps in process), through
    an ``httpx.AsyncClient``.
    """

    def __init__(self, name: str, url: str, *, timeout_s: float = 10.0,
                 transport: httpx.AsyncBaseTransport | None = None) -> None:
        self.name, self.url = name, url.rstrip("/")
        self._pool: Http1Pool | None = None
        self._client: httpx.AsyncClient | None = None
        if transport is None and self.url.startswith("http://"):
            self._pool = Http1Pool(self.url, timeout_s=timeout_s)
        else:
            self._client = httpx.AsyncClient(base_url=self.url, timeout=timeout_s,
                                             transport=transport)

    async def call(self, method: str, path: str, body: BaseModel | bytes | None = None,
                   params: Mapping[str, str] | None = None, *,
                   exclude: Mapping[str, Any] | None = None) -> bytes:
        """``body`` (a model is sent as JSON, less its ``exclude`` fields) to ``path``;
        the answer's bytes.

        Raises:
            UpstreamUnavailable: the service cannot be reached. PggError: its problem
                answer (:func:`_upstream_error`).
        """
        content = (body.model_dump_json(exclude=exclude).encode() if isinstance(body, BaseModel)
                   else body)
        headers = {"content-type": "application/json"} if isinstance(body, BaseModel) else {}
        if self._pool is not None:
            try:
                answer = await self._pool.request(method, path, content, headers, params)
            except Http1Error as exc:
                raise UpstreamUnavailable(f"{self.name} stage at {self.url}: {exc}") from exc
            status, reason, data = answer.status_code, answer.reason, answer.content
        else:
            assert self._client is not None
            try:
                resp = await self._client.request(method, path, content=content,
                                                  params=params, headers=headers)
            except httpx.HTTPError as exc:
                raise UpstreamUnavailable(f"{self.name} stage at {self.url}: "
                                          f"{type(exc).__name__}: {exc}") from exc
            status, reason, data = resp.status_code, resp.reason_phrase, resp.content
        if status >= 400:
            raise _upstream_error(self.name, status, reason, data)
        return data

    async def health(self) -> None:
        await self.call("GET", "/healthz")

    async def close(self) -> None:
        if self._pool is not None:
            await self._pool.aclose()
        if self._client is not None:
            await self._client.aclose()


def _upstream_error(stage: str, status: int, reason: str, content: bytes) -> PggError:
    """Rebuild the pgg error a stage service reported as problem+json."""
    try:
        parsed = json.loads(content)
        problem: dict[str, Any] = parsed if isinstance(parsed, dict) else {}
    except ValueError:
        problem = {}
    text = content.decode("utf-8", "replace")
    detail = str(problem.get("detail") or text[:200] or reason)
    by_status = {m.http_status: cls for cls, m in ERROR_TABLE.items() if cls is not PggError}
    cls = by_status.get(status)
    if cls is InvalidInput:
        fld = str(problem.get("field") or "body")
        reason = detail.removeprefix(f"{fld}: ")
        if fld.startswith("records."):  # the state records this side read from its store
            return CorruptRecord(fld.removeprefix("records."), reason)
        return InvalidInput(fld, reason)
    if cls is not None:
        return cls(detail)
    return PggError(f"{stage} stage answered {status}: {detail}")


class RemotePerception(RemoteStage):
    def __init__(self, url: str, **kw: Any) -> None:
        super().__init__("perception", url, **kw)

    async def perceive(self, window: Window) -> Window:
        """The service's answer; a window with nothing to perceive (no images, no
        LiDAR, every depth given) skips the round trip, as the service would return
        it unchanged."""
        if not needs_perception(window):
            return window
        return Window.model_validate_json(await self.call("POST", "/v1/perceive", window))


class RemoteAugmentation(RemoteStage):
    def __init__(self, url: str, **kw: Any) -> None:
        super().__init__("augmentation", url, **kw)

    async def augment(self, window: Window, facts: list[Fact], counts: dict[str, int],
                      ) -> AugmentResponse:
        # The rewrite reads the description and, for the VLM, the frames' images and
        # times; detections stay here (they are most of a window's bytes). Left out of
        # the JSON, they read back as their defaults (none).
        drop = {"detections", "lidar"} | (set() if window.description is None else {"images"})
        req = AugmentRequest(window=window, facts=facts, counts=counts)
        out = await self.call("POST", "/v1/augment", req,
                              exclude={"window": {"frames": {"__all__": drop}}})
        return AugmentResponse.model_validate_json(out)


class RemoteGrounding(RemoteStage):
    def __init__(self, url: str, model: str = "default", **kw: Any) -> None:
        super().__init__("grounding", url, **kw)
        self.model = model

    async def ground(self, window: Window, state: RecordingState,
                     ) -> tuple[WindowResult, RecordingState]:
        result, records = await self.ground_records(window, encode_state(state))
        return result, decode_state(records)

    async def ground_records(self, window: Window, records: Mapping[str, bytes], *,
                             map_sha256: str | None = None,
                             ) -> tuple[WindowResult, dict[str, bytes]]:
        """The service's answer, its records passed through undecoded but checked.

        Raises:
            PggError: the service's records are not base64, lack ``"_meta"`` or are
                not framed as state records (:func:`check_records`): a broken or
                mismatched grounding service, reported naming it and its URL.
        """
        req = GroundRequest(model=self.model, window=window, records=records_to_wire(records),
                            map_sha256=map_sha256)
        out = GroundResponse.model_validate_json(await self.call("POST", "/v1/ground", req))
        try:
            new = records_from_wire(out.records)
            if META not in new:
                raise PggError(f"the state records lack {META!r}")
            check_records(new)
        except PggError as exc:
            raise PggError(f"{self.name} stage at {self.url} returned bad state records: "
                           f"{exc}") from exc
        return WindowResult(out.window_id, out.facts, out.counts, out.skipped), new

    async def facts(self, state: RecordingState, *, smoothed: bool,
                    map_sha256: str | None = None) -> list[Fact]:
        req = FactsRequest(model=self.model, records=records_to_wire(encode_state(state)),
                           smoothed=smoothed, map_sha256=map_sha256)
        return FactsResponse.model_validate_json(await self.call("POST", "/v1/facts", req)).facts

    async def map_info(self, *, map_sha256: str | None = None) -> MapInfo:
        params = None if map_sha256 is None else {"map_sha256": map_sha256}
        return MapInfo.model_validate_json(await self.call("GET", "/v1/maps", params=params))

    async def replace_map(self, data: bytes, fmt: str) -> MapInfo:
        out = await self.call("PUT", "/v1/maps", data, params={"format": fmt})
        return MapInfo.model_validate_json(out)
