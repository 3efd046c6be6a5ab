"""An async client for OpenAI-compatible chat completion servers.

One protocol (``POST <base_url><chat_path>`` with ``{"model", "messages", ...}``,
answer in ``choices[0].message.content``), four servers that differ in path and
auth -- see the :class:`LlmSettings` presets:

==================  =====================================  ==============================
server              chat path                              auth
==================  =====================================  ==============================
Open WebUI          ``/api/chat/completions``              ``Bearer <key>`` (Settings >
                                                           Account > API keys), required
Ollama              ``/v1/chat/completions`` (port 11434)  none (any key is ignored)
vLLM                ``/v1/chat/completions`` (port 8000)   ``Bearer`` if ``--api-key`` set
llama.cpp server    ``/v1/chat/completions`` (port 8080)   ``Bearer`` if ``--api-key`` set
==================  =====================================  ==============================

All four accept ``temperature``, ``seed``, ``max_tokens`` and an OpenAI
``response_format`` of type ``json_schema`` (Open WebUI forwards it to its
backend). Failures are translated at this boundary: a server that cannot be
reached, times out, answers 429/5xx after the retries, answers something that
is not a chat completion, or whose circuit is open raises
:class:`~pgg.errors.UpstreamUnavailable`; a request the server rejects as
malformed or unauthorised (other 4xx) raises :class:`~pgg.errors.InvalidInput`.
"""

from __future__ import annotations

import asyncio
import json
import random
import time
from collections.abc import Awaitable, Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import httpx

from pgg.errors import InvalidInput, UpstreamUnavailable

RETRY_STATUSES = frozenset({408, 429, 500, 502, 503, 504})
"""Answers worth another try: overload, rate limit and transient server errors."""


@dataclass(frozen=True)
class LlmSettings:
    """Where and how to call the model.

    Args:
        base_url: server root without the chat path, e.g. ``http://localhost:8000``.
        model: model name as the server knows it (``llama3.1:8b`` on Ollama,
            the ``--served-model-name`` on vLLM; llama.cpp ignores it).
        api_key: sent as ``Authorization: Bearer <key>`` when set.
        chat_path: path of the chat completions route on that server.
        temperature: 0 for repeatable rewrites.
        seed: sampling seed (None to leave it out); with temperature 0 it
            removes the remaining nondeterminism on servers that honour it.
        max_tokens: cap on the answer; a description needs about 150.
        connect_timeout_s: to open the TCP connection; short, a down server
            should fail fast.
        read_timeout_s: between bytes of the answer; covers generation time
            of a non-streamed answer, so it bounds a slow model.
        retries: further tries after the first on 429/5xx/timeouts; each
            costs up to ``read_timeout_s`` plus the backoff.
        backoff_base_s: first backoff; doubles per try (full jitter: a uniform
            draw in ``[0, min(backoff_max_s, base * 2**try)]``).
        backoff_max_s: cap on one backoff and on a honoured ``Retry-After``.
        breaker_failures: consecutive failed calls (retries exhausted) that
            open the circuit; while open, calls fail at once.
        breaker_reset_s: how long the circuit stays open before one trial call.
        max_response_bytes: longest answer body read; a longer one (declared or
            sent) is refused unread. A completion of ``max_tokens`` tokens is a
            few kB; a server that ignores the cap must not fill the memory, and
            every byte of the text is checked on the event loop.
    """

    base_url: str
    model: str
    api_key: str | None = None
    chat_path: str = "/v1/chat/completions"
    temperature: float = 0.0
    seed: int | None = 0
    max_tokens: int = 400
    connect_timeout_s: float = 2.0
    read_timeout_s: float = 30.0
    retries: int = 2
    backoff_base_s: float = 0.5
    backoff_max_s: float = 8.0
    breaker_failures: int = 5
    breaker_reset_s: float = 30.0
    max_response_bytes: int = 1 << 20

    @classmethod
    def open_webui(cls, model: str, api_key: str,
                   base_url: str = "http://localhost:3000") -> LlmSettings:
        """Open WebUI: its own ``/api`` route, an API key is required."""
        return cls(base_url=base_url, model=model, api_key=api_key,
                   chat_path="/api/chat/completions")

    @classmethod
    def ollama(cls, model: str, base_url: str = "http://localhost:11434") -> LlmSettings:
        """Ollama's OpenAI-compatible route; no auth."""
        return cls(base_url=base_url, model=model)

    @classmethod
    def vllm(cls, model: str, base_url: str = "http://localhost:8000",
             api_key: str | None = None) -> LlmSettings:
        """``vllm serve`` (key only if started with ``--api-key``)."""
        return cls(base_url=base_url, model=model, api_key=api_key)

    @classmethod
    def llama_cpp(cls, model: str = "default", base_url: str = "http://localhost:8080",
                  api_key: str | None = None) -> LlmSettings:
        """``llama-server`` (serves one model, whatever ``model`` says)."""
        return cls(base_url=base_url, model=model, api_key=api_key)

    @property
    def url(self) -> str:
        return self.base_url.rstrip("/") + "/" + self.chat_path.lstrip("/")


