"""``pgg demo``: replay the bundled sample recording against the gateway.

Without ``--url`` the demo starts the embedded gateway (in-memory store,
bundled map, default models) on a free loopback port in this process; with
``--url`` it replays against a gateway already running (``pgg serve`` or a
deployed stack). Each window is posted over HTTP exactly as a robot would,
the grounded descriptions are printed beside the robot's own, the recording
is finalized (RTS-smoothed speeds), and the matches are compared with the
recording's ground truth.
"""

from __future__ import annotations

import argparse
import gzip
import json
import socket
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from pgg.errors import UpstreamUnavailable

SAMPLE = Path(__file__).resolve().parent / "data" / "sample_recording"


def add_demo_command(subparsers: Any) -> None:
    """Register ``pgg demo``."""
    parser = subparsers.add_parser("demo", help="replay the bundled sample recording")
    parser.add_argument("--url", default=None,
                        help="gateway base URL (default: start the embedded gateway)")
    parser.add_argument("--recording", default=str(SAMPLE),
                        help="recording directory (windows.jsonl[.gz], truth.jsonl[.gz])")
    parser.add_argument("--windows", type=int, default=0, help="replay only the first N")
    parser.add_argument("--json", action="store_true", help="print result JSON lines only")
    parser.set_defaults(func=run_demo)


def _lines(directory: Path, stem: str) -> list[dict[str, Any]]:
    for name in (f"{stem}.jsonl", f"{stem}.jsonl.gz"):
        path = directory / name
        if path.is_file():
            opener: Any = gzip.open if name.endswith(".gz") else open
            with opener(path, "rt", encoding="utf-8") as fh:
                return [json.loads(line) for line in fh if line.strip()]
    return []


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@contextmanager
def embedded_gateway() -> Iterator[str]:
    """The embedded gateway on a free loopback port, in a background thread."""
    import uvicorn

    from services.gateway.app import create_app
    from services.gateway.settings import GatewaySettings

    port = _free_port()
    settings = GatewaySettings(host="127.0.0.1", port=port, grpc_port=0)
    server = uvicorn.Server(uvicorn.Config(create_app(settings), host="127.0.0.1", port=port,
                                           log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30.0
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise UpstreamUnavailable("embedded gateway did not start")
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=10.0)


def run_demo(args: argparse.Namespace) -> int:
    """Replay, print, finalize, compare with the truth; returns the exit code."""
    directory = Path(args.recording)
    windows = _lines(directory, "windows")
    truth = {t["window_id"]: t for t in _lines(directory, "truth")}
    if not windows:
        raise UpstreamUnavailable(f"no windows.jsonl(.gz) in {directory}")
    if args.windows > 0:
        windows = windows[:args.windows]
    if args.url:
        return _replay(args.url, windows, truth, args.json)
    with embedded_gateway() as url:
        return _replay(url, windows, truth, args.json)


def _replay(url: str, windows: list[dict[str, Any]], truth: dict[str, dict[str, Any]],
            as_json: bool) -> int:
    import httpx

    from pgg.serve import _bar, _problem

    bar = sys.stderr.isatty() and not as_json
    hits = total = failed = 0
    try:
        with httpx.Client(base_url=url.rstrip("/"), timeout=30.0) as client:
            for i, window in enumerate(windows, 1):
                resp = client.post("/v1/windows", json=window)
                if bar:
                    print(_bar(i, len(windows)), end="", file=sys.stderr, flush=True)
                nl = "\n" if bar else ""
                if resp.status_code != 200:
                    failed += 1
                    print(f"{nl}window {window['window_id']}: {_problem(resp)}",
                          file=sys.stderr)
                    continue
                result = resp.json()
                t = truth.get(window["window_id"])
                if t is not None:
                    seen = {f["osm_id"] for f in result["facts"]
                            if f["kind"] == "building" and f.get("osm_id")}
                    hits += len(seen & set(t["buildings_visible"]))
                    total += len(t["buildings_visible"])
                if as_json:
                    print(json.dumps(result))
                else:
                    print(f"{nl}[{window['window_id']}]\n  baseline: {window.get('description')}"
                          f"\n  grounded: {result['description']}")
            if bar:
                print(file=sys.stderr)
            robot, rec = windows[0]["robot_id"], windows[0]["recording_id"]
            final = client.post(f"/v1/recordings/{robot}/{rec}/finalize")
            if final.status_code != 200:
                print(f"finalize: {_problem(final)}", file=sys.stderr)
                return 1
            if as_json:
                print(json.dumps(final.json()))
            else:
                for fact in final.json()["speeds"]:
                    print(f"{fact['track_id']}: {fact['speed_kmh']:.1f} +- "
                          f"{fact['speed_sigma_kmh']:.1f} km/h (RTS-smoothed)")
    except httpx.HTTPError as exc:
        raise UpstreamUnavailable(f"gateway at {url}: {type(exc).__name__}: {exc}") from exc
    if not as_json:
        print(f"{len(windows) - failed}/{len(windows)} windows grounded via {url}; visible "
              f"buildings named in the window's facts: {hits}/{total}")
    return 1 if failed else 0
