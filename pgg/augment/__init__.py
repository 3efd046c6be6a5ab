"""Augmentation: rewriting a scene description so that it carries verified facts."""

from pgg.augment.template import template_description

__all__ = ["template_description"]
