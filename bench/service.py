"""Load benchmark of the service: N simulated robots posting windows over REST.

Starts a real ``redis-server`` (own port, temporary directory, no persistence)
and the services as separate uvicorn processes on loopback:

* ``multi`` (default): gateway (``PGG_REDIS_URL`` + the three stage URLs) and the
  grounding, perception and augmentation services — the deployed topology;
* ``embedded``: the gateway alone, grounding in-process, state in Redis.

The gateway and the grounding service run ``--replicas`` single-worker processes
each (default: one per CPU), and the robots are spread over the gateways.

Windows are detections-only, as the simulator makes them (3 s at 20 Hz, every frame
with its detections) on the bundled map. A few distinct recordings are simulated and
serialized once (not timed); each robot posts its own copy (its own robot and
recording ids) in ``seq`` order, starting a fresh recording when it runs out. The
load generator (asyncio + :mod:`pgg.http1`, HTTP/1.1 keep-alive, one connection per robot) runs
N robots closed-loop (next window as soon as the previous one answered) or paced at
one window per ``--pace`` seconds each (fleet mode), for ``--seconds``. After the
closed loop, ``--fleet`` paced loads at fractions of its windows/s find the highest
served rate whose p99 meets the target.

In the same run it measures:

* the floor: ``Window.model_validate_json(body)`` (the parse and validation every
  service does, :mod:`services.common.body`) + one pipelined Redis GET+SET, per
  window, single-threaded in this process;
* the service time: wall time per window at concurrency 1 (and the gateway's own
  ``timings_ms``);
* peak RSS of every service process (psutil, sampled every 0.5 s) and Redis bytes per
  stored track ((used_memory after - before) / track records in the ``rec`` hashes);
* where the time goes when a target is missed: cProfile of ``Pipeline.submit`` (local
  stages, RedisStore on the same Redis) in this process, plus the per-hop wire cost
  of the remote stages.

Prints JSON, then a markdown table with the targets (unless ``--json``).

Usage: ``python bench/service.py [--quick] [--robots N] [--seconds S] [--pace S]
[--topology multi|embedded|both] [--replicas N] [--fleet F,F,...] [--json]
[--no-profile]``.
"""

# ruff: noqa: E402  (thread limits must be set before numpy is imported)
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # inherited by the services: 2 cores, 4+ processes

import argparse
import asyncio
import contextlib
import cProfile
import io
import json
import pstats
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import psutil
import redis

from pgg.http1 import Http1Error, Http1Pool
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.schemas import Window, parse_window
from pgg.sim import ScenarioConfig, simulate
from services.common.procs import ROOT, Child, start_redis, start_service

ROBOT, REC = "@@ROBOT@@", "@@REC@@"
TARGET_WPS, TARGET_P99_MS, TARGET_FLOOR_X = 333.0, 50.0, 3.0
TARGET_RSS_MB, TARGET_TRACK_BYTES = 500.0, 4096.0
DEFAULT_RESULT_TTL_S = 600.0  # PGG_RESULT_TTL_S default: results kept this long
STAGES = ("grounding", "perception", "augmentation")


# --------------------------------------------------------------------------- workload


@dataclass(frozen=True)
class Workload:
    """Serialized windows of a few simulated recordings, ids as placeholders."""

    recordings: list[list[bytes]]  # [recording][seq] -> JSON body with ROBOT / REC
    frames: int  # frames per window
    detections: float  # mean detections per window
    body_bytes: float  # mean body size


def make_workload(n_recordings: int, minutes: float, seed: int) -> Workload:
    osm_map = load_map(BUNDLED_MAP)
    cfg = ScenarioConfig(robot_id=ROBOT)
    recs: list[list[bytes]] = []
    dets: list[int] = []
    frames = 0
    for i in range(n_recordings):
        rec = simulate(osm_map, cfg, seed=seed + i, minutes=minutes, recording_id=REC)
        recs.append([w.model_dump_json().encode() for w in rec.windows])
        dets += [sum(len(f.detections) for f in w.frames) for w in rec.windows]
        frames = len(rec.windows[0].frames)
    sizes = [len(b) for r in recs for b in r]
    return Workload(recs, frames, float(np.mean(dets)), float(np.mean(sizes)))


def body_for(template: bytes, robot: str, recording: str) -> bytes:
    return template.replace(ROBOT.encode(), robot.encode()).replace(REC.encode(),
                                                                    recording.encode())


