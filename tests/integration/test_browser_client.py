"""A browser as the client: a page from another origin posts windows to the gateway
(a uvicorn process) with ``fetch`` in headless Chromium, plain and gzip-compressed
(``CompressionStream``), and reads the result and the exposed ``X-PGG-Duplicate``.
The gateway allows the page's origin with ``PGG_CORS_ORIGINS``; without it the
browser blocks the response."""

from __future__ import annotations

import functools
import json
import shutil
import subprocess
import threading
from collections.abc import Iterator
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.sim.walk import WalkConfig, walk_windows
from services.common.procs import start_service

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no chromium (.ci/run installs it)")

PAGE = """<!doctype html><html><body><pre id="out">pending</pre><script>
const out = document.getElementById("out");
async function post(body, headers) {
  const resp = await fetch(GATEWAY + "/v1/windows", {method: "POST", body,
    headers: Object.assign({"Content-Type": "application/json"}, headers)});
  const data = await resp.json();
  return resp.status + "|" + resp.headers.get("X-PGG-Duplicate") + "|"
    + (data.description || data.detail);
}
(async () => {
  try {
    const text = await (await fetch("window.json")).text();
    const plain = await post(text, {});
    const again = await post(text, {});
    const other = JSON.parse(text);
    other.recording_id = "browser-gzip";
    const zipped = await new Response(new Blob([JSON.stringify(other)]).stream()
      .pipeThrough(new CompressionStream("gzip"))).arrayBuffer();
    const gz = await post(zipped, {"Content-Encoding": "gzip"});
    out.textContent = JSON.stringify({plain, again, gz});
  } catch (e) { out.textContent = JSON.stringify({failed: String(e)}); }
})();
</script></body></html>
"""


@pytest.fixture
def page_server(tmp_path: Path) -> Iterator[tuple[str, Path]]:
    """A static server for the page (its own origin), on a free loopback port."""
    handler = functools.partial(SimpleHTTPRequestHandler, directory=str(tmp_path))
    server = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", tmp_path
    finally:
        server.shutdown()
        server.server_close()


def _run_page(origin: str, root: Path, gateway: str) -> dict[str, str]:
    windows, _ = walk_windows(load_map(BUNDLED_MAP), WalkConfig(n_windows=1))
    (root / "window.json").write_text(windows[0].model_dump_json())
    (root / "index.html").write_text(PAGE.replace("GATEWAY", json.dumps(gateway)))
    assert CHROMIUM is not None
    done = subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
         f"--user-data-dir={root / 'profile'}", "--virtual-time-budget=30000", "--dump-dom",
         f"{origin}/index.html"], capture_output=True, text=True, timeout=120, check=False)
    dom = done.stdout
    start = dom.index('<pre id="out">') + len('<pre id="out">')
    text = dom[start:dom.index("</pre>", start)]
    out: dict[str, str] = json.loads(text.replace("&quot;", '"').replace("&amp;", "&"))
    return out


def test_a_page_of_an_allowed_origin_grounds_windows(page_server: tuple[str, Path]) -> None:
    origin, root = page_server
    gateway = start_service("gateway", {"PGG_CORS_ORIGINS": f"http://elsewhere:1, {origin}"})
    try:
        out = _run_page(origin, root, gateway.url)
    finally:
        gateway.stop()
    assert "failed" not in out, out
    status, duplicate, description = out["plain"].split("|", 2)
    assert (status, duplicate) == ("200", "false")
    assert description.startswith(("The robot", "A person", "2 persons", "3 persons"))
    assert out["again"] == f"200|true|{description}"  # the stored result, header exposed
    assert out["gz"] == f"200|false|{description}"  # gzip from the browser, same facts


def test_without_cors_the_browser_blocks_the_answer(page_server: tuple[str, Path]) -> None:
    origin, root = page_server
    gateway = start_service("gateway", {"PGG_CORS_ORIGINS": "http://elsewhere:1"})
    try:
        out = _run_page(origin, root, gateway.url)
    finally:
        gateway.stop()
    assert out == {"failed": "TypeError: Failed to fetch"}
