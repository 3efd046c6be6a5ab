"""Garbage-collector settings for a long-running service process.

A window is tens of thousands of short-lived objects (pydantic models, floats,
tuples), freed by reference counting; the cyclic collector still runs every 700
net allocations, and every tenth of its runs a full collection walks the whole
heap: the map's features, the imported modules, the ONNX sessions. Measured on
the gateway under load that was about 3 ms of CPU per window. After start-up the
service therefore

* freezes what exists (:func:`gc.freeze`): the map and the modules move to a
  permanent generation that collections skip;
* raises the first threshold (``PGG_GC_THRESHOLD``, default 50,000 allocations;
  0 leaves the interpreter's defaults), so the young generation is collected
  less often; cyclic garbage is still collected.

After a map swap (:func:`after_map_swap`) the new map is frozen like the first,
and the heap the old one held is handed back to the OS: glibc keeps freed memory
in its arenas, so without ``malloc_trim`` a service that had swapped in
Liechtenstein once stayed ~100 MB above one that had loaded it at start-up.
"""

from __future__ import annotations

import ctypes
import gc
import logging
from collections.abc import Callable
from functools import cache

_LOG = logging.getLogger("pgg.services")
DEFAULT_THRESHOLD = 50_000


def tune_gc(threshold: int = DEFAULT_THRESHOLD) -> None:
    """Collect once, freeze the surviving objects, hand the freed heap back to the OS
    (:func:`release_freed_heap`) and set the first GC threshold.

    Call when start-up is done (map loaded, models built). ``threshold`` 0 only
    freezes.
    """
    if threshold < 0:
        raise ValueError(f"PGG_GC_THRESHOLD must be >= 0, got {threshold}")
    gc.collect()
    gc.freeze()
    release_freed_heap()  # what loading the map freed
    if threshold:
        _, g1, g2 = gc.get_threshold()
        gc.set_threshold(threshold, g1, g2)
    _LOG.debug("gc: %d objects frozen, thresholds %s", gc.get_freeze_count(),
               gc.get_threshold())


@cache
def _malloc_trim() -> Callable[[int], int] | None:
    """glibc's ``malloc_trim``, or None where the C library has none (musl, macOS,
    Windows)."""
    try:
        trim: Callable[[int], int] = ctypes.CDLL(None).malloc_trim
    except (OSError, TypeError, AttributeError):
        return None
    return trim


def release_freed_heap() -> bool:
    """Hand the C heap's free pages back to the OS (``malloc_trim(0)``).

    Returns:
        Whether it ran (False where the C library has no ``malloc_trim``: a no-op).
    """
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)  # ctypes releases the GIL for the call
    return True


def after_map_swap() -> None:
    """After a grounding stage swapped its map: collect, freeze the new map with the
    rest of the long-lived heap (as :func:`tune_gc` did at start-up) and release the
    old map's freed heap to the OS. Runs in a worker thread; the collection holds the
    GIL for its duration (~0.1 s with a country's map). What the last freeze kept
    permanent is unfrozen first, so that garbage frozen then (a request's, as the
    swap ran) is collected now rather than kept for good."""
    gc.unfreeze()
    gc.collect()
    gc.freeze()
    released = release_freed_heap()
    _LOG.debug("gc after a map swap: %d objects frozen, heap released: %s",
               gc.get_freeze_count(), released)