def robot_windows(work: Workload, robot: str, index: int) -> Iterator[bytes]:
    """Robot ``robot``'s bodies in order; a fresh recording id each time it runs out."""
    lap = 0
    while True:
        for tmpl in work.recordings[index % len(work.recordings)]:
            yield body_for(tmpl, robot, f"rec{index}-{lap}")
        lap += 1


# --------------------------------------------------------------------------- measurement


def percentiles(lat_s: list[float]) -> dict[str, float]:
    if not lat_s:
        return {"p50_ms": float("nan"), "p95_ms": float("nan"), "p99_ms": float("nan"),
                "mean_ms": float("nan"), "max_ms": float("nan")}
    a = np.asarray(lat_s) * 1e3
    p50, p95, p99 = np.percentile(a, [50, 95, 99])
    return {"p50_ms": round(float(p50), 2), "p95_ms": round(float(p95), 2),
            "p99_ms": round(float(p99), 2), "mean_ms": round(float(a.mean()), 2),
            "max_ms": round(float(a.max()), 2)}


class RssSampler:
    """Peak RSS of a set of processes, sampled every ``period_s`` in a thread."""

    def __init__(self, children: list[Child], period_s: float = 0.5) -> None:
        self._procs = {c.name: psutil.Process(c.pid) for c in children}
        self.peak: dict[str, int] = dict.fromkeys(self._procs, 0)
        self._period = period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def sample(self) -> None:
        """Each service's peak is that of its largest process (a uvicorn worker when the
        service runs several; the supervisor when it runs one)."""
        for name, p in self._procs.items():
            with contextlib.suppress(psutil.Error):
                procs = [p, *p.children(recursive=True)]
                rss = max(q.memory_info().rss for q in procs)
                self.peak[name] = max(self.peak[name], rss)

    def _run(self) -> None:
        while not self._stop.wait(self._period):
            self.sample()

    def __enter__(self) -> RssSampler:
        self.sample()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.sample()

    def mb(self) -> dict[str, float]:
        return {k: round(v / 2**20, 1) for k, v in self.peak.items()}


def cpu_seconds(children: list[Child]) -> dict[str, float]:
    """user + system CPU seconds of each child and of this process (the load generator)."""
    out: dict[str, float] = {}
    for c in children:
        with contextlib.suppress(psutil.Error):
            p = psutil.Process(c.pid)
            total = 0.0
            for q in [p, *p.children(recursive=True)]:  # uvicorn workers
                with contextlib.suppress(psutil.Error):
                    t = q.cpu_times()
                    total += t.user + t.system
            out[c.name] = total
    t = psutil.Process().cpu_times()
    out["bench_client"] = t.user + t.system
    return out


def _busy_s() -> float:
    """Machine-wide busy CPU seconds (all cores)."""
    t = psutil.cpu_times()
    return float(sum(t) - t.idle - getattr(t, "iowait", 0.0))


def measure_floor(work: Workload, redis_url: str, n: int) -> dict[str, float]:
    """parse + validate + one pipelined Redis GET+SET per window, single-threaded."""
    r = redis.Redis.from_url(redis_url)
    bodies = [body_for(b, "floor", "floor") for rec in work.recordings for b in rec]
    times: list[float] = []
    parse: list[float] = []
    try:
        for i in range(n):
            body = bodies[i % len(bodies)]
            t0 = time.perf_counter()
            window = Window.model_validate_json(body)
            t1 = time.perf_counter()
            pipe = r.pipeline(transaction=False)
            pipe.get("bench:floor")
            pipe.set("bench:floor", window.window_id)
            pipe.execute()
            t2 = time.perf_counter()
            times.append(t2 - t0)
            parse.append(t1 - t0)
        r.delete("bench:floor")
    finally:
        r.close()
    return {"floor_ms": round(float(np.median(times)) * 1e3, 3),
            "floor_mean_ms": round(float(np.mean(times)) * 1e3, 3),
            "floor_parse_ms": round(float(np.median(parse)) * 1e3, 3),
            "floor_redis_ms": round(float(np.median(np.subtract(times, parse))) * 1e3, 3)}


@dataclass
class LoadResult:
    latencies: list[float] = field(default_factory=list)
    errors: dict[str, int] = field(default_factory=dict)
    timings: list[dict[str, float]] = field(default_factory=list)
    elapsed_s: float = 0.0

    def error(self, what: str) -> None:
        self.errors[what] = self.errors.get(what, 0) + 1


