"""A scripted OpenAI-compatible chat server (the app; ``conftest.py`` runs it on loopback).

Each test queues the answers it wants (:meth:`ScriptedLlm.push`); the server
pops one per request, on ``/v1/chat/completions`` and ``/api/chat/completions``
alike, and records what it was sent (VLM requests with their image parts:
:meth:`Seen.image_urls`). An empty script answers 500.
"""

from __future__ import annotations

import asyncio
import json
import threading
from dataclasses import dataclass, field
from typing import Any

from fastapi import FastAPI, Request, Response


@dataclass
class Step:
    """One scripted answer: the assistant's ``content`` in a chat completion, or a raw ``body``."""

    content: str | None = None
    status: int = 200
    body: str | None = None
    delay_s: float = 0.0
    headers: dict[str, str] = field(default_factory=dict)


@dataclass
class Seen:
    path: str
    headers: dict[str, str]
    body: dict[str, Any]

    def image_urls(self) -> list[str]:
        """The ``image_url`` parts of the request's messages, in order (a VLM request has some)."""
        return [part["image_url"]["url"] for m in self.body.get("messages", [])
                if isinstance(m.get("content"), list)
                for part in m["content"] if part.get("type") == "image_url"]


class ScriptedLlm:
    def __init__(self) -> None:
        self.steps: list[Step] = []
        self.seen: list[Seen] = []
        self.base_url = ""
        self._lock = threading.Lock()

    def push(self, *steps: Step | str) -> None:
        with self._lock:
            self.steps += [Step(content=s) if isinstance(s, str) else s for s in steps]

    def reset(self) -> None:
        with self._lock:
            self.steps.clear()
            self.seen.clear()

    def _next(self) -> Step:
        with self._lock:
            return self.steps.pop(0) if self.steps else Step(status=500, body="script exhausted")

    def app(self) -> FastAPI:
        app = FastAPI()

        async def chat(request: Request) -> Response:
            self.seen.append(Seen(request.url.path, dict(request.headers), await request.json()))
            step = self._next()
            if step.delay_s:
                await asyncio.sleep(step.delay_s)
            body = step.body
            if body is None:
                body = json.dumps({
                    "id": f"chatcmpl-{len(self.seen)}", "object": "chat.completion",
                    "model": "scripted", "choices": [{"index": 0, "finish_reason": "stop",
                        "message": {"role": "assistant", "content": step.content}}]})
            return Response(body, status_code=step.status, media_type="application/json",
                            headers=step.headers)

        app.add_api_route("/v1/chat/completions", chat, methods=["POST"])
        app.add_api_route("/api/chat/completions", chat, methods=["POST"])
        return app
