"""``pgg serve`` (embedded mode: the gateway in one process) and ``pgg replay``.

``pgg serve`` runs the REST gateway with every stage in-process, the in-memory
store (``PGG_REDIS_URL`` switches to Redis) and the bundled map, by default on
127.0.0.1:8080, and gRPC on the same pipeline (:50051). ``pgg replay`` posts a recording's
``windows.jsonl`` to a running gateway and prints the grounded descriptions.

This is the one place in ``pgg`` that reaches into ``services`` (lazily).
"""

from __future__ import annotations

import argparse
import asyncio
import gzip
import json
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import ValidationError

from pgg.errors import InvalidInput, UpstreamUnavailable

if TYPE_CHECKING:
    from fastapi import FastAPI

    from services.gateway.settings import GatewaySettings


def add_serve_commands(subparsers: Any) -> None:
    """Register ``pgg serve`` and ``pgg replay``."""
    serve = subparsers.add_parser("serve", help="run the gateway (REST + gRPC) in one process")
    serve.add_argument("--host", default=None, help="interface (default 127.0.0.1 or PGG_HOST)")
    serve.add_argument("--port", type=int, default=None, help="REST port (default 8080)")
    serve.add_argument("--grpc-port", type=int, default=None,
                       help="gRPC port (default 50051; 0 = no gRPC)")
    serve.add_argument("--map", default=None, help="OSM file (default: bundled Vaduz extract)")
    serve.set_defaults(func=run_serve)

    replay = subparsers.add_parser("replay", help="post a recording to a running gateway")
    replay.add_argument("path", nargs="?", default=None,
                        help="windows.jsonl, or a recording directory holding one")
    replay.add_argument("--url", default="http://127.0.0.1:8080", help="gateway base URL")
    replay.add_argument("--walk", type=int, default=0, metavar="N",
                        help="no path: replay N simulated windows on the bundled map")
    replay.add_argument("--no-finalize", action="store_true",
                        help="do not finalize the recordings afterwards")
    replay.add_argument("--json", action="store_true", help="print result JSON lines only")
    replay.set_defaults(func=run_replay)


# --------------------------------------------------------------------------- serve


def serve_app(settings: GatewaySettings) -> FastAPI:
    """The gateway app of ``pgg serve``: gRPC on ``settings.grpc_port`` (0: none) from the
    app's own lifespan, as the uvicorn factory serves it, its windows counted in the
    same ``/metrics``."""
    from services.gateway.app import create_app

    return create_app(settings, grpc=settings.grpc_port > 0)


def settings_error(exc: ValidationError) -> InvalidInput:
    """A service's settings that do not validate, as the error naming the first bad one
    (``PGG_<FIELD>``, also set by ``--host``, ``--port``, ``--grpc-port``, ``--map``)."""
    err = exc.errors(include_url=False)[0]
    name = f"PGG_{str(err['loc'][0]).upper()}" if err["loc"] else "settings"
    reason = str(err["msg"]).removeprefix("Value error, ")
    return InvalidInput(name, reason + (f" ({len(exc.errors())} settings are invalid)"
                                        if len(exc.errors()) > 1 else ""))


def run_serve(args: argparse.Namespace) -> int:
    """Run until interrupted; returns the exit code."""
    import uvicorn

    from services.gateway.settings import GatewaySettings

    overrides = {k: v for k, v in (("host", args.host), ("port", args.port),
                                   ("grpc_port", args.grpc_port), ("map", args.map))
                 if v is not None}
    try:
        settings = GatewaySettings(**overrides)
    except ValidationError as exc:  # one line naming the setting, not a traceback
        raise settings_error(exc) from None
    if not settings.grounding_url and not Path(settings.map).is_file():
        # the in-process grounding stage loads it at start-up, where uvicorn would log
        # the error as a lifespan traceback and exit 3
        raise InvalidInput("PGG_MAP", f"no such file: {settings.map}")
    app = serve_app(settings)
    store = "redis" if settings.redis_url else "in-memory"
    print(f"pgg serve: REST on http://{settings.host}:{settings.port} ({store} store, "
          f"map {settings.map})", file=sys.stderr)
    if settings.grpc_port:
        print(f"pgg serve: gRPC on {settings.host}:{settings.grpc_port}", file=sys.stderr)
    server = uvicorn.Server(uvicorn.Config(app, host=settings.host, port=settings.port,
                                           log_level=settings.log_level))
    asyncio.run(server.serve())
    return 0


