"""The chat client against the scripted loopback server: payload, presets, retries, errors."""

from __future__ import annotations

import asyncio
import dataclasses
from typing import Any

import httpx
import pytest
from llm_server import ScriptedLlm, Step

from pgg.augment.llm import ChatClient, CircuitBreaker, CircuitOpen, LlmSettings
from pgg.augment.prompt import ANSWER_SCHEMA
from pgg.errors import InvalidInput, UpstreamUnavailable

MESSAGES = [{"role": "user", "content": "hi"}]


def fast(base_url: str, **kw: Any) -> LlmSettings:
    return dataclasses.replace(LlmSettings.vllm("m", base_url), read_timeout_s=0.3,
                               backoff_base_s=0.01, backoff_max_s=0.05, **kw)


def run(settings: LlmSettings, **kw: Any) -> str:
    async def go() -> str:
        async with ChatClient(settings) as client:
            return await client.complete(MESSAGES, **kw)
    return asyncio.run(go())


@pytest.mark.parametrize(("settings", "url", "auth"), [
    (LlmSettings.open_webui("llama4", "sk-1"), "http://localhost:3000/api/chat/completions",
     "Bearer sk-1"),
    (LlmSettings.ollama("llama3.1:8b"), "http://localhost:11434/v1/chat/completions", None),
    (LlmSettings.vllm("cosmos", api_key="k"), "http://localhost:8000/v1/chat/completions",
     "Bearer k"),
    (LlmSettings.llama_cpp(), "http://localhost:8080/v1/chat/completions", None),
])
def test_presets_use_each_servers_path_and_auth(settings: LlmSettings, url: str,
                                                auth: str | None) -> None:
    seen: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        return httpx.Response(200, json={"choices": [{"message": {"content": "ok"}}]})

    async def go() -> str:
        async with ChatClient(settings, transport=httpx.MockTransport(handler)) as client:
            return await client.complete(MESSAGES)

    assert asyncio.run(go()) == "ok"
    assert str(seen[0].url) == url
    assert seen[0].headers.get("authorization") == auth


def test_open_webui_route_and_key_on_a_real_server(llm: ScriptedLlm) -> None:
    llm.push("fine")
    settings = dataclasses.replace(LlmSettings.open_webui("m", "sk-9", llm.base_url))
    assert run(settings, json_schema=ANSWER_SCHEMA) == "fine"
    seen = llm.seen[0]
    assert seen.path == "/api/chat/completions"
    assert seen.headers["authorization"] == "Bearer sk-9"
    assert seen.body == {
        "model": "m", "messages": MESSAGES, "temperature": 0.0, "max_tokens": 400,
        "stream": False, "seed": 0,
        "response_format": {"type": "json_schema", "json_schema": {
            "name": "answer", "strict": True, "schema": ANSWER_SCHEMA}}}


@pytest.mark.parametrize("first", [
    Step(status=500, body="boom"), Step(status=503, body="busy"),
    Step(status=429, body="slow down", headers={"Retry-After": "0"}),
    Step(content="late", delay_s=0.6),  # past read_timeout_s
])
def test_a_transient_failure_is_retried(llm: ScriptedLlm, first: Step) -> None:
    llm.push(first, "ok")
    assert run(fast(llm.base_url)) == "ok"
    assert len(llm.seen) == 2


@pytest.mark.parametrize(("step", "error", "tries"), [
    (Step(status=500, body="boom"), UpstreamUnavailable, 3),
    (Step(status=429, body="no"), UpstreamUnavailable, 3),
    (Step(content="late", delay_s=0.6), UpstreamUnavailable, 3),
    (Step(body='{"choices": ['), UpstreamUnavailable, 1),   # malformed JSON body
    (Step(body='{"choices": []}'), UpstreamUnavailable, 1),
    (Step(status=401, body="bad key"), InvalidInput, 1),
    (Step(status=400, body="bad schema"), InvalidInput, 1),
])
def test_failures_are_translated(llm: ScriptedLlm, step: Step, error: type[Exception],
                                 tries: int) -> None:
    llm.push(step, step, step)
    with pytest.raises(error):
        run(fast(llm.base_url))
    assert len(llm.seen) == tries


