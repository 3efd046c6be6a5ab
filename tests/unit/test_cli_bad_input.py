"""The console script on bad input, as an integrator meets it: one line naming the
argument or file and the reason, exit 2 (130 on Ctrl-C), no traceback, and no
partial or clobbered output."""

from __future__ import annotations

import gzip
import shutil
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import pytest

from pgg.cli import join_negative_values, main

DATA = Path(__file__).resolve().parents[1] / "data" / "osm"
VADUZ = DATA / "vaduz_centre.osm.gz"
IN_VADUZ = "9.520,47.138,9.524,47.141"


def _err(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


def test_ctrl_c_is_one_line_and_exit_130(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    def interrupted(*_: Any, **__: Any) -> Any:
        raise KeyboardInterrupt

    monkeypatch.setattr("pgg.sim.cli.simulate", interrupted)
    assert main(["simulate", "--map", str(VADUZ), "-o", str(tmp_path / "rec")]) == 130
    assert _err(capsys).strip() == "pgg simulate: interrupted"
    assert not (tmp_path / "rec").exists()


@pytest.mark.parametrize(("argv", "joined"), [
    (["--bbox", "-122.4,37.7,-122.3,37.8"], ["--bbox=-122.4,37.7,-122.3,37.8"]),
    (["--bbox", "-1e-3,2,3,4"], ["--bbox=-1e-3,2,3,4"]),
    (["--seed", "-1"], ["--seed", "-1"]),  # argparse takes a lone negative number itself
    (["--bbox=-1,2,3,4"], ["--bbox=-1,2,3,4"]),
    (["-o", "-1,2"], ["-o", "-1,2"]),  # a short option is left to argparse
])
def test_negative_value_lists_reach_their_option(argv: list[str], joined: list[str]) -> None:
    assert join_negative_values(argv) == joined


def test_a_western_bbox_is_read_as_a_bbox(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    # it was "argument --bbox: expected one argument"; now the box is read and is off the map
    out = tmp_path / "w.osm"
    assert main(["map", "clip", str(VADUZ), "--bbox", "-122.4,37.7,-122.3,37.8",
                 "-o", str(out)]) == 2
    assert "bbox: no way or area of vaduz_centre.osm.gz touches -122.4,37.7" in _err(capsys)
    assert not out.exists()


def test_clip_onto_its_source_is_refused_and_the_source_kept(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "v.osm.gz"
    shutil.copy(VADUZ, src)
    before = src.read_bytes()
    assert main(["map", "clip", str(src), "--bbox", IN_VADUZ, "-o", str(src)]) == 2
    assert "out: " in _err(capsys) and src.read_bytes() == before


@pytest.mark.parametrize("bbox", ["10,48,10.1,48.1", "179,47,-179,48"])
def test_clip_of_a_box_off_the_map_writes_nothing(tmp_path: Path, bbox: str,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    fresh, old = tmp_path / "fresh.osm", tmp_path / "old.osm"
    old.write_text("previous extract")
    for out in (fresh, old):
        assert main(["map", "clip", str(VADUZ), "--bbox", bbox, "-o", str(out)]) == 2
        assert _err(capsys).startswith("error: bbox: no way or area")
    assert not fresh.exists() and old.read_text() == "previous extract"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.osm"]  # no partial left


@pytest.mark.parametrize(("make", "reason"), [
    (lambda d: (d / "x.osm").mkdir(), "is a directory"),
    (lambda d: None, "no such directory"),
])
def test_clip_output_that_cannot_be_written(tmp_path: Path, make: Any, reason: str,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    make(tmp_path)
    out = tmp_path / "x.osm" if reason == "is a directory" else tmp_path / "no" / "x.osm"
    assert main(["map", "clip", str(VADUZ), "--bbox", IN_VADUZ, "-o", str(out)]) == 2
    err = _err(capsys)
    assert err.startswith("error: out: ") and reason in err


@pytest.mark.parametrize(("extra", "reason"), [
    (["--seed", "-1"], "pgg: error: seed: must be an integer >= 0, got -1"),
    (["--minutes", "1e9"], "pgg: error: minutes: at most 1440 (28800 windows of 3 s)"),
])
def test_simulate_refuses_a_seed_or_length_it_cannot_make(
        tmp_path: Path, extra: list[str], reason: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "rec"
    assert main(["simulate", "--map", str(VADUZ), "-o", str(out), *extra]) == 2
    assert _err(capsys).startswith(reason)
    assert not out.exists()


def test_simulate_into_a_file_names_it(tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    file = tmp_path / "taken"
    file.write_text("mine")
    for out in (file, file / "rec"):
        assert main(["simulate", "--map", str(VADUZ), "--minutes", "0.05",
                     "-o", str(out)]) == 2
        err = _err(capsys)
        assert err.startswith("pgg: error: out: ") and str(out) in err
    assert file.read_text() == "mine"


def test_simulate_interrupted_while_writing_leaves_no_recording(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    from pgg.schemas import Window

    calls = {"n": 0}
    dump = Window.model_dump_json

    def dump_then_interrupt(self: Window, **kw: Any) -> str:
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return dump(self, **kw)

    monkeypatch.setattr(Window, "model_dump_json", dump_then_interrupt)
    out = tmp_path / "rec"
    assert main(["simulate", "--map", str(VADUZ), "--minutes", "0.2", "-o", str(out)]) == 130
    assert _err(capsys).strip() == "pgg simulate: interrupted"
    assert list(out.iterdir()) == []  # no windows.jsonl with one window of four


WINDOW = '{"robot_id": "r", "recording_id": "x", "window_id": "x/0"}\n'


@pytest.mark.parametrize(("content", "reason"), [
    (WINDOW.encode() + b"[1, 2]\n", "windows.jsonl:2: not a JSON object (a window), got list"),
    (WINDOW.encode() + b"\xff\xfe\n", "windows.jsonl:2: not UTF-8 text"),
    (b"\n\n", "no windows in"),
    # the nine whole lines before the cut are read; the tenth is named
    (gzip.compress(WINDOW.encode() * 50, mtime=0)[:60],
     "windows.jsonl.gz:10: unreadable, cut or corrupt (EOFError"),
    (b"not gzip at all", "windows.jsonl.gz:1: unreadable, cut or corrupt (BadGzipFile"),
])
def test_replay_of_a_bad_windows_file_names_the_line(
        tmp_path: Path, content: bytes, reason: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    name = "windows.jsonl.gz" if "gz" in reason else "windows.jsonl"
    (tmp_path / name).write_bytes(content)
    # the file is read before the gateway is called: port 1 is never reached
    assert main(["replay", str(tmp_path), "--url", "http://127.0.0.1:1"]) == 2
    err = _err(capsys)
    assert err.startswith("pgg: error: path: ") and reason in err


class _NotAGateway(BaseHTTPRequestHandler):
    """Any POST answers 200 with this class's body: a web server that is not pgg."""

    body, content_type = b"<html>hello</html>", "text/html"

    def do_POST(self) -> None:
        self.rfile.read(int(self.headers.get("content-length", 0)))
        self.send_response(200)
        self.send_header("content-type", self.content_type)
        self.send_header("content-length", str(len(self.body)))
        self.end_headers()
        self.wfile.write(self.body)

    def log_message(self, *_: Any) -> None:
        pass


class _OtherJson(_NotAGateway):
    body, content_type = b'{"ok": true}', "application/json"


@pytest.mark.parametrize(("handler", "kind"), [(_NotAGateway, "text/html"),
                                               (_OtherJson, "application/json")])
def test_replay_to_a_server_that_is_not_a_gateway(
        tmp_path: Path, handler: type[BaseHTTPRequestHandler], kind: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "windows.jsonl").write_text(WINDOW)
    server = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}"
        assert main(["replay", str(tmp_path), "--url", url]) == 2
    finally:
        server.shutdown()
        server.server_close()
    err = _err(capsys)
    assert f"window x/0: 200 answer ({kind}) is no pgg result" in err
    assert "is --url a pgg gateway?" in err


EVAL = Path(__file__).resolve().parents[1] / "data" / "eval"


@pytest.mark.parametrize(("extra", "reason"), [
    (["--seed", "-1"], "pgg: error: seed: must be an integer >= 0, got -1"),
    (["--resamples", "10000000000000"], "pgg: error: n_resamples: at most 12500000 for 4 "),
    (["--digits", "-1"], "pgg: error: digits: must be an integer in [0, 15], got -1"),
])
def test_eval_refuses_a_seed_resample_count_or_digits_it_cannot_use(
        extra: list[str], reason: str, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["eval", "--matches", str(EVAL / "matches.jsonl"), "--resamples", "20", *extra]
    assert main(argv) == 2
    assert _err(capsys).startswith(reason)


def test_serve_with_a_missing_map_exits_naming_it(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    # it was uvicorn's lifespan traceback and exit status 3
    missing = tmp_path / "nope.osm"
    assert main(["serve", "--port", "0", "--grpc-port", "0", "--map", str(missing)]) == 2
    assert _err(capsys).strip() == f"pgg: error: PGG_MAP: no such file: {missing}"


@pytest.mark.parametrize("n", ["0", "-2"])
def test_demo_windows_must_be_positive(n: str, capsys: pytest.CaptureFixture[str]) -> None:
    # both replayed all 40 windows
    with pytest.raises(SystemExit) as exit_:
        main(["demo", "--windows", n])
    assert exit_.value.code == 2
    assert f"argument --windows: must be >= 1, got {n}" in _err(capsys)


@pytest.mark.parametrize("command", [["map", "info"], ["map", "clip", "--bbox", IN_VADUZ,
                                                       "-o", "unused.osm"]])
def test_a_directory_given_as_the_map_is_named_a_directory(
        tmp_path: Path, command: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    # it was "no such file" for a folder that is there
    assert main([*command, str(tmp_path)]) == 2
    assert f"map: {tmp_path} is a directory, not a map file" in _err(capsys)


@pytest.mark.parametrize(("rec_id", "reason"), [
    ("../x", "recording_id: must not contain '/'"),
    ("", "recording_id: must be a non-empty string"),  # it became sim-0 silently
    ("..", "recording_id: must not be '..'"),
])
def test_simulate_refuses_a_recording_id_the_gateway_refuses(
        tmp_path: Path, rec_id: str, reason: str, capsys: pytest.CaptureFixture[str]) -> None:
    # such a recording was written, then every window of it was a 422 at the gateway
    out = tmp_path / "rec"
    assert main(["simulate", "--map", str(VADUZ), "--minutes", "0.05", "-o", str(out),
                 "--recording-id", rec_id]) == 2
    assert _err(capsys).startswith(f"pgg: error: {reason}")
    assert not out.exists()
