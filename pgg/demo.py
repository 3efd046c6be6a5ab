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
    parser.add_argument("--windows", type=_positive_int, default=None,
                        help="replay only the first N (default: all)")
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


def _positive_int(text: str) -> int:
    """An argparse type: an integer >= 1 (0 and negatives replayed every window)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def run_demo(args: argparse.Namespace) -> int:
    """Replay, print, finalize, compare with the truth; returns the exit code."""
    directory = Path(args.recording)
    windows = _lines(directory, "windows")
    truth = {t["window_id"]: t for t in _lines(directory, "truth")}
    if not windows:
        raise UpstreamUnavailable(f"no windows.jsonl(.gz) in {directory}")
    if args.windows is not None:
        windows = windows[:args.windows]
    if args.url:
        return _replay(args.url, windows, truth, args.json)
    with embedded_gateway() as url:
        return _replay(url, windows, truth, args.json)


def _replay(url: str, windows: list[dict[str, Any]], truth: dict[str, dict[str, Any]],
            as_json: bool) -> int:
    from pgg.serve import replay

    tally = {"hits": 0, "total": 0}

    def score(window: dict[str, Any], result: dict[str, Any]) -> None:
        t = truth.get(window["window_id"])
        if t is not None:
            seen = {f["osm_id"] for f in result["facts"]
                    if f["kind"] == "building" and f.get("osm_id")}
            tally["hits"] += len(seen & set(t["buildings_visible"]))
            tally["total"] += len(t["buildings_visible"])

    def describe(window: dict[str, Any], result: dict[str, Any]) -> str:
        return (f"[{window['window_id']}]\n  baseline: {window.get('description')}"
                f"\n  grounded: {result['description']}")

    failed = replay(url, windows, as_json=as_json, describe=describe, on_result=score)
    if not as_json:
        print(f"{len(windows) - failed}/{len(windows)} windows grounded via {url}; visible "
              f"buildings named in the window's facts: {tally['hits']}/{tally['total']}")
    return 1 if failed else 0
