"""LLM settings shared by the gateway and the augmentation service (``PGG_LLM_*``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

from pgg.augment.llm import LlmSettings

LlmServer = Literal["openai", "openwebui", "ollama", "vllm", "llamacpp"]


class LlmFields(BaseModel):
    """Mixin fields: with ``llm_url`` empty no LLM is used (template rewrite).

    Attributes:
        llm_url: base URL of an OpenAI-compatible server (``PGG_LLM_URL``).
        llm_model: model name (``PGG_LLM_MODEL``).
        llm_api_key: bearer key, if the server wants one (``PGG_LLM_API_KEY``).
        llm_server: ``openwebui`` uses ``/api/chat/completions``; the others
            (``openai``, ``ollama``, ``vllm``, ``llamacpp``) ``/v1/chat/completions``.
        llm_read_timeout_s: per-request read timeout (``PGG_LLM_READ_TIMEOUT_S``).
    """

    llm_url: str = ""
    llm_model: str = "default"
    llm_api_key: str = ""
    llm_server: LlmServer = "openai"
    llm_read_timeout_s: float = Field(default=30.0, gt=0.0)

    def llm_settings(self) -> LlmSettings | None:
        """The chat client's settings, or None when no LLM is configured."""
        if not self.llm_url:
            return None
        path = "/api/chat/completions" if self.llm_server == "openwebui" \
            else "/v1/chat/completions"
        return LlmSettings(base_url=self.llm_url, model=self.llm_model,
                           api_key=self.llm_api_key or None, chat_path=path,
                           read_timeout_s=self.llm_read_timeout_s)
