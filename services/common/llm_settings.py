"""LLM and VLM settings shared by the gateway and the augmentation service.

Environment: ``PGG_LLM_*`` (the rewrite) and ``PGG_VLM_*`` (the describing VLM).
"""

from __future__ import annotations

from typing import Literal
from urllib.parse import urlsplit

from pydantic import BaseModel, Field, ValidationInfo, field_validator

from pgg.augment.llm import LlmSettings
from pgg.augment.rewrite import AugmentSettings
from pgg.augment.vlm import DEFAULT_VLM_MODEL, VlmSettings

LlmServer = Literal["openai", "openwebui", "ollama", "vllm", "llamacpp"]


def chat_path(server: LlmServer) -> str:
    """The chat completions route of a server kind (Open WebUI has its own)."""
    return "/api/chat/completions" if server == "openwebui" else "/v1/chat/completions"


class LlmFields(BaseModel):
    """Mixin fields: with ``llm_url`` empty no LLM is used (template rewrite); with
    ``vlm_url`` empty windows without a description get no VLM baseline.

    Attributes:
        llm_url: base URL of an OpenAI-compatible server (``PGG_LLM_URL``).
        llm_model: model name (``PGG_LLM_MODEL``).
        llm_api_key: bearer key, if the server wants one (``PGG_LLM_API_KEY``).
        llm_server: ``openwebui`` uses ``/api/chat/completions``; the others
            (``openai``, ``ollama``, ``vllm``, ``llamacpp``) ``/v1/chat/completions``.
        llm_read_timeout_s: per-request read timeout (``PGG_LLM_READ_TIMEOUT_S``).
        llm_deadline_s: budget of a window's whole rewrite exchange, repairs included;
            past it the template answers (``PGG_LLM_DEADLINE_S``).
        llm_structured: ask for the JSON-schema answer with ``response_format``
            (``PGG_LLM_STRUCTURED``, true); false for a server or model that refuses
            it (the prompt asks for the same JSON in the text).
        vlm_url: base URL of the describing VLM's server (``PGG_VLM_URL``).
        vlm_model: its model name (``PGG_VLM_MODEL``, default Cosmos-Reason2-8B).
        vlm_api_key: bearer key (``PGG_VLM_API_KEY``).
        vlm_server: server kind, the same path presets as ``llm_server``
            (``PGG_VLM_SERVER``, default ``vllm``).
        vlm_max_frames: most frames per request, one per second of the window
            (``PGG_VLM_MAX_FRAMES``).
        vlm_read_timeout_s: per-request read timeout (``PGG_VLM_READ_TIMEOUT_S``).
        vlm_deadline_s: budget of a window's VLM exchange, retries included
            (``PGG_VLM_DEADLINE_S``).

    A gateway in front of a remote augmentation service waits for it up to its
    stage timeout plus :meth:`augmentation_budget_s`, so set these two alike on both.
    """

    llm_url: str = ""
    llm_model: str = "default"
    llm_api_key: str = ""
    llm_server: LlmServer = "openai"
    llm_read_timeout_s: float = Field(default=30.0, gt=0.0)
    llm_deadline_s: float = Field(default=60.0, gt=0.0)
    llm_structured: bool = True
    vlm_url: str = ""
    vlm_model: str = DEFAULT_VLM_MODEL
    vlm_api_key: str = ""
    vlm_server: LlmServer = "vllm"
    vlm_max_frames: int = Field(default=4, ge=1, le=32)
    vlm_read_timeout_s: float = Field(default=10.0, gt=0.0)
    vlm_deadline_s: float = Field(default=15.0, gt=0.0)

    @field_validator("llm_url", "vlm_url")
    @classmethod
    def _http_url(cls, value: str, info: ValidationInfo) -> str:
        """Empty, or an ``http(s)://host[:port][/path]`` URL: a server that cannot be
        called fails at start-up, naming the setting, not at the first window."""
        if not value:
            return value
        setting = f"PGG_{str(info.field_name).upper()}"
        try:
            url = urlsplit(value)
            url.port  # noqa: B018  (a bad port raises here)
        except ValueError as exc:
            raise ValueError(f"{setting}={value!r} is not a URL: {exc}") from None
        if url.scheme not in ("http", "https") or not url.hostname:
            raise ValueError(f"{setting}={value!r} is no http:// or https:// URL with a host "
                             "(e.g. http://ollama:11434)")
        if url.query or url.fragment:
            raise ValueError(f"{setting}={value!r}: the base URL takes no query or fragment "
                             "(the chat path is appended to it)")
        return value

    def augment_settings(self) -> AugmentSettings:
        """The checked rewrite's policy (its deadline, structured answers or not)."""
        return AugmentSettings(deadline_s=self.llm_deadline_s, structured=self.llm_structured)

    def augmentation_budget_s(self) -> float:
        """Longest an augmentation stage may spend on a window: the VLM's deadline, then
        the LLM's (s). A remote augmentation stage is waited for this much longer than
        the other stages, or every window a slow model holds fails with a 503 at the
        stage timeout although the stage would answer with the template at its deadline."""
        return self.llm_deadline_s + self.vlm_deadline_s

    def llm_settings(self) -> LlmSettings | None:
        """The chat client's settings, or None when no LLM is configured."""
        if not self.llm_url:
            return None
        return LlmSettings(base_url=self.llm_url, model=self.llm_model,
                           api_key=self.llm_api_key or None, chat_path=chat_path(self.llm_server),
                           read_timeout_s=self.llm_read_timeout_s)

    def vlm_settings(self) -> VlmSettings | None:
        """The VLM client's settings, or None when no VLM is configured."""
        if not self.vlm_url:
            return None
        return VlmSettings(base_url=self.vlm_url, model=self.vlm_model,
                           api_key=self.vlm_api_key or None, chat_path=chat_path(self.vlm_server),
                           max_frames=self.vlm_max_frames,
                           read_timeout_s=self.vlm_read_timeout_s,
                           deadline_s=self.vlm_deadline_s)
