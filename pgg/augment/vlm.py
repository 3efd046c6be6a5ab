"""A VLM baseline: one sentence describing a window's frames, for windows the robot sent bare.

Where a window carries no description, a vision-language model behind the same
OpenAI-compatible protocol as the rewrite LLM (Cosmos-Reason2 on vLLM by
default) describes what the camera saw; that sentence is then the baseline the
rewrite grounds. Transport, retries, backoff and circuit breaker are the
:class:`~pgg.augment.llm.ChatClient`'s; the request is one system message and
one user message whose content is a text part followed by image parts::

    {"type": "image_url", "image_url": {"url": "data:image/jpeg;base64,..."}}

Preprocess -> predict -> postprocess, the ends pure and tested without a model:
:func:`select_frames` (one frame per second of the window, at most
``max_frames``), :func:`describe_messages`, then
:meth:`~pgg.augment.llm.ChatClient.complete`, then :func:`clean_description`.
:meth:`VlmClient.describe` never raises for a VLM failure (down, timeout, 4xx,
5xx, open circuit, an unusable answer): the text is None and the caller goes on
without a baseline.

For vLLM, start the server with ``--limit-mm-per-prompt '{"image": N}'``,
``N >= max_frames``, where the installed version limits images per prompt.
"""

from __future__ import annotations

import asyncio
import base64
import logging
import math
import random
import re
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass
from functools import cache
from typing import Any

import httpx
import numpy as np

from pgg.augment.llm import ChatClient, CircuitOpen, LlmSettings
from pgg.augment.prompt import parse_answer, read_sections
from pgg.augment.validate import COMMON_CAPITALISED, NUMBER_WORDS
from pgg.errors import InvalidInput, PggError
from pgg.schemas import Window

DEFAULT_DESCRIBE_PROMPT = "describe_v1"
DEFAULT_VLM_MODEL = "nvidia/Cosmos-Reason2-8B"
_LOG = logging.getLogger("pgg.augment.vlm")


@dataclass(frozen=True)
class VlmSettings:
    """Where and how to call the VLM.

    Args:
        base_url: server root without the chat path, e.g. ``http://localhost:8000``.
        model: model name as the server knows it (the ``--served-model-name``
            on vLLM).
        api_key: sent as ``Authorization: Bearer <key>`` when set.
        chat_path: path of the chat completions route (``/api/chat/completions``
            on Open WebUI).
        max_frames: most images in one request; each costs vision tokens
            (hundreds per image) and prefill time, and 1 s apart the frames
            of a 3 s window differ little beyond the 4th.
        prompt_version: which ``prompts/<version>.txt`` to use.
        max_tokens: cap on the answer; one sentence needs about 60, the rest
            is room for a reasoning model's preamble, which is cut off.
        temperature: 0 for repeatable descriptions.
        seed: sampling seed (None to leave it out).
        max_chars: longest description kept; a longer first sentence is cut
            at a word boundary.
        connect_timeout_s: to open the TCP connection; short, a down server
            should fail fast.
        read_timeout_s: between bytes of the answer; bounds one generation.
        retries: further tries after the first on 429/5xx/timeouts.
        backoff_base_s: first backoff; doubles per try (full jitter).
        backoff_max_s: cap on one backoff and on a honoured ``Retry-After``.
        breaker_failures: consecutive failed calls that open the circuit;
            while open, windows go without a VLM baseline at once.
        breaker_reset_s: how long the circuit stays open before one trial call.
        deadline_s: budget for the whole exchange, retries included; past it
            the window goes on without a baseline (a window arrives every few
            seconds, so a stuck VLM must not hold it for long).
    """

    base_url: str
    model: str = DEFAULT_VLM_MODEL
    api_key: str | None = None
    chat_path: str = "/v1/chat/completions"
    max_frames: int = 4
    prompt_version: str = DEFAULT_DESCRIBE_PROMPT
    max_tokens: int = 256
    temperature: float = 0.0
    seed: int | None = 0
    max_chars: int = 300
    connect_timeout_s: float = 2.0
    read_timeout_s: float = 10.0
    retries: int = 1
    backoff_base_s: float = 0.5
    backoff_max_s: float = 4.0
    breaker_failures: int = 5
    breaker_reset_s: float = 30.0
    deadline_s: float = 15.0

    def __post_init__(self) -> None:
        if self.max_frames < 1:
            raise InvalidInput("vlm.max_frames", f"must be >= 1, got {self.max_frames}")
        if self.max_chars < 20:
            raise InvalidInput("vlm.max_chars", f"must be >= 20, got {self.max_chars}")

    @classmethod
    def vllm(cls, model: str = DEFAULT_VLM_MODEL, base_url: str = "http://localhost:8000",
             api_key: str | None = None) -> VlmSettings:
        """``vllm serve nvidia/Cosmos-Reason2-8B`` (key only if started with ``--api-key``)."""
        return cls(base_url=base_url, model=model, api_key=api_key)

    def chat(self) -> LlmSettings:
        """The transport settings of the underlying :class:`ChatClient`."""
        return LlmSettings(
            base_url=self.base_url, model=self.model, api_key=self.api_key,
            chat_path=self.chat_path, temperature=self.temperature, seed=self.seed,
            max_tokens=self.max_tokens, connect_timeout_s=self.connect_timeout_s,
            read_timeout_s=self.read_timeout_s, retries=self.retries,
            backoff_base_s=self.backoff_base_s, backoff_max_s=self.backoff_max_s,
            breaker_failures=self.breaker_failures, breaker_reset_s=self.breaker_reset_s)