async def run_load(urls: list[str], work: Workload, robots: int, seconds: float,
                   pace_s: float, prefix: str, keep_timings: bool = False) -> LoadResult:
    """``robots`` concurrent robots posting their windows for ``seconds``; robot i posts
    to gateway ``urls[i % len(urls)]`` (a fixed assignment, as a load balancer's
    connection would be)."""
    out = LoadResult()
    headers = {"content-type": "application/json"}
    async with contextlib.AsyncExitStack() as stack:
        pools = [Http1Pool(u, timeout_s=60.0) for u in urls]
        for pool in pools:
            stack.push_async_callback(pool.aclose)
        t_start = time.perf_counter()
        deadline = t_start + seconds

        async def robot(i: int) -> None:
            pool = pools[i % len(pools)]
            bodies = robot_windows(work, f"{prefix}{i}", i)
            slot = t_start + (pace_s * i / robots if pace_s > 0 else 0.0)
            while True:
                if pace_s > 0:
                    if slot >= deadline:  # not past the end: elapsed_s stays the load's
                        return
                    await asyncio.sleep(max(0.0, slot - time.perf_counter()))
                    slot += pace_s
                if time.perf_counter() >= deadline:
                    return
                body = next(bodies)
                t0 = time.perf_counter()
                try:
                    resp = await pool.request("POST", "/v1/windows", body, headers)
                except Http1Error as exc:
                    out.error(f"Http1Error: {exc}")
                    continue
                dt = time.perf_counter() - t0
                if resp.status_code != 200:
                    out.error(str(resp.status_code))
                    continue
                out.latencies.append(dt)
                if keep_timings:
                    out.timings.append(json.loads(resp.content).get("timings_ms", {}))

        await asyncio.gather(*(robot(i) for i in range(robots)))
        out.elapsed_s = time.perf_counter() - t_start
    return out


def redis_memory(redis_url: str) -> dict[str, Any]:
    """Track records stored, MEMORY USAGE of every key grouped by kind, and the
    largest person record (bytes of its hash field)."""
    r = redis.Redis.from_url(redis_url)
    try:
        used = int(r.info("memory")["used_memory"])
        tracks = recordings = max_person = 0
        by_kind: dict[str, list[int]] = {"rec": [], "ver": [], "meta": [], "result": []}
        for k in r.scan_iter(match="pgg:*", count=1000):
            key = k.decode()
            kind = key.rsplit(":", 1)[-1]
            if ":w:" in key:
                kind = "result"
            if kind == "rec":
                recordings += 1
                fields = r.hkeys(k)
                tracks += sum(1 for f in fields if f != b"_meta")
                persons = [f for f in fields if isinstance(f, bytes) and f.startswith(b"person:")]
                if persons:
                    pipe = r.pipeline(transaction=False)
                    for f in persons:
                        pipe.hstrlen(k, f)
                    max_person = max(max_person, *(int(n) for n in pipe.execute()))
            if kind in by_kind:
                by_kind[kind].append(int(r.memory_usage(k, samples=0) or 0))
    finally:
        r.close()
    return {"used_memory": used, "tracks": tracks, "recordings": recordings,
            "max_person_record_bytes": max_person,
            "bytes_by_kind": {k: sum(v) for k, v in by_kind.items()},
            "keys_by_kind": {k: len(v) for k, v in by_kind.items()}}


# --------------------------------------------------------------------------- topology


def start_topology(topology: str, log_dir: Path, redis_url: str, replicas: int = 1,
                   ) -> dict[str, Child]:
    """The services of ``topology``; on failure stops what it started.

    The gateway and the grounding service (where the CPU goes) run ``replicas``
    single-worker processes each, on their own ports (``gateway0``, ``grounding0``,
    ...; gateway i calls grounding i); perception and augmentation run one. The load
    generator spreads its robots over the gateways, as a Kubernetes Service spreads
    connections over pods. (uvicorn's ``--workers`` share one listening socket, and
    a burst of keep-alive connections then lands on one worker: measured here, one
    of two workers took every connection.)
    """
    children: dict[str, Child] = {}
    try:
        env = {"PGG_REDIS_URL": redis_url}
        if topology == "multi":
            for stage in ("perception", "augmentation"):
                children[stage] = start_service(stage, log_dir=log_dir)
                env[f"PGG_{stage.upper()}_URL"] = children[stage].url
            for i in range(replicas):
                children[f"grounding{i}"] = start_service("grounding", name=f"grounding{i}",
                                                          log_dir=log_dir)
        for i in range(replicas):
            own = dict(env)
            if topology == "multi":
                own["PGG_GROUNDING_URL"] = children[f"grounding{i}"].url
            children[f"gateway{i}"] = start_service("gateway", own, name=f"gateway{i}",
                                                    log_dir=log_dir)
    except BaseException:
        for c in children.values():
            c.stop()
        raise
    return children