def test_an_unreachable_server_is_upstream_unavailable() -> None:
    settings = fast("http://127.0.0.1:9", retries=1)  # discard port: nothing listens
    with pytest.raises(UpstreamUnavailable, match="unreachable"):
        run(settings)


def test_backoff_is_exponential_with_full_jitter_and_capped() -> None:
    client = ChatClient(LlmSettings("http://x", "m", backoff_base_s=1.0, backoff_max_s=3.0))
    draws = [[client._backoff(a, None) for _ in range(200)] for a in range(4)]
    for attempt, cap in enumerate([1.0, 2.0, 3.0, 3.0]):
        assert min(draws[attempt]) >= 0.0 and max(draws[attempt]) <= cap
        assert max(draws[attempt]) > 0.8 * cap
    assert client._backoff(0, "2") == 2.0 and client._backoff(0, "60") == 3.0
    asyncio.run(client.aclose())


def test_breaker_opens_after_n_failures_and_tries_again_after_reset() -> None:
    now = [0.0]
    breaker = CircuitBreaker(failures=3, reset_s=10.0, clock=lambda: now[0])
    for _ in range(2):
        breaker.record_failure()
    assert not breaker.is_open
    breaker.record_failure()
    assert breaker.is_open
    now[0] = 10.0
    assert not breaker.is_open          # half-open: one trial
    breaker.record_failure()            # the trial failed: open again at once
    assert breaker.is_open
    now[0] = 20.0
    breaker.record_success()
    assert not breaker.is_open and breaker.consecutive == 0


def test_an_open_circuit_refuses_without_a_request(llm: ScriptedLlm) -> None:
    now = [0.0]
    settings = fast(llm.base_url, retries=0, breaker_failures=2, breaker_reset_s=5.0)

    async def go() -> list[str]:
        out = []
        async with ChatClient(settings, clock=lambda: now[0]) as client:
            for t in (0.0, 1.0, 2.0, 6.0):
                now[0] = t
                try:
                    out.append(await client.complete(MESSAGES))
                except CircuitOpen:
                    out.append("open")
                except UpstreamUnavailable:
                    out.append("down")
        return out

    llm.push(Step(status=500), Step(status=500), "back")
    assert asyncio.run(go()) == ["down", "down", "open", "back"]
    assert len(llm.seen) == 3


class _Endless(httpx.AsyncByteStream):
    """A chunked body without a length, 32 MB of it (a server ignoring ``max_tokens``)."""

    def __init__(self) -> None:
        self.sent = 0

    async def __aiter__(self):  # type: ignore[no-untyped-def]
        while self.sent < (32 << 20):
            self.sent += 65536
            yield b" " * 65536


@pytest.mark.parametrize("declared", [True, False])
def test_an_answer_over_the_byte_cap_is_refused_unread(declared: bool) -> None:
    stream = _Endless()

    def handler(request: httpx.Request) -> httpx.Response:
        headers = {"content-length": str(10**9)} if declared else {}
        return httpx.Response(200, headers=headers, stream=stream)

    async def go() -> str:
        settings = dataclasses.replace(LlmSettings.vllm("m"), max_response_bytes=1 << 20)
        async with ChatClient(settings, transport=httpx.MockTransport(handler)) as client:
            return await client.complete(MESSAGES)

    with pytest.raises(UpstreamUnavailable, match="byte cap"):
        asyncio.run(go())
    assert stream.sent <= (2 << 20)  # read up to the cap, not the whole body


def test_a_redirect_is_not_followed_and_named() -> None:
    seen: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        return httpx.Response(302, headers={"location": "http://elsewhere.example/x"})

    async def go() -> str:
        settings = LlmSettings.vllm("m", api_key="secret")
        async with ChatClient(settings, transport=httpx.MockTransport(handler)) as client:
            return await client.complete(MESSAGES)

    with pytest.raises(UpstreamUnavailable, match=r"302, a redirect to 'http://elsewhere"):
        asyncio.run(go())
    assert len(seen) == 1