# --------------------------------------------------------------------------- preprocess

def image_mime(data: bytes) -> str | None:
    """``image/jpeg`` or ``image/png`` from the file's magic bytes, else None."""
    if data[:3] == b"\xff\xd8\xff":
        return "image/jpeg"
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "image/png"
    return None


def data_url(data: bytes) -> str:
    """The image as a ``data:`` URL (the form OpenAI-compatible servers accept inline).

    Raises:
        InvalidInput: the bytes are neither JPEG nor PNG.
    """
    mime = image_mime(data)
    if mime is None:
        raise InvalidInput("images.left", "not a JPEG or PNG file (unknown magic bytes)")
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


def select_frames(window: Window, max_frames: int = 4) -> list[int]:
    """Indices of the frames to show the VLM: one per second of the window.

    Targets are ``t_start_s + k`` for ``k = 0 .. ceil(t_end_s - t_start_s) - 1``
    (one per started second; one target for a window of zero length). Each
    target takes the frame with a JPEG/PNG left image nearest in time (ties:
    the earlier frame); a frame that is nearest to two targets is shown once.
    With more targets than ``max_frames``, ``max_frames`` of them spread evenly
    over the window (first and last kept) rather than the first seconds only.

    Args:
        window: the window; frames without a usable left image are skipped.
        max_frames: most frames returned (>= 1).

    Returns:
        Frame indices in time order; empty when no frame has a usable left image.
    """
    usable = [i for i, f in enumerate(window.frames)
              if f.images is not None and f.images.left is not None
              and image_mime(f.images.left.data) is not None]
    if not usable:
        return []
    duration = max(0.0, window.t_end_s - window.t_start_s)
    n_targets = max(1, math.ceil(duration - 1e-9))
    k = np.arange(n_targets, dtype=np.float64)
    if n_targets > max_frames:
        k = k[np.round(np.linspace(0.0, n_targets - 1, max(1, max_frames))).astype(np.int64)]
    targets = window.t_start_s + k                                       # (T,) s
    times = np.array([window.frames[i].t_s for i in usable], np.float64)  # (F,) s
    nearest = np.abs(times[None, :] - targets[:, None]).argmin(axis=1)    # (T,) first minimum
    return sorted({usable[j] for j in nearest.tolist()})