def batch_totals(children: dict[str, Child]) -> tuple[float, float]:
    """``(windows, batches)`` grounded so far by the processes that ground in process
    (``pgg_grounding_batch_windows`` sum and count over the grounding services, or the
    gateways in embedded mode)."""
    windows = batches = 0.0
    for name, child in children.items():
        if not name.startswith(("grounding", "gateway")):
            continue
        text = httpx.get(f"{child.url}/metrics", timeout=10.0).text
        for line in text.splitlines():
            if line.startswith("pgg_grounding_batch_windows_sum "):
                windows += float(line.split()[1])
            elif line.startswith("pgg_grounding_batch_windows_count "):
                batches += float(line.split()[1])
    return windows, batches


def gateway_urls(children: dict[str, Child]) -> list[str]:
    """The gateways' base URLs, in replica order."""
    return [c.url for name, c in sorted(children.items()) if name.startswith("gateway")]


def run_topology(topology: str, args: argparse.Namespace, work: Workload,
                 tmp: Path) -> dict[str, Any]:
    log_dir = tmp / topology
    log_dir.mkdir()
    rds = start_redis(log_dir)
    children: dict[str, Child] = {}
    try:
        children = start_topology(topology, log_dir, rds.url, args.replicas)
        gateways = gateway_urls(children)
        gateway = gateways[0]
        used_before = redis_memory(rds.url)["used_memory"]
        floor = measure_floor(work, rds.url, args.floor_windows)
        with RssSampler([*children.values(), rds]) as rss:
            warm = asyncio.run(_count_load(gateway, work, args.warmup_windows, "warm"))
            serial = asyncio.run(_count_load(gateway, work, args.serial_windows, "serial"))
            cpu0 = cpu_seconds([*children.values(), rds])
            sys0 = _busy_s()
            batch0 = batch_totals(children)
            load = asyncio.run(run_load(gateways, work, args.robots, args.seconds, args.pace,
                                        "robot"))
            cpu1 = cpu_seconds([*children.values(), rds])
            sys1 = _busy_s()
            batch1 = batch_totals(children)
            capacity = len(load.latencies) / load.elapsed_s if load.elapsed_s else 0.0
            fleet = [fleet_point(gateways, work, capacity, f, args.fleet_robots,
                                 args.fleet_seconds) for f in args.fleet]
            for c in children.values():
                c.check_alive()
        mem = redis_memory(rds.url)
        ok = len(load.latencies)
        serial_lat = percentiles(serial.latencies)
        stage_ms = {k: round(float(np.mean([t.get(k, 0.0) for t in serial.timings])), 2)
                    for k in ("perception", "grounding", "augmentation", "total")}
        service_ms = serial_lat["p50_ms"]
        tracks = max(mem["tracks"], 1)
        rec_bytes = sum(mem["bytes_by_kind"][k] for k in ("rec", "ver", "meta"))
        cpu_ms = {k: round((cpu1[k] - cpu0[k]) / max(ok, 1) * 1e3, 2) for k in cpu1 if k in cpu0}
        result_bytes = mem["bytes_by_kind"]["result"] / max(mem["keys_by_kind"]["result"], 1)
        out: dict[str, Any] = {
            "topology": topology, "replicas": args.replicas, "robots": args.robots,
            "seconds": args.seconds,
            "pace_s": args.pace, "windows": ok,
            "windows_per_s": round(ok / load.elapsed_s, 2) if load.elapsed_s else 0.0,
            **{k: v for k, v in percentiles(load.latencies).items()},
            "errors": dict(load.errors), "errors_total": sum(load.errors.values()),
            **floor,
            "service_ms": service_ms,
            "service_over_floor": round(service_ms / floor["floor_ms"], 2),
            "serial_windows_per_s": round(len(serial.latencies) / serial.elapsed_s, 2),
            "serial_latency": serial_lat, "gateway_timings_ms": stage_ms,
            "rss_mb": rss.mb(),
            "redis_bytes_per_track": round((mem["used_memory"] - used_before) / tracks, 1),
            "redis_state_bytes_per_track": round(rec_bytes / tracks, 1),
            "redis_max_person_record_bytes": mem["max_person_record_bytes"],
            "cpu_ms_per_window": cpu_ms,
            "cpu_ms_per_window_total": round(sum(cpu_ms.values()), 2),
            # windows grounded together, on average, during the closed loop
            "grounding_batch_mean": round((batch1[0] - batch0[0])
                                          / max(batch1[1] - batch0[1], 1.0), 2),
            # CPU other programs on this machine used during the load phase (contention)
            "foreign_cpu_cores": round(max(0.0, (sys1 - sys0) - sum(
                cpu1[k] - cpu0[k] for k in cpu1 if k in cpu0)) / load.elapsed_s, 2),
            "loadavg_1m": round(os.getloadavg()[0], 2),
            "redis_result_bytes_per_window": round(result_bytes, 1),
            "redis_result_mb_at_target": round(
                TARGET_WPS * DEFAULT_RESULT_TTL_S * result_bytes / 2**20, 1),
            "redis_tracks": mem["tracks"], "redis_recordings": mem["recordings"],
            "redis_used_memory_mb": round(mem["used_memory"] / 2**20, 2),
            "redis_bytes_by_kind": mem["bytes_by_kind"],
            "warmup_errors": dict(warm.errors), "serial_errors": dict(serial.errors),
            "fleet": fleet,
            "sustained_windows_per_s_at_p99_target": max(
                [p["windows_per_s"] for p in fleet if p["meets_p99"]], default=0.0),
        }
        return out
    finally:
        for c in children.values():
            c.stop()
        rds.stop()


