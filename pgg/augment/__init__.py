"""Augmentation: rewriting a scene description so that it carries verified facts.

:func:`augment` asks an OpenAI-compatible LLM (:class:`ChatClient`), checks the
answer (:func:`check`), re-prompts with what is wrong and falls back to the
deterministic :func:`complete_description`. Where the robot sent no description,
:class:`VlmClient` asks a vision-language model for a one-sentence baseline.
"""

from pgg.augment.facts import FactSheet, fact_sheet
from pgg.augment.llm import ChatClient, CircuitBreaker, CircuitOpen, Completion, LlmSettings
from pgg.augment.prompt import load_prompt
from pgg.augment.rewrite import Augmented, AugmentSettings, augment
from pgg.augment.template import complete_description, template_description
from pgg.augment.validate import Verdict, check
from pgg.augment.vlm import Described, VlmClient, VlmSettings, clean_description, select_frames

__all__ = [
    "AugmentSettings", "Augmented", "ChatClient", "CircuitBreaker", "CircuitOpen", "Completion",
    "Described",
    "FactSheet", "LlmSettings", "Verdict", "VlmClient", "VlmSettings", "augment", "check",
    "clean_description", "complete_description", "fact_sheet", "load_prompt", "select_frames",
    "template_description",
]