@dataclass(frozen=True)
class DescribePrompt:
    """One describe-prompt version: the system rules and the user text (``{n_frames}``)."""

    version: str
    system: str
    user: str


@cache
def load_describe_prompt(version: str = DEFAULT_DESCRIBE_PROMPT) -> DescribePrompt:
    """Read ``prompts/<version>.txt`` (sections ``### system`` and ``### user``).

    Raises:
        NotFound: no such version, or a section is missing.
    """
    sections = read_sections(version, ("system", "user"))
    return DescribePrompt(version, sections["system"], sections["user"])


def describe_messages(prompt: DescribePrompt, images: Sequence[bytes]) -> list[dict[str, Any]]:
    """The request's messages: the rules, then the text part and one image part per frame.

    Args:
        prompt: the describe prompt.
        images: JPEG or PNG file bytes, oldest first.

    Raises:
        InvalidInput: an image is neither JPEG nor PNG.
    """
    text = prompt.user.replace("{n_frames}", str(len(images)))
    parts: list[dict[str, Any]] = [{"type": "text", "text": text}]
    parts += [{"type": "image_url", "image_url": {"url": data_url(b)}} for b in images]
    return [{"role": "system", "content": prompt.system}, {"role": "user", "content": parts}]


# --------------------------------------------------------------------------- postprocess

_THINK = re.compile(r"<think>.*?(?:</think>|$)", re.IGNORECASE | re.DOTALL)
_ANSWER = re.compile(r"<answer>(.*?)(?:</answer>|$)", re.IGNORECASE | re.DOTALL)
_LABEL = re.compile(r"^(?:description|answer|caption|scene)\s*:\s*", re.IGNORECASE)
_MARKUP = re.compile(r"[<>{}\[\]`#*|_\\]|https?://|^\s*[-•]\s")
_REFUSAL = re.compile(r"^(?:i\b|i'm\b|i\u2019m\b|sorry\b|unfortunately\b|as an ai\b|"
                      r"there (?:is|are) no (?:image|frame|picture)s?\b)", re.IGNORECASE)
_LEAD = re.compile(r"^(?:the|these|this|in the) (?:images?|frames?|pictures?|photos?|"
                   r"sequence)(?: (?:shows?|depicts?|captures?))?,?\s+", re.IGNORECASE)
_SENTENCE_END = re.compile("(?<=[.!?])[\"\u201d\u2019)]*\\s+(?=[\"\u201c(]?[A-Z])")
_QUOTES = "\"'\u201c\u201d\u2018\u2019"
_MEASUREMENT = re.compile(
    r"(?<![\w.,])(?:\d+(?:[.,]\d+)?|" + "|".join(NUMBER_WORDS) + r")\s*-?\s*"
    r"(?:km/h|kmh|kph|mph|m/s|km|kilomet(?:er|re)s?|m|met(?:er|re)s?|cm|ft|feet|foot|"
    r"yards?|miles?|knots?)(?!\w)", re.IGNORECASE)
"""A speed or a distance: what grounding measures and a camera's VLM can only guess."""
_WORDS = re.compile(r"[^\W\d_][\w'\u2019-]*")
MIN_WORDS = 4
"""Fewer words than this is no scene description ("A street.")."""