# --------------------------------------------------------------------------- replay


def _window_lines(path: Path) -> Iterator[dict[str, Any]]:
    file = path
    if path.is_dir():
        file = next((p for p in (path / "windows.jsonl", path / "windows.jsonl.gz")
                     if p.is_file()), path / "windows.jsonl")
    if not file.is_file():
        raise InvalidInput("path", f"no windows.jsonl at {path}")
    opener: Any = gzip.open if file.name.endswith(".gz") else open
    n = 0
    try:
        with opener(file, "rb") as fh:  # bytes: a decode error is the line's own
            for n, raw in enumerate(fh, 1):
                try:
                    line = raw.decode("utf-8")
                except UnicodeDecodeError as exc:
                    raise InvalidInput("path", f"{file}:{n}: not UTF-8 text") from exc
                if not line.strip():
                    continue
                try:
                    window = json.loads(line)
                except json.JSONDecodeError as exc:
                    raise InvalidInput("path", f"{file}:{n}: not JSON ({exc.msg})") from exc
                if not isinstance(window, dict):
                    raise InvalidInput("path", f"{file}:{n}: not a JSON object (a window), "
                                       f"got {type(window).__name__}")
                yield window
    except (OSError, EOFError) as exc:  # gzip.BadGzipFile, a cut gzip stream, a read error
        raise InvalidInput("path", f"{file}:{n + 1}: unreadable, cut or corrupt "
                           f"({type(exc).__name__}: {exc})") from exc


def _walk(n: int) -> list[dict[str, Any]]:
    from pgg.osm.load import BUNDLED_MAP, load_map
    from pgg.sim.walk import WalkConfig, walk_windows

    windows, _ = walk_windows(load_map(BUNDLED_MAP), WalkConfig(n_windows=n))
    return [json.loads(w.model_dump_json()) for w in windows]


#: How long ``pgg replay`` keeps retrying a window the gateway shed (503 with
#: ``Retry-After``) before counting it as failed (s).
SHED_RETRY_S = 60.0


def _post_window(client: Any, window: dict[str, Any]) -> Any:
    """POST one window; a window the gateway shed (503 + ``Retry-After``) is sent again
    after the time it asks for, before any later window (a later ``seq`` applied first
    would make the retry late), for up to :data:`SHED_RETRY_S`."""
    waited = 0.0
    while True:
        resp = client.post("/v1/windows", json=window)
        after = resp.headers.get("retry-after", "") if resp.status_code == 503 else ""
        if not after.isdigit() or waited >= SHED_RETRY_S:
            return resp
        pause = max(0.1, float(after))
        time.sleep(pause)
        waited += pause


def _bar(done: int, total: int, width: int = 30) -> str:
    filled = width * done // max(total, 1)
    return f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total}"


def _problem(resp: Any) -> str:
    try:
        body = resp.json()
    except ValueError:
        body = None
    if isinstance(body, dict) and "title" in body:  # a pgg problem document
        return f"{resp.status_code} {body.get('title')}: {body.get('detail')}"
    return f"{resp.status_code}: {resp.text[:200]}"


def _answer(resp: Any, url: str, what: str, key: str) -> dict[str, Any]:
    """The JSON object of a 200 answer, which must hold ``key``.

    Raises:
        UpstreamUnavailable: it is not one (``--url`` is not a pgg gateway).
    """
    try:
        body = resp.json()
    except ValueError:
        body = None
    if not isinstance(body, dict) or key not in body:
        kind = resp.headers.get("content-type") or "no content type"
        raise UpstreamUnavailable(f"gateway at {url}: {what}: 200 answer ({kind}) is no pgg "
                                  f"result (no {key!r}); is --url a pgg gateway?")
    return body


