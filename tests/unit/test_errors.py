"""Every exception class of pgg and services survives pickle (a process pool sends a
worker's error back pickled: one that does not rebuild breaks the pool), with its
message and attributes; and the error table covers the hierarchy."""

from __future__ import annotations

import importlib
import inspect
import pickle
import pkgutil
from collections.abc import Iterator
from typing import Any

import pytest

import pgg
import services
from pgg.errors import InvalidInput, Overloaded, PggError, mapping_for


def _modules() -> Iterator[str]:
    for package in (pgg, services):
        for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
            if not info.name.endswith("__main__"):  # `python -m pgg` runs the CLI
                yield info.name


def _subclasses(cls: type[BaseException]) -> Iterator[type[BaseException]]:
    for sub in cls.__subclasses__():
        yield sub
        yield from _subclasses(sub)


def _exception_classes() -> list[type[BaseException]]:
    for name in _modules():
        importlib.import_module(name)
    ours = {c for c in _subclasses(BaseException)
            if c.__module__.split(".")[0] in ("pgg", "services")}
    return sorted(ours, key=lambda c: f"{c.__module__}.{c.__qualname__}")


CLASSES = _exception_classes()
SAMPLES: dict[str, Any] = {"str": "frames[2].pose.lat_deg", "str | None": "PGG_MAX_FRAMES",
                           "int": 7, "bool": True, "tuple[int | str, ...]": ("frames", 2, "t_s")}
"""A value for each parameter annotation the classes' ``__init__`` use."""


def _instance(cls: type[BaseException]) -> BaseException:
    """``cls`` built with a sample for every parameter, the optional ones too."""
    args: list[Any] = []
    kwargs: dict[str, Any] = {}
    for p in list(inspect.signature(cls.__init__).parameters.values())[1:]:
        if p.kind is p.VAR_POSITIONAL:
            args.append("connection refused")
        elif p.kind is p.VAR_KEYWORD:
            continue
        else:
            value = SAMPLES[str(p.annotation)]
            if p.kind is p.KEYWORD_ONLY:
                kwargs[p.name] = value
            else:
                args.append(value)
    return cls(*args, **kwargs)


def test_the_classes_are_found() -> None:
    names = {c.__qualname__ for c in CLASSES}
    assert {"PggError", "InvalidInput", "Overloaded", "CorruptRecord", "FieldError",
            "BodyTooLarge", "Http1Error"} <= names


@pytest.mark.parametrize("cls", CLASSES, ids=[c.__qualname__ for c in CLASSES])
def test_every_exception_class_round_trips_through_pickle(cls: type[BaseException]) -> None:
    error = _instance(cls)
    again = pickle.loads(pickle.dumps(error))
    assert type(again) is cls
    assert (again.args, str(again), vars(again)) == (error.args, str(error), vars(error))


def test_invalid_input_keeps_its_field_reason_and_limit() -> None:
    again = pickle.loads(pickle.dumps(InvalidInput("map", "no paths", limit="PGG_X")))
    assert (again.field, again.reason, again.limit, again.message) == (
        "map", "no paths", "PGG_X", "map: no paths")
    assert mapping_for(again).http_status == 422
    shed = pickle.loads(pickle.dumps(Overloaded("busy", retry_after_s=3)))
    assert (shed.retry_after_s, shed.message, mapping_for(shed).http_status) == (3, "busy", 503)


def test_every_pgg_error_maps_to_a_status() -> None:
    for cls in CLASSES:
        if issubclass(cls, PggError):
            assert mapping_for(_instance(cls)).http_status in (404, 409, 422, 500, 503)
