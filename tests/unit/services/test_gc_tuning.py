"""Services freeze their start-up heap and raise the first GC threshold (gc_tuning)."""

from __future__ import annotations

import ctypes
import gc
import platform
from collections.abc import Iterator
from typing import Any

import pytest
from pydantic import ValidationError
from svc_helpers import AppClient

from services.common import gc_tuning
from services.common.gc_tuning import after_map_swap, release_freed_heap, tune_gc
from services.gateway.app import create_app
from services.gateway.settings import GatewaySettings


@pytest.fixture
def gc_state() -> Iterator[None]:
    """Leave the interpreter's collector as it was."""
    before = gc.get_threshold()
    yield
    gc.unfreeze()
    gc.set_threshold(*before)


def test_start_up_freezes_the_heap_and_sets_the_threshold(gc_state: None) -> None:
    gc.unfreeze()
    client = AppClient(create_app(GatewaySettings(gc_threshold=12_345)))
    try:
        assert client.get("/healthz").status_code == 200
        assert gc.get_threshold()[0] == 12_345
        assert gc.get_freeze_count() > 10_000  # modules, settings, the bundled map
    finally:
        client.close()


def test_threshold_zero_keeps_the_default_but_still_freezes(gc_state: None) -> None:
    gc.unfreeze()
    default = gc.get_threshold()
    tune_gc(0)
    assert gc.get_threshold() == default
    assert gc.get_freeze_count() > 0


def test_garbage_cycles_are_still_collected(gc_state: None) -> None:
    tune_gc(1_000)

    class Node:
        def __init__(self) -> None:
            self.me = self

    gc.collect()
    for _ in range(5_000):  # 5x the threshold of cycles: the collector must run
        Node()
    assert sum(isinstance(o, Node) for o in gc.get_objects()) < 5_000


def test_bad_threshold_names_the_setting(gc_state: None,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ValueError, match="PGG_GC_THRESHOLD"):
        tune_gc(-1)
    monkeypatch.setenv("PGG_GC_THRESHOLD", "-5")
    with pytest.raises(ValidationError, match="gc_threshold"):
        GatewaySettings()


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="malloc_trim is glibc's")
def test_the_freed_heap_is_released_with_glibc() -> None:
    assert release_freed_heap() is True


def test_releasing_is_a_no_op_without_malloc_trim(monkeypatch: pytest.MonkeyPatch) -> None:
    """musl, macOS, Windows: no malloc_trim in the C library, nothing happens."""
    def no_libc(*_: Any) -> Any:
        raise OSError("no C library here")

    gc_tuning._malloc_trim.cache_clear()
    monkeypatch.setattr(ctypes, "CDLL", no_libc)
    try:
        assert release_freed_heap() is False
    finally:
        gc_tuning._malloc_trim.cache_clear()


def test_after_a_map_swap_the_new_map_is_frozen_too(gc_state: None) -> None:
    tune_gc(0)
    frozen = gc.get_freeze_count()
    new_map = [[i] for i in range(10_000)]  # 10,000 containers the collector tracks
    after_map_swap()
    assert gc.get_freeze_count() >= frozen + len(new_map)