@dataclass
class CircuitBreaker:
    """Closed -> open after ``failures`` consecutive failures -> one trial after ``reset_s``.

    A success closes it; a failed trial opens it for another ``reset_s``. While the
    trial runs (``trial``), other calls are refused as if it were open: else every
    window that comes while a slow model's trial waits out its deadline waits too.
    """

    failures: int
    reset_s: float
    clock: Callable[[], float] = time.monotonic
    consecutive: int = 0
    opened_at: float | None = field(default=None)
    trial: bool = False

    @property
    def is_open(self) -> bool:
        """Open and not yet due for a trial call."""
        return self.opened_at is not None and self.clock() - self.opened_at < self.reset_s

    @property
    def half_open(self) -> bool:
        """Open once and due for its trial call."""
        return self.opened_at is not None and not self.is_open

    def record_success(self) -> None:
        self.consecutive = 0
        self.opened_at = None

    def record_failure(self) -> None:
        self.consecutive += 1
        if self.consecutive >= self.failures or self.opened_at is not None:
            self.opened_at = self.clock()


@dataclass(frozen=True)
class Completion:
    """One answer: its text, and whether the server cut it at ``max_tokens``
    (``finish_reason: "length"``; a cut sentence may still carry every fact)."""

    text: str
    truncated: bool = False


class CircuitOpen(UpstreamUnavailable):
    """The LLM failed too often recently; calls are refused without trying."""


Message = Mapping[str, Any]