def fleet_point(urls: list[str], work: Workload, capacity_wps: float, fraction: float,
                robots: int, seconds: float) -> dict[str, Any]:
    """Paced load offering ``fraction`` of the closed-loop capacity: a fleet whose robots
    each send a window every ``robots / rate`` seconds (open loop, as real robots do).

    ``meets_p99``: p99 <= the target and at least 90 % of the offered rate served.
    """
    rate = max(capacity_wps * fraction, 0.1)
    # At most ``robots``, and few enough that each sends >= 5 windows in ``seconds``
    # (the staggered first interval then skews the served rate by <= 10 %).
    robots = max(2, min(robots, int(rate * seconds / 5.0)))
    pace = robots / rate
    res = asyncio.run(run_load(urls, work, robots, seconds, pace, f"fleet{fraction:g}-"))
    served = len(res.latencies) / res.elapsed_s if res.elapsed_s else 0.0
    lat = percentiles(res.latencies)
    return {"fraction_of_capacity": fraction, "offered_windows_per_s": round(rate, 2),
            "windows_per_s": round(served, 2), "robots": robots, "pace_s": round(pace, 3),
            **lat, "errors_total": sum(res.errors.values()),
            "meets_p99": bool(lat["p99_ms"] <= TARGET_P99_MS and served >= 0.9 * rate
                              and not res.errors)}


async def _count_load(url: str, work: Workload, n: int, prefix: str) -> LoadResult:
    """``n`` windows, one at a time (concurrency 1), one robot per recording in turn."""
    out = LoadResult()
    robots = [robot_windows(work, f"{prefix}{i}", i) for i in range(len(work.recordings))]
    headers = {"content-type": "application/json"}
    async with httpx.AsyncClient(base_url=url, timeout=60.0) as client:
        t_start = time.perf_counter()
        for j in range(n):
            body = next(robots[j % len(robots)])  # round robin: every recording's windows
            t0 = time.perf_counter()
            resp = await client.post("/v1/windows", content=body, headers=headers)
            dt = time.perf_counter() - t0
            if resp.status_code != 200:
                out.error(str(resp.status_code))
                continue
            out.latencies.append(dt)
            out.timings.append(resp.json().get("timings_ms", {}))
        out.elapsed_s = time.perf_counter() - t_start
    return out


# --------------------------------------------------------------------------- profile


