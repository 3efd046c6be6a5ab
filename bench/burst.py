"""A fleet-wide burst: N robots' gRPC streams each send one window at the same moment.

Starts the grounding service and a gateway (in-memory state, the grounding service
remote, as in the multi-process topology) as separate uvicorn processes on loopback,
once per ``--limits`` value of ``PGG_MAX_INFLIGHT``; opens ``--robots`` gRPC streams
(over 10 channels), lets them all send the bundled sample's first window (~590
detections, one recording per robot) at once, and reports the gateway's peak RSS
(``bench/service.py``'s sampler, every 0.1 s), the time until every window was
answered and what the answers were. A stream whose window is refused resends it after
a second; streams wait for a slot (``services.gateway.inflight``), so none should be.

Usage: ``python bench/burst.py [--robots 1000] [--limits 128,0] [--json]`` (0: no limit).
"""

# ruff: noqa: E402  (sys.path is set before the services are imported)
from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import grpc
import httpx
import psutil

# bench/service.py's RSS sampler; this script runs with bench/ on sys.path
from service import RssSampler

from pgg.demo import SAMPLE
from pgg.schemas import Window
from pgg.sim import read_recording
from services.common.procs import Child, free_port, start_service
from services.gateway import grpc_convert
from services.gateway.pb import grounding_pb2, grounding_pb2_grpc

NO_LIMIT = 10**9
MB = 1024 * 1024


async def _robot(stub: Any, message: Any, gate: asyncio.Event, tally: dict[str, int]) -> None:
    queue: asyncio.Queue[Any] = asyncio.Queue()
    queue.put_nowait(message)

    async def requests() -> Any:
        await gate.wait()
        while (item := await queue.get()) is not None:
            yield item

    async for reply in stub.StreamWindows(requests()):
        if reply.HasField("error") and reply.error.code == "UNAVAILABLE":
            tally["refused"] += 1
            await asyncio.sleep(1.0)
            queue.put_nowait(message)
            continue
        tally["applied" if reply.HasField("result") else "errors"] += 1
        queue.put_nowait(None)


async def _burst(grpc_port: int, window: Window, robots: int) -> tuple[dict[str, int], float]:
    tally = {"applied": 0, "refused": 0, "errors": 0}
    channels = [grpc.aio.insecure_channel(f"127.0.0.1:{grpc_port}") for _ in range(10)]
    stubs = [grounding_pb2_grpc.GroundingStub(c) for c in channels]  # type: ignore[no-untyped-call]
    gate = asyncio.Event()
    tasks = []
    for i in range(robots):
        w = window.model_copy(update={"robot_id": f"burst-{i}"})
        msg = grounding_pb2.GroundWindowRequest(window=grpc_convert.window_to_proto(w))
        tasks.append(asyncio.create_task(_robot(stubs[i % 10], msg, gate, tally)))
    await asyncio.sleep(3.0)  # every stream open
    t0 = time.perf_counter()
    gate.set()
    await asyncio.gather(*tasks)
    seconds = time.perf_counter() - t0
    for c in channels:
        await c.close()
    return tally, seconds


def run_once(limit: int, robots: int, window: Window) -> dict[str, Any]:
    """One burst against fresh processes with ``PGG_MAX_INFLIGHT=limit`` (0: none)."""
    children: list[Child] = []
    try:
        grounding = start_service("grounding")
        children.append(grounding)
        grpc_port = free_port()
        gateway = start_service("gateway", {
            "PGG_GROUNDING_URL": grounding.url, "PGG_GRPC_PORT": str(grpc_port),
            "PGG_MAX_INFLIGHT": str(limit or NO_LIMIT)})
        children.append(gateway)
        warm = httpx.post(f"{gateway.url}/v1/windows", timeout=60.0,
                          json=json.loads(window.model_copy(
                              update={"robot_id": "warm-up"}).model_dump_json()))
        warm.raise_for_status()
        before = psutil.Process(gateway.pid).memory_info().rss
        with RssSampler([gateway], period_s=0.1) as rss:
            tally, seconds = asyncio.run(_burst(grpc_port, window, robots))
        return {"max_inflight": limit or None, "robots": robots,
                "rss_before_mb": round(before / MB, 1), "peak_rss_mb": rss.mb()["gateway"],
                "seconds": round(seconds, 2), **tally}
    finally:
        for child in reversed(children):
            child.stop()


def main() -> None:
    """Parse arguments, run one burst per limit, print JSON and a table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, default=1000)
    ap.add_argument("--limits", default="128,0",
                    help="comma-separated PGG_MAX_INFLIGHT values (0: no limit)")
    ap.add_argument("--json", action="store_true", help="print the JSON only")
    args = ap.parse_args()
    limits = [int(v) for v in args.limits.split(",") if v.strip()]
    window = read_recording(SAMPLE).windows[0]
    runs = [run_once(limit, args.robots, window) for limit in limits]
    print(json.dumps({"runs": runs}, indent=2))
    if args.json:
        return
    print("\n| PGG_MAX_INFLIGHT | robots | RSS before MB | peak RSS MB | s | applied | "
          "refused (resent) | errors |")
    print("|---|---|---|---|---|---|---|---|")
    for r in runs:
        print(f"| {r['max_inflight'] or 'none'} | {r['robots']} | {r['rss_before_mb']} | "
              f"{r['peak_rss_mb']} | {r['seconds']} | {r['applied']} | {r['refused']} | "
              f"{r['errors']} |")


if __name__ == "__main__":
    main()