class ChatClient:
    """Chat completions against one :class:`LlmSettings` server.

    Args:
        settings: where and how to call.
        transport: an httpx transport (tests inject one; None for the network).
        clock: monotonic seconds, for the circuit breaker.
        sleep: awaited between retries (tests may pass a no-op).
        rng: source of the backoff jitter.
    """

    def __init__(self, settings: LlmSettings, *,
                 transport: httpx.AsyncBaseTransport | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
                 rng: random.Random | None = None) -> None:
        self.settings = settings
        self.breaker = CircuitBreaker(settings.breaker_failures, settings.breaker_reset_s, clock)
        self._sleep = sleep
        self._rng = rng or random.Random(0)
        headers = {"Authorization": f"Bearer {settings.api_key}"} if settings.api_key else {}
        timeout = httpx.Timeout(settings.read_timeout_s, connect=settings.connect_timeout_s)
        self._http = httpx.AsyncClient(transport=transport, timeout=timeout, headers=headers)

    async def aclose(self) -> None:
        await self._http.aclose()

    async def __aenter__(self) -> ChatClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    def payload(self, messages: Sequence[Message],
                json_schema: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """The request body (pure; shown for tests and logs)."""
        s = self.settings
        body: dict[str, Any] = {"model": s.model, "messages": [dict(m) for m in messages],
                                "temperature": s.temperature, "max_tokens": s.max_tokens,
                                "stream": False}
        if s.seed is not None:
            body["seed"] = s.seed
        if json_schema is not None:
            body["response_format"] = {"type": "json_schema", "json_schema": {
                "name": "answer", "strict": True, "schema": dict(json_schema)}}
        return body

    async def complete(self, messages: Sequence[Message], *,
                       json_schema: Mapping[str, Any] | None = None) -> str:
        """The assistant's answer text (``choices[0].message.content``); raises as
        :meth:`completion`."""
        return (await self.completion(messages, json_schema=json_schema)).text

    async def completion(self, messages: Sequence[Message], *,
                         json_schema: Mapping[str, Any] | None = None) -> Completion:
        """The assistant's answer (``choices[0].message``) and whether it was cut short.

        Raises:
            CircuitOpen: refused without a request.
            UpstreamUnavailable: unreachable, timed out, 429/5xx after the
                retries, or an answer that is not a chat completion.
            InvalidInput: the server rejected the request (4xx other than 408/429).
        """
        trial = self.breaker.half_open
        if self.breaker.is_open or (trial and self.breaker.trial):
            raise CircuitOpen(f"LLM circuit open after {self.breaker.consecutive} failures "
                              f"({self.settings.url})")
        self.breaker.trial = trial
        try:
            answer = await self._with_retries(self.payload(messages, json_schema))
        except UpstreamUnavailable:
            self.breaker.record_failure()
            raise
        finally:  # also when cancelled at a deadline (the caller counts that failure)
            if trial:
                self.breaker.trial = False
        self.breaker.record_success()
        return answer

    async def _with_retries(self, body: dict[str, Any]) -> Completion:
        s = self.settings
        for attempt in range(s.retries + 1):
            last = attempt == s.retries
            try:
                status, headers, data = await self._post(body)
            except httpx.TimeoutException as exc:
                if last:
                    raise UpstreamUnavailable(f"LLM timed out ({s.url}): {exc!r}") from exc
                await self._sleep(self._backoff(attempt, None))
                continue
            except httpx.HTTPError as exc:
                if last:
                    raise UpstreamUnavailable(f"LLM unreachable ({s.url}): {exc!r}") from exc
                await self._sleep(self._backoff(attempt, None))
                continue
            if status in RETRY_STATUSES:
                if last:
                    raise UpstreamUnavailable(
                        f"LLM answered {status} after {s.retries + 1} tries "
                        f"({s.url}): {_head(data)}")
                await self._sleep(self._backoff(attempt, headers.get("retry-after")))
                continue
            if status >= 400:
                raise InvalidInput("llm.request", f"{s.url} answered {status}: {_head(data)}")
            if status >= 300:  # redirects are not followed: the key must not go elsewhere
                raise UpstreamUnavailable(f"LLM answered {status}, a redirect to "
                                          f"{headers.get('location')!r} ({s.url}); not followed")
            return _content(data, s.url)
        raise AssertionError("unreachable")  # pragma: no cover

    async def _post(self, body: dict[str, Any]) -> tuple[int, httpx.Headers, bytes]:
        """Status, headers and body of one request, the body read up to the byte cap.

        Raises:
            UpstreamUnavailable: the body is (or says it is) over ``max_response_bytes``.
            httpx.HTTPError: transport failures and timeouts, for the retry loop.
        """
        cap = self.settings.max_response_bytes
        async with self._http.stream("POST", self.settings.url, json=body) as response:
            declared = response.headers.get("content-length", "")
            if declared.isdigit() and int(declared) > cap:
                raise UpstreamUnavailable(f"LLM answer of {declared} bytes is over the "
                                          f"{cap} byte cap ({self.settings.url})")
            chunks, size = [], 0
            async for chunk in response.aiter_bytes():
                size += len(chunk)
                if size > cap:
                    raise UpstreamUnavailable(f"LLM answer is over the {cap} byte cap "
                                              f"({self.settings.url})")
                chunks.append(chunk)
            return response.status_code, response.headers, b"".join(chunks)

    def _backoff(self, attempt: int, retry_after: str | None) -> float:
        s = self.settings
        if retry_after is not None:
            try:
                return min(s.backoff_max_s, max(0.0, float(retry_after)))
            except ValueError:
                pass  # an HTTP date: fall back to our own backoff
        return self._rng.uniform(0.0, min(s.backoff_max_s, s.backoff_base_s * 2 ** attempt))


def _head(data: bytes) -> str:
    """The start of a body, for error messages."""
    return data[:200].decode("utf-8", "replace")


def _content(body: bytes, url: str) -> Completion:
    try:
        data = json.loads(body)
        choice = data["choices"][0]
        content = choice["message"]["content"]
    except (ValueError, KeyError, IndexError, TypeError) as exc:
        raise UpstreamUnavailable(
            f"LLM answer is not a chat completion ({url}): {_head(body)!r}") from exc
    if not isinstance(content, str):
        raise UpstreamUnavailable(f"LLM answer has no text content ({url})")
    return Completion(content, truncated=choice.get("finish_reason") == "length")