def profile_gateway(work: Workload, redis_url: str, n: int, top: int) -> dict[str, Any]:
    """cProfile of the gateway app in this process (ASGI, local stages, RedisStore), per window.

    The same path as the ``embedded`` topology's gateway, less uvicorn/h11 and the socket.
    """
    from pgg.pipeline import AugmentRequest, GroundRequest
    from services.gateway.app import create_app
    from services.gateway.settings import GatewaySettings

    bodies = [body_for(b, "prof", "prof0") for b in work.recordings[0]][:n]
    headers = {"content-type": "application/json"}

    async def go(prof: cProfile.Profile) -> tuple[float, float]:
        app = create_app(GatewaySettings(redis_url=redis_url, log_level="warning"))
        async with app.router.lifespan_context(app), httpx.AsyncClient(
                transport=httpx.ASGITransport(app=app), base_url="http://bench") as client:
            for body in bodies[:1]:  # warm: script load, schema caches
                (await client.post("/v1/windows", content=body, headers=headers)).raise_for_status()
            submit = 0.0
            t0 = time.perf_counter()
            prof.enable()
            for body in bodies[1:]:
                resp = await client.post("/v1/windows", content=body, headers=headers)
                resp.raise_for_status()
                submit += float(resp.json()["timings_ms"]["total"])
            prof.disable()
            return time.perf_counter() - t0, submit

    prof = cProfile.Profile()
    wall, stages_ms = asyncio.run(go(prof))
    m = len(bodies) - 1
    stats = pstats.Stats(prof, stream=io.StringIO())
    rows = []
    for (file, line, fn), (_cc, nc, tt, ct, _callers) in stats.stats.items():  # type: ignore[attr-defined]
        if "/asyncio/" in file or file == __file__ or "_contextvars" in fn:
            continue  # the event loop and this benchmark wrap everything
        short = "/".join(Path(file).parts[-2:]) if "/" in file else file
        ours = file.startswith((str(ROOT / "pgg"), str(ROOT / "services")))
        rows.append({"ours": ours, "function": f"{short}:{line}({fn})", "calls_per_window":
                     round(nc / m, 1), "self_ms": round(tt / m * 1e3, 3),
                     "cum_ms": round(ct / m * 1e3, 3)})
    by_self = sorted(rows, key=lambda r: -r["self_ms"])[:top]
    by_cum = sorted((r for r in rows if r.pop("ours")), key=lambda r: -r["cum_ms"])[:top]
    groups: dict[str, float] = {}
    for (file, _line, fn), (_cc, _nc, tt, _ct, _callers) in stats.stats.items():  # type: ignore[attr-defined]
        g = _component(file, fn)
        groups[g] = groups.get(g, 0.0) + tt / m * 1e3
    by_component = {k: round(v, 2) for k, v in sorted(groups.items(), key=lambda kv: -kv[1])
                    if v >= 0.05}

    # Wire cost per remote hop (the multi topology's extra work), this process, one core:
    # median over repeats, mean over the profiled windows.
    windows = [parse_window(json.loads(b)) for b in bodies]

    def per(fn: Any, k: int = 5) -> float:
        fn()  # the first call builds validators
        times = []
        for _ in range(k):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return float(np.median(times)) * 1e3

    def mean_per(make: Any) -> float:
        return round(float(np.mean([per(make(w)) for w in windows])), 3)

    def validate(model: Any, obj: Any) -> Any:
        text = obj.model_dump_json()
        return lambda: model.model_validate_json(text)

    wire = {"window_model_dump_json_ms": mean_per(lambda w: w.model_dump_json),
            "window_model_validate_json_ms": mean_per(lambda w: validate(Window, w)),
            "parse_window_json_loads_ms": mean_per(_parse_of),
            "ground_request_validate_ms": mean_per(lambda w: validate(
                GroundRequest, GroundRequest(model="default", window=w, records={}))),
            "augment_request_validate_ms": mean_per(lambda w: validate(
                AugmentRequest, AugmentRequest(window=w, facts=[], counts={})))}
    return {"windows": m, "wall_ms_per_window": round(wall / m * 1e3, 2),
            "stages_total_ms_per_window": round(stages_ms / m, 2),
            "self_ms_by_component": by_component, "top_self": by_self,
            "top_cumulative_pgg": by_cum, "wire_per_hop": wire}


_C_OWNERS = ("shapely", "pydantic", "numpy", "_socket", "scipy", "zlib", "json")


def _component(file: str, fn: str) -> str:
    """Who owns a profiled function: pgg.<module>, services.<x>, a package, or builtins."""
    if file == "~":
        return next((o.strip("_") for o in _C_OWNERS if o in fn), "builtins")
    parts = Path(file).parts
    if "site-packages" in parts:
        return parts[parts.index("site-packages") + 1]
    for root in ("pgg", "services"):
        if root in parts:
            i = parts.index(root)
            return ".".join(parts[i:i + 2]).removesuffix(".py")
    return "stdlib." + Path(file).stem


def _parse_of(window: Window) -> Any:
    text = window.model_dump_json()
    return lambda: parse_window(json.loads(text))


