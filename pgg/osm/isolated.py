"""Load a map in a child process, so that parsing never holds the caller's GIL.

pyosmium's iteration over a file (and the inflation of a gzip one) holds the GIL:
a service that loads a country's map in a thread stops answering for seconds.
:func:`load_map_isolated` parses in a child process instead, a fresh interpreter
(``sys.executable -I -c``, the parent's ``sys.path``, a bare environment), bounded
by :class:`MapLoadLimits`.
Not ``multiprocessing``: ``fork`` would copy a threaded server's held locks, and
``spawn``/``forkserver`` re-run the caller's main script in the child (one without
an ``if __name__ == "__main__"`` guard would run again). The child sends back
:class:`~pgg.osm.load.MapParts` with each geometry as WKB (exact doubles; one
vectorized :func:`shapely.from_wkb` here); this process builds the spatial
indexes, which are numpy and GEOS work. A whole pickled :class:`OsmMap` would
be ten times larger (40 MB for Liechtenstein: its edge arrays and trees) and
take longer to unpickle than the indexes take to build.

The garbage of parsing stays in the child and goes with it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import io
import json
import math
import os
import pickle
import selectors
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import shapely

from pgg.errors import InvalidInput, PggError
from pgg.geo.frames import EnuFrame
from pgg.osm.features import FeatureSet
from pgg.osm.load import MapParts, read_map_parts
from pgg.osm.map import OsmMap

#: a child killed by one of these crashed on the file (422); any other death is ours (500).
CRASH_SIGNALS = frozenset({signal.SIGSEGV, signal.SIGBUS, signal.SIGABRT, signal.SIGFPE,
                           signal.SIGILL})

#: how long a child that answered gets to exit before it is killed (s).
_EXIT_GRACE_S = 5
#: bytes read from the child's reply pipe at a time.
_READ_BYTES = 1 << 20

Reader = Callable[..., MapParts]
"""``read_map_parts``'s signature: ``(path, *, max_inflated_bytes) -> MapParts``; a
module-level function (the child imports it by name)."""


@dataclass(frozen=True)
class MapLoadLimits:
    """Bounds of one map load in a child process; the settings that name them.

    Attributes:
        timeout_s: the child is killed after this long (``PGG_MAP_LOAD_TIMEOUT_S``);
            a whole country (Liechtenstein, 2.7 MB of PBF) loads in about 3 s.
        max_memory_bytes: the child's data limit (``RLIMIT_DATA``: its heap and
            private mappings; ``PGG_MAP_LOAD_MAX_MEMORY_BYTES``; 0: none). Parsing
            Liechtenstein peaks at about 150 MB resident.
        max_inflated_bytes: the most OSM XML a ``.osm.gz``/``.osm.bz2`` file may
            inflate to (``PGG_MAX_MAP_DECOMPRESSED_BYTES``).
    """

    timeout_s: float = 300.0
    max_memory_bytes: int = 4 * 1024**3
    max_inflated_bytes: int = 1024**3

    def __post_init__(self) -> None:
        if not self.timeout_s > 0:
            raise InvalidInput("timeout_s", f"must be > 0, got {self.timeout_s}")
        if self.max_memory_bytes < 0:
            raise InvalidInput("max_memory_bytes", f"must be >= 0, got {self.max_memory_bytes}")
        if self.max_inflated_bytes <= 0:
            raise InvalidInput("max_inflated_bytes",
                               f"must be > 0, got {self.max_inflated_bytes}")


def _pack_set(features: FeatureSet) -> dict[str, Any]:
    packed = {f.name: getattr(features, f.name) for f in fields(FeatureSet)}
    packed["geoms"] = shapely.to_wkb(features.geoms)
    return packed


def _unpack_set(packed: dict[str, Any]) -> FeatureSet:
    return FeatureSet(**{**packed, "geoms": shapely.from_wkb(packed["geoms"])})


def _pack(parts: MapParts) -> dict[str, Any]:
    frame = parts.frame
    return {"frame": (frame.lat0_deg, frame.lon0_deg, frame.alt0_m),
            "buildings": _pack_set(parts.buildings), "paths": _pack_set(parts.paths),
            "stats": parts.stats, "source": None if parts.source is None else str(parts.source)}


def _unpack(packed: dict[str, Any]) -> MapParts:
    source = packed["source"]
    return MapParts(frame=EnuFrame(*packed["frame"]), buildings=_unpack_set(packed["buildings"]),
                    paths=_unpack_set(packed["paths"]), stats=packed["stats"],
                    source=None if source is None else Path(source))


def _child_main(request_json: str) -> None:
    """The child's work: parse the file, write the pickled reply, exit.

    Replies: ``("ok", packed)``, ``("invalid", field, reason)``, ``("memory",)`` or
    ``("error", text)``.
    """
    request = json.loads(request_json)
    limits = MapLoadLimits(**request["limits"])
    # a safety net should the parent die without killing this process
    signal.alarm(math.ceil(limits.timeout_s) + _EXIT_GRACE_S)
    # should a container run out of memory, its OOM killer takes this process first
    with contextlib.suppress(OSError):
        Path("/proc/self/oom_score_adj").write_text("1000")
    reply: tuple[Any, ...]
    try:
        if limits.max_memory_bytes:
            import resource  # POSIX; this runs in the child only

            resource.setrlimit(resource.RLIMIT_DATA, (limits.max_memory_bytes,) * 2)
        module, _, name = request["reader"].partition(":")
        reader = getattr(importlib.import_module(module), name)
        parts = reader(Path(request["path"]), max_inflated_bytes=limits.max_inflated_bytes)
        reply = ("ok", _pack(parts))
    except InvalidInput as exc:
        reply = ("invalid", exc.field, exc.reason)
    except MemoryError:
        reply = ("memory",)
    except BaseException as exc:  # reported to the parent, which raises
        reply = ("error", f"{type(exc).__name__}: {exc}")
    try:
        data = pickle.dumps(reply, protocol=pickle.HIGHEST_PROTOCOL)
    except MemoryError:  # the reply itself did not fit
        data = pickle.dumps(("memory",))
    with os.fdopen(request["fd"], "wb") as out:
        out.write(data)


def _read_reply(fd: int, deadline: float) -> bytes | None:
    """Every byte the child writes to ``fd`` until it closes it, or None at ``deadline``
    (``time.monotonic()``). A selector, not ``select.select``: a busy server's pipe may
    get a descriptor above 1023, which ``select`` refuses."""
    chunks: list[bytes] = []
    with selectors.DefaultSelector() as sel:
        sel.register(fd, selectors.EVENT_READ)
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not sel.select(remaining):
                return None
            chunk = os.read(fd, _READ_BYTES)
            if not chunk:
                return b"".join(chunks)
            chunks.append(chunk)


#: what a reply may rebuild besides builtins: numpy arrays (the feature sets).
_REPLY_CLASSES = frozenset({("numpy", "ndarray"), ("numpy", "dtype"),
                            ("numpy._core.multiarray", "_reconstruct"),
                            ("numpy._core.numeric", "_frombuffer"),
                            ("numpy.core.multiarray", "_reconstruct"),
                            ("numpy.core.numeric", "_frombuffer")})


class _ReplyUnpickler(pickle.Unpickler):
    """Unpickles builtins and numpy arrays only: the child parsed an untrusted file, and
    a reply that names any other class is refused rather than run."""

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in _REPLY_CLASSES:
            raise pickle.UnpicklingError(f"a map loader reply may not hold {module}.{name}")
        return super().find_class(module, name)


def _loads(data: bytes) -> Any:
    return _ReplyUnpickler(io.BytesIO(data)).load()


def _died(exitcode: int | None) -> PggError:
    """The error for a child that ended without a reply."""
    if exitcode is not None and exitcode < 0:
        try:
            sig = signal.Signals(-exitcode)
        except ValueError:
            return PggError(f"the map loader process died (signal {-exitcode})")
        if sig in CRASH_SIGNALS:
            return InvalidInput("map", f"the map loader crashed on this file ({sig.name})")
        return PggError(f"the map loader process was killed ({sig.name}; out of memory?) "
                        "before it answered")
    return PggError(f"the map loader process exited (code {exitcode}) before it answered")


def _error(reply: tuple[Any, ...], limits: MapLoadLimits) -> PggError:
    if reply[0] == "invalid":
        return InvalidInput(reply[1], reply[2])
    if reply[0] == "memory":
        return InvalidInput("map", f"needs more than {limits.max_memory_bytes} bytes of "
                            "memory to load (the limit PGG_MAP_LOAD_MAX_MEMORY_BYTES)")
    return PggError(f"the map loader failed: {reply[1]}")


def load_map_isolated(path: str | Path, limits: MapLoadLimits | None = None, *,
                      reader: Reader = read_map_parts) -> OsmMap:
    """:func:`pgg.osm.load_map` of ``path``, parsed in a child process.

    Blocks until the child answers (call it in a thread from an event loop); the
    map is the same as ``load_map(path, max_inflated_bytes=...)`` returns.

    Args:
        path: the map file (the child opens it by name).
        limits: time, memory and inflation bounds (default :class:`MapLoadLimits`).
        reader: what the child runs (a seam for tests; a module-level function).

    Raises:
        InvalidInput: ``map``: the file does not load, the child crashed on it
            (SIGSEGV, SIGABRT...), or it needs more time or memory than ``limits``.
        PggError: the child failed for a reason that is not the file's (an
            unexpected error, killed from outside, could not start).
    """
    limits = limits or MapLoadLimits()
    module, name = getattr(reader, "__module__", "__main__"), reader.__qualname__
    if module == "__main__" or "." in name:
        raise ValueError(f"reader must be a module-level function, got {module}.{name}")
    read_end, write_end = os.pipe()
    request = {"path": str(path), "limits": dataclasses.asdict(limits),
               "reader": f"{module}:{name}", "fd": write_end}
    # Isolated mode (-I: no PYTHON* variables, no user site, no current directory on
    # its path), the parent's sys.path, so that the child imports the same pgg; an
    # environment of the bare minimum: the file it parses is untrusted, and the
    # service's secrets (an LLM key, the Redis URL) are none of its business.
    boot = ("import sys, json; sys.path[:0] = json.loads(sys.argv[1]); "
            "from pgg.osm.isolated import _child_main; _child_main(sys.argv[2])")
    env = {k: v for k, v in os.environ.items()
           if k in ("PATH", "LANG", "LC_ALL", "TMPDIR") or k.endswith("_NUM_THREADS")}
    try:
        child = subprocess.Popen(
            [sys.executable, "-I", "-c", boot, json.dumps(sys.path), json.dumps(request)],
            stdin=subprocess.DEVNULL, pass_fds=(write_end,), close_fds=True, env=env)
    except OSError as exc:
        os.close(read_end)
        raise PggError(f"cannot start the map loader process: {exc}") from exc
    finally:
        os.close(write_end)  # the child holds its own copy: EOF here once it is done
    try:
        data = _read_reply(read_end, time.monotonic() + limits.timeout_s)
        if data is None:
            raise InvalidInput("map", f"did not load within {limits.timeout_s:g} s (the "
                               "limit PGG_MAP_LOAD_TIMEOUT_S)")
        with contextlib.suppress(subprocess.TimeoutExpired):
            child.wait(_EXIT_GRACE_S)  # it only exits now
        try:
            reply = _loads(data)  # numpy arrays and builtins only
        except pickle.UnpicklingError as exc:
            if "may not hold" in str(exc):
                raise PggError(f"the map loader's reply was refused: {exc}") from exc
            reply = None  # nothing or a part: it died before it had written all
        except Exception:  # likewise
            reply = None
    finally:
        if child.poll() is None:
            child.kill()
        child.wait()
        os.close(read_end)
    if reply is None:
        raise _died(child.returncode)
    if reply[0] != "ok":
        raise _error(reply, limits)
    return _unpack(reply[1]).to_map()