def clean_description(content: str, max_chars: int = 300) -> str | None:
    """The first sentence of a VLM answer, or None when it is not a usable description.

    Drops a reasoning preamble (``<think>...</think>``) and unwraps
    ``<answer>...</answer>``, a ``{"description": ...}`` object or a code fence;
    drops a lead-in about the images ("The images show ..."); then keeps the
    first sentence, cut at a word boundary to ``max_chars``.

    Refused (None): an empty answer, markup (tags, JSON, Markdown, URLs),
    a refusal ("I cannot...", "Sorry, ...", "There are no images"), fewer
    than :data:`MIN_WORDS` words, a proper
    name (a capitalised word after the first): the VLM cannot know which
    building or street it sees, and a name in the baseline would pass the
    rewrite's check as if it were a fact; and for the same reason a speed or
    a distance ("walks at 20 km/h", "50 metres ahead"), which the check lets
    through when the baseline carries its number.
    """
    text = _THINK.sub(" ", content)
    if (m := _ANSWER.search(text)) is not None:
        text = m.group(1)
    text = parse_answer(text) or ""
    text = _LABEL.sub("", " ".join(text.split())).strip().strip(_QUOTES).strip()
    text = _LEAD.sub("", text)
    if not text or _MARKUP.search(text) or _REFUSAL.match(text):
        return None
    text = _SENTENCE_END.split(text, maxsplit=1)[0].strip()
    if len(text) > max_chars:
        text = text[:max_chars - 1].rsplit(" ", 1)[0].rstrip(",;:- ")
    words = _WORDS.findall(text)
    if len(words) < MIN_WORDS:
        return None
    if any(w[0].isupper() and w.lower() not in COMMON_CAPITALISED for w in words[1:]):
        return None
    if _MEASUREMENT.search(text):
        return None
    text = text[0].upper() + text[1:]
    return text if text[-1] in ".!?" else text + "."


# --------------------------------------------------------------------------- client

@dataclass(frozen=True)
class Described:
    """The outcome of :meth:`VlmClient.describe`.

    Attributes:
        text: the one-sentence description, or None on any failure.
        frames: indices of the frames sent (empty: no request was made).
        reason: why ``text`` is None (None on success).
    """

    text: str | None
    frames: tuple[int, ...] = ()
    reason: str | None = None


class VlmClient:
    """Describes windows with one :class:`VlmSettings` server.

    Args:
        settings: where and how to call.
        transport: an httpx transport (tests inject one; None for the network).
        clock: monotonic seconds, for the circuit breaker.
        sleep: awaited between retries.
        rng: source of the backoff jitter.

    Raises:
        NotFound: the configured prompt version is not shipped (at construction,
            so a misconfiguration fails at start-up, not per window).
    """

    def __init__(self, settings: VlmSettings, *,
                 transport: httpx.AsyncBaseTransport | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
                 rng: random.Random | None = None) -> None:
        self.settings = settings
        self.prompt = load_describe_prompt(settings.prompt_version)
        self.chat = ChatClient(settings.chat(), transport=transport, clock=clock, sleep=sleep,
                               rng=rng)

    async def aclose(self) -> None:
        await self.chat.aclose()

    async def __aenter__(self) -> VlmClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def describe(self, window: Window) -> Described:
        """One sentence about the window's frames; never raises for a VLM failure."""
        s = self.settings
        frames = tuple(select_frames(window, s.max_frames))
        if not frames:
            return Described(None, (), "no frame has a JPEG or PNG left image")
        images = [_left(window, i) for i in frames]
        try:
            async with asyncio.timeout(s.deadline_s):
                content = await self.chat.complete(describe_messages(self.prompt, images))
        except TimeoutError:
            self.chat.breaker.record_failure()  # cancelled inside complete(): count it here
            return self._failed(frames, f"VLM exceeded the {s.deadline_s:g} s deadline")
        except PggError as exc:  # UpstreamUnavailable, CircuitOpen, InvalidInput (4xx)
            return self._failed(frames, f"{type(exc).__name__}: {exc.message}",
                                quiet=isinstance(exc, CircuitOpen))
        text = clean_description(content, s.max_chars)
        if text is None:
            return self._failed(frames, f"VLM answer unusable: {content[:120]!r}")
        return Described(text, frames)

    def _failed(self, frames: tuple[int, ...], reason: str, *, quiet: bool = False) -> Described:
        _LOG.log(logging.DEBUG if quiet else logging.WARNING,
                 "no VLM baseline (%s): %s", self.settings.base_url, reason)
        return Described(None, frames, reason)


def _left(window: Window, index: int) -> bytes:
    images = window.frames[index].images
    assert images is not None and images.left is not None  # select_frames kept only these
    return images.left.data