def run_profile(work: Workload, args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    log_dir = tmp / "profile"
    log_dir.mkdir()
    rds = start_redis(log_dir)
    try:
        return profile_gateway(work, rds.url, args.profile_windows, args.profile_top)
    finally:
        rds.stop()


# --------------------------------------------------------------------------- report


def targets(r: dict[str, Any]) -> list[tuple[str, str, str, bool]]:
    rss = r["rss_mb"]
    svc = {k: v for k, v in rss.items() if k != "redis"}
    return [
        ("windows/s sustained", f">= {TARGET_WPS:g}", f"{r['windows_per_s']}",
         r["windows_per_s"] >= TARGET_WPS),
        ("p99 latency", f"<= {TARGET_P99_MS:g} ms", f"{r['p99_ms']} ms",
         r["p99_ms"] <= TARGET_P99_MS),
        ("service time / floor", f"<= {TARGET_FLOOR_X:g}x",
         f"{r['service_ms']} / {r['floor_ms']} ms = {r['service_over_floor']}x",
         r["service_over_floor"] <= TARGET_FLOOR_X),
        ("peak RSS per service", f"<= {TARGET_RSS_MB:g} MB",
         ", ".join(f"{k} {v}" for k, v in svc.items()), max(svc.values()) <= TARGET_RSS_MB),
        ("Redis bytes per track", f"<= {TARGET_TRACK_BYTES:g}",
         f"{r['redis_bytes_per_track']}", r["redis_bytes_per_track"] <= TARGET_TRACK_BYTES),
        ("errors", "0", f"{r['errors_total']}", r["errors_total"] == 0),
    ]


def _mode(pace_s: float) -> str:
    return "closed loop" if not pace_s else f"one window / {pace_s:g} s each"


def markdown(results: list[dict[str, Any]], work: Workload,
             profile: dict[str, Any] | None) -> str:
    lines = [f"Workload: {work.frames} frames/window, {work.detections:.0f} detections/window "
             f"(mean), {work.body_bytes / 1024:.0f} KiB JSON/window, "
             f"{os.cpu_count()} CPUs.", ""]
    for r in results:
        lines += [f"### topology `{r['topology']}`: {r['robots']} robots, "
                  f"{_mode(r['pace_s'])}, {r['replicas']} gateway/grounding replica(s), "
                  f"{r['seconds']} s", "",
                  "| target | wanted | measured | |", "|---|---|---|---|"]
        lines += [f"| {n} | {w} | {m} | {'PASS' if ok else 'FAIL'} |"
                  for n, w, m, ok in targets(r)]
        g = r["gateway_timings_ms"]
        lines += ["", f"p50/p95/p99 = {r['p50_ms']}/{r['p95_ms']}/{r['p99_ms']} ms; "
                      f"serial (1 robot): {r['serial_windows_per_s']} windows/s, "
                      f"p50 {r['service_ms']} ms of which gateway timings: perception "
                      f"{g['perception']}, grounding {g['grounding']}, augmentation "
                      f"{g['augmentation']} ms; floor {r['floor_ms']} ms (parse "
                      f"{r['floor_parse_ms']} + Redis {r['floor_redis_ms']}).",
                  f"Redis: {r['redis_tracks']} tracks in {r['redis_recordings']} recordings; "
                  f"state {r['redis_state_bytes_per_track']} B/track (largest person "
                  f"record {r['redis_max_person_record_bytes']} B), results "
                  f"{r['redis_result_bytes_per_window']} B/window, kept for PGG_RESULT_TTL_S "
                  f"(600 s default): {r['redis_result_mb_at_target']} MB at "
                  f"{TARGET_WPS:g} windows/s.",
                  "CPU ms per window during the load (all processes, "
                  f"{r['cpu_ms_per_window_total']} ms total on {os.cpu_count()} cores): "
                  + ", ".join(f"{k} {v}" for k, v in r["cpu_ms_per_window"].items())
                  + f"; other programs used {r['foreign_cpu_cores']} cores meanwhile "
                  f"(load average {r['loadavg_1m']}). Windows grounded together: "
                  f"{r['grounding_batch_mean']} per batch on average.", ""]
        if r["fleet"]:
            lines += ["Fleet (open loop: each robot one window every pace s), offered as a "
                      "fraction of the closed loop's windows/s; highest served rate with p99 "
                      f"<= {TARGET_P99_MS:g} ms: "
                      f"{r['sustained_windows_per_s_at_p99_target']} windows/s.", "",
                      "| fraction | offered w/s | served w/s | robots x pace | p50 ms | "
                      "p95 ms | p99 ms | p99 target |", "|---|---|---|---|---|---|---|---|"]
            lines += [f"| {p['fraction_of_capacity']:g} | {p['offered_windows_per_s']} | "
                      f"{p['windows_per_s']} | {p['robots']} x {p['pace_s']} s | "
                      f"{p['p50_ms']} | {p['p95_ms']} | {p['p99_ms']} | "
                      f"{'PASS' if p['meets_p99'] else 'FAIL'} |" for p in r["fleet"]]
            lines.append("")
    if profile:
        lines += [f"### where the time goes: the gateway app in-process (ASGI, local stages, "
                  f"RedisStore, cProfile on), {profile['wall_ms_per_window']} ms/window over "
                  f"{profile['windows']} windows (stages' timings_ms total "
                  f"{profile['stages_total_ms_per_window']} ms)", "",
                  "Self time by component (ms/window): " + ", ".join(
                      f"{k} {v}" for k, v in profile["self_ms_by_component"].items()), "",
                  "Calls count each resume of a coroutine.", "",
                  "| function | calls/window | self ms/window | cum ms/window |",
                  "|---|---|---|---|"]
        lines += [f"| `{p['function']}` | {p['calls_per_window']} | {p['self_ms']} | "
                  f"{p['cum_ms']} |" for p in profile["top_cumulative_pgg"]]
        lines += ["", "| function (by self time) | calls/window | self ms/window | cum ms |",
                  "|---|---|---|---|"]
        lines += [f"| `{p['function']}` | {p['calls_per_window']} | {p['self_ms']} | "
                  f"{p['cum_ms']} |" for p in profile["top_self"]]
        lines += ["", "Wire cost per remote hop (ms, one core): " + ", ".join(
            f"{k} {v}" for k, v in profile["wire_per_hop"].items())]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--quick", action="store_true", help="5 s, fewer windows")
    ap.add_argument("--robots", type=int, default=32, help="concurrent robots (32)")
    ap.add_argument("--seconds", type=float, default=None, help="load duration (20; quick 5)")
    ap.add_argument("--pace", type=float, default=0.0,
                    help="fleet mode: one window per PACE s per robot (0 = closed loop)")
    ap.add_argument("--topology", choices=("multi", "embedded", "both"), default="multi")
    ap.add_argument("--fleet", type=lambda v: [float(x) for x in v.split(",") if x],
                    default=[0.25, 0.5, 0.75, 0.9],
                    help="paced loads after the closed loop, as fractions of its windows/s "
                         "(comma-separated; empty: none)")
    ap.add_argument("--fleet-robots", type=int, default=64,
                    help="robots of each paced load (64)")
    ap.add_argument("--replicas", type=int, default=os.cpu_count() or 1,
                    help="single-worker processes of the gateway and of the grounding "
                         "service (default: one per CPU)")
    ap.add_argument("--recordings", type=int, default=None,
                    help="distinct simulated recordings (4; quick 2)")
    ap.add_argument("--minutes", type=float, default=None,
                    help="minutes per recording (2; quick 1)")
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--json", action="store_true", help="print only the JSON")
    ap.add_argument("--no-profile", action="store_true",
                    help="skip the profile even when a target is missed")
    ap.add_argument("--profile", action="store_true", help="profile even when all targets pass")
    args = ap.parse_args(argv)
    q = args.quick
    args.seconds = args.seconds if args.seconds is not None else (5.0 if q else 20.0)
    args.recordings = args.recordings or (2 if q else 4)
    args.minutes = args.minutes or (1.0 if q else 2.0)
    args.fleet_seconds = 4.0 if q else 10.0
    args.floor_windows = 50 if q else 200
    args.warmup_windows = 3
    args.serial_windows = 12 if q else 40
    args.profile_windows = 11 if q else 21
    args.profile_top = 12

    work = make_workload(args.recordings, args.minutes, args.seed)
    topologies = ["multi", "embedded"] if args.topology == "both" else [args.topology]
    results: list[dict[str, Any]] = []
    profile: dict[str, Any] | None = None
    with tempfile.TemporaryDirectory(prefix="pgg-bench-") as tmp:
        for topo in topologies:
            results.append(run_topology(topo, args, work, Path(tmp)))
        missed = any(not ok for r in results for *_, ok in targets(r))
        if args.profile or (missed and not args.no_profile):
            profile = run_profile(work, args, Path(tmp))
    report: dict[str, Any] = dict(results[0])
    report["workload"] = {"frames_per_window": work.frames,
                          "detections_per_window": round(work.detections, 1),
                          "body_bytes": round(work.body_bytes),
                          "recordings": args.recordings, "minutes": args.minutes}
    for r in results[1:]:
        report[r["topology"]] = r
    if profile:
        report["profile"] = profile
    print(json.dumps(report, indent=2))
    if not args.json:
        print()
        print(markdown(results, work, profile))
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:  # children were stopped by the finally blocks
        sys.exit(130)