def _line(window: dict[str, Any], result: dict[str, Any]) -> str:
    return f"[{window.get('window_id')}] {result['description']}"


def replay(url: str, windows: Sequence[dict[str, Any]], *, as_json: bool = False,
           finalize: bool = True, describe: Callable[[dict[str, Any], dict[str, Any]], str]
           = _line, on_result: Callable[[dict[str, Any], dict[str, Any]], None] | None = None,
           ) -> int:
    """Post ``windows`` in order to the gateway at ``url`` and finalize their recordings.

    Prints each result (JSON with ``as_json``, else ``describe(window, result)``) and
    the RTS-smoothed speeds, with a progress bar on a terminal; ``on_result`` sees
    every grounded window. Returns the number of failed requests.

    Raises:
        UpstreamUnavailable: the gateway cannot be reached.
    """
    import httpx

    failed = off_map = 0
    recordings: dict[tuple[str, str], None] = {}
    bar = sys.stderr.isatty() and not as_json
    nl = "\n" if bar else ""  # end the progress line before other output
    try:
        with httpx.Client(base_url=url.rstrip("/"), timeout=30.0) as client:
            for i, window in enumerate(windows, 1):
                resp = _post_window(client, window)
                wid = window.get("window_id", f"#{i}")
                if bar:
                    print(_bar(i, len(windows)), end="", file=sys.stderr, flush=True)
                if resp.status_code != 200:
                    failed += 1
                    print(f"{nl}pgg replay: window {wid}: {_problem(resp)}",
                          file=sys.stderr)
                    continue
                recordings[(window["robot_id"], window["recording_id"])] = None
                result = _answer(resp, url, f"window {wid}", "description")
                off_map += bool((result.get("skipped") or {}).get("off_map"))
                if on_result is not None:
                    on_result(window, result)
                print(json.dumps(result) if as_json else f"{nl}{describe(window, result)}")
            if bar:
                print(file=sys.stderr)
            for robot, rec in recordings if finalize else ():
                resp = client.post(f"/v1/recordings/{robot}/{rec}/finalize")
                if resp.status_code != 200:
                    failed += 1
                    print(f"pgg replay: finalize {robot}/{rec}: {_problem(resp)}",
                          file=sys.stderr)
                elif as_json:
                    print(json.dumps(_answer(resp, url, f"finalize {robot}/{rec}", "speeds")))
                else:
                    for fact in _answer(resp, url, f"finalize {robot}/{rec}", "speeds")["speeds"]:
                        print(f"{fact['track_id']}: {fact['speed_kmh']:.1f} +- "
                              f"{fact['speed_sigma_kmh']:.1f} km/h (RTS-smoothed)")
    except httpx.HTTPError as exc:
        raise UpstreamUnavailable(f"gateway at {url}: {type(exc).__name__}: {exc}") from exc
    if off_map:
        print(f"pgg replay: {off_map} window(s) were driven off the gateway's map: their "
              "buildings and paths were not matched (skipped.off_map); is it the map of "
              "where the robot drove?", file=sys.stderr)
    return failed


def run_replay(args: argparse.Namespace) -> int:
    """Post every window, print descriptions, then finalize; exit 1 if any window failed."""
    if args.path is not None:
        windows = list(_window_lines(Path(args.path)))
        if not windows:
            raise InvalidInput("path", f"no windows in {args.path}")
    elif args.walk > 0:
        windows = _walk(args.walk)
    else:
        raise InvalidInput("path", "give a windows.jsonl / recording directory, or --walk N")
    failed = replay(args.url, windows, as_json=args.json, finalize=not args.no_finalize)
    print(f"pgg replay: {len(windows) - failed}/{len(windows)} windows grounded",
          file=sys.stderr)
    return 1 if failed else 0
