"""Loading a map in a child process: the same map as in process, every failure of the
child a clean error, and the child gone afterwards."""

from __future__ import annotations

import os
import resource
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely

from pgg.errors import InvalidInput, PggError
from pgg.osm import OsmMap, load_map
from pgg.osm.isolated import MapLoadLimits, load_map_isolated
from pgg.osm.load import MapParts, read_map_parts

DATA = Path(__file__).resolve().parents[2] / "data" / "osm"


def _assert_same(a: OsmMap, b: OsmMap) -> None:
    assert (a.frame.lat0_deg, a.frame.lon0_deg, a.frame.alt0_m) == \
        (b.frame.lat0_deg, b.frame.lon0_deg, b.frame.alt0_m)
    assert a.stats == b.stats and a.source == b.source and a.bounds_enu == b.bounds_enu
    for x, y in ((a.buildings, b.buildings), (a.paths, b.paths)):
        assert x.kind == y.kind
        np.testing.assert_array_equal(x.keys, y.keys)
        assert x.tags == y.tags and x.names == y.names
        assert x.usage == y.usage and x.surface == y.surface
        np.testing.assert_array_equal(x.height_m, y.height_m)
        np.testing.assert_array_equal(x.width_m, y.width_m)
        np.testing.assert_array_equal(x.lanes, y.lanes)
        np.testing.assert_array_equal(x.is_area, y.is_area)
        # bit for bit: the same coordinates, rings and parts in the same order
        assert shapely.to_wkb(x.geoms).tolist() == shapely.to_wkb(y.geoms).tolist()


@pytest.mark.parametrize("name", ["vaduz_centre.osm.gz", "tiny.geojson"])
def test_the_child_loads_the_same_map_as_load_map(name: str) -> None:
    _assert_same(load_map_isolated(DATA / name), load_map(DATA / name))


# Readers the child runs instead of read_map_parts (module-level: it imports them).

def _sleeps(path: Path, **_: Any) -> MapParts:
    (path.parent / "child.pid").write_text(str(os.getpid()))
    time.sleep(3600)
    raise AssertionError("not reached")


def _segfaults(path: Path, **_: Any) -> MapParts:
    os.kill(os.getpid(), signal.SIGSEGV)
    raise AssertionError("not reached")


def _is_killed(path: Path, **_: Any) -> MapParts:
    os.kill(os.getpid(), signal.SIGKILL)
    raise AssertionError("not reached")


def _has_a_bug(path: Path, **_: Any) -> MapParts:
    raise RuntimeError("a bug in the reader")


def _needs_memory(path: Path, **_: Any) -> MapParts:
    bytearray(2 * 1024**3)
    raise AssertionError("not reached")


def _smuggles(path: Path, **kw: Any) -> MapParts:
    """A reply that would run code in the parent as it is unpickled."""
    parts = read_map_parts(path, **kw)
    parts.stats["x"] = os.system  # type: ignore[assignment]
    return parts


def _reads_the_environment(path: Path, **kw: Any) -> MapParts:
    parts = read_map_parts(path, **kw)
    parts.stats["secret_seen"] = int("PGG_TEST_SECRET" in os.environ)
    return parts


def test_a_reply_that_names_another_class_is_refused() -> None:
    with pytest.raises(PggError, match=r"may not hold posix\.system") as info:
        load_map_isolated(DATA / "tiny.geojson", reader=_smuggles)
    assert not isinstance(info.value, InvalidInput)


def test_the_child_gets_no_secrets_and_loads_past_descriptor_1023(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A busy server holds many sockets: the reply pipe's descriptor may pass 1023,
    which select.select refused."""
    monkeypatch.setenv("PGG_TEST_SECRET", "hunter2")
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft < 1200:
        if 0 <= hard < 1200:
            pytest.skip(f"this process may hold {hard} descriptors")
        resource.setrlimit(resource.RLIMIT_NOFILE, (1200, hard))
    held = [os.open(os.devnull, os.O_RDONLY) for _ in range(1100)]
    try:
        osm_map = load_map_isolated(DATA / "tiny.geojson", reader=_reads_the_environment)
    finally:
        for fd in held:
            os.close(fd)
    assert osm_map.stats["secret_seen"] == 0


def test_a_child_past_its_time_is_killed_and_422(tmp_path: Path) -> None:
    path = tmp_path / "map.osm"
    path.write_text("<osm/>")
    with pytest.raises(InvalidInput) as info:
        load_map_isolated(path, MapLoadLimits(timeout_s=2.0), reader=_sleeps)
    assert info.value.field == "map"
    assert "did not load within 2 s (the limit PGG_MAP_LOAD_TIMEOUT_S)" in info.value.reason
    pid_file = tmp_path / "child.pid"
    assert pid_file.exists()  # it got to the reader within the 2 s
    with pytest.raises(ProcessLookupError):  # killed and reaped
        os.kill(int(pid_file.read_text()), 0)


def test_a_child_over_its_memory_limit_is_422(tmp_path: Path) -> None:
    with pytest.raises(InvalidInput) as info:
        load_map_isolated(DATA / "tiny.geojson", MapLoadLimits(max_memory_bytes=1024**3),
                          reader=_needs_memory)
    assert info.value.field == "map"
    assert (f"needs more than {1024**3} bytes of memory to load (the limit "
            "PGG_MAP_LOAD_MAX_MEMORY_BYTES)") in info.value.reason


def test_a_child_that_crashes_on_the_file_is_422() -> None:
    with pytest.raises(InvalidInput) as info:
        load_map_isolated(DATA / "tiny.geojson", reader=_segfaults)
    assert info.value.field == "map" and "crashed on this file (SIGSEGV)" in info.value.reason


@pytest.mark.parametrize(("reader", "message"), [
    (_is_killed, "killed (SIGKILL; out of memory?)"),
    (_has_a_bug, "the map loader failed: RuntimeError: a bug in the reader"),
])
def test_a_child_that_fails_for_another_reason_is_a_server_error(reader: Any,
                                                                 message: str) -> None:
    with pytest.raises(PggError) as info:
        load_map_isolated(DATA / "tiny.geojson", reader=reader)
    assert not isinstance(info.value, InvalidInput)  # a 500, not the uploader's fault
    assert message in info.value.message


def test_a_bad_file_is_422_from_the_child(tmp_path: Path) -> None:
    path = tmp_path / "bad.osm"
    path.write_text('<osm version="0.6"><node id="1" lat="abc" lon="9.5"/></osm>')
    with pytest.raises(InvalidInput) as info:
        load_map_isolated(path)
    assert info.value.field == "map" and "wrong format for coordinate" in info.value.reason


def test_the_reader_must_be_importable_by_the_child() -> None:
    def local(path: Path, **_: Any) -> MapParts:
        return read_map_parts(path)

    with pytest.raises(ValueError, match="module-level function"):
        load_map_isolated(DATA / "tiny.geojson", reader=local)


@pytest.mark.parametrize("bad", [{"timeout_s": 0.0}, {"max_memory_bytes": -1},
                                 {"max_inflated_bytes": 0}])
def test_limits_are_checked(bad: dict[str, Any]) -> None:
    with pytest.raises(InvalidInput) as info:
        MapLoadLimits(**bad)
    assert info.value.field in bad
