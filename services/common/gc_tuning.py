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
"""

from __future__ import annotations

import gc
import logging

_LOG = logging.getLogger("pgg.services")
DEFAULT_THRESHOLD = 50_000


def tune_gc(threshold: int = DEFAULT_THRESHOLD) -> None:
    """Collect once, freeze the surviving objects and set the first GC threshold.

    Call when start-up is done (map loaded, models built). ``threshold`` 0 only
    freezes.
    """
    if threshold < 0:
        raise ValueError(f"PGG_GC_THRESHOLD must be >= 0, got {threshold}")
    gc.collect()
    gc.freeze()
    if threshold:
        _, g1, g2 = gc.get_threshold()
        gc.set_threshold(threshold, g1, g2)
    _LOG.debug("gc: %d objects frozen, thresholds %s", gc.get_freeze_count(),
               gc.get_threshold())
