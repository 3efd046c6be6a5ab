"""The console script: demo, map info, map clip, template text."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pgg.augment.template import template_description
from pgg.cli import main
from pgg.osm.load import load_map
from pgg.schemas import Fact

DATA = Path(__file__).resolve().parents[1] / "data" / "osm"


def test_demo_replays_the_sample_over_http(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--windows", "3"]) == 0
    out = capsys.readouterr().out
    assert out.count("grounded: ") == 3
    assert "3/3 windows grounded via http://127.0.0.1:" in out
    assert "km/h (RTS-smoothed)" in out


def test_demo_json_lines(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--windows", "2", "--json"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [line["window_id"] for line in lines[:2]] == ["vaduz-sample/0000",
                                                        "vaduz-sample/0001"]
    assert all(any(f["kind"] == "building" for f in line["facts"]) for line in lines[:2])
    assert "speeds" in lines[2]  # the finalize result


def test_demo_without_a_recording_is_a_clean_error(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--recording", str(tmp_path)]) == 2
    assert "no windows.jsonl" in capsys.readouterr().err


def test_map_info_and_clip(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = DATA / "vaduz_centre.osm.gz"
    assert main(["map", "info", str(src), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["buildings"] == len(load_map(src).buildings)
    out = tmp_path / "small.osm"
    assert main(["map", "clip", str(src), "--bbox", "9.520,47.137,9.524,47.140",
                 "-o", str(out)]) == 0
    small = load_map(out)
    assert 0 < len(small.buildings) < info["buildings"]


def test_python_dash_m_pgg_is_the_pgg_command(tmp_path: Path) -> None:
    src = DATA / "vaduz_centre.osm.gz"
    run = subprocess.run([sys.executable, "-m", "pgg", "map", "info", str(src), "--json"],
                         capture_output=True, text=True, check=False, timeout=120)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["buildings"] == len(load_map(src).buildings)
    bad = subprocess.run([sys.executable, "-m", "pgg", "no-such-command"],
                         capture_output=True, text=True, check=False, timeout=120)
    assert bad.returncode == 2 and "invalid choice" in bad.stderr


def _ignores_sigpipe(pid: int) -> bool:
    """Whether process ``pid`` ignores SIGPIPE (Linux: the SigIgn mask in /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigIgn:"):
            return bool(int(line.split()[1], 16) >> (signal.SIGPIPE - 1) & 1)
    raise AssertionError("no SigIgn line")


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="Linux /proc")
def test_pgg_serve_keeps_sigpipe_ignored_and_a_listing_command_does_not() -> None:
    """A server that took SIGPIPE's default would die (exit 141, no log line) when a
    client leaves before its answer; ``pgg map info | head`` should end quietly."""
    with socket.socket() as a, socket.socket() as b:
        a.bind(("127.0.0.1", 0))
        b.bind(("127.0.0.1", 0))
        port, grpc_port = a.getsockname()[1], b.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "pgg", "serve", "--port", str(port),
                             "--grpc-port", str(grpc_port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        for _ in range(600):
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                    break
            except OSError:
                assert proc.poll() is None, "pgg serve exited"
                time.sleep(0.1)
        assert _ignores_sigpipe(proc.pid)
    finally:
        proc.terminate()
        proc.wait(30)
    before = signal.getsignal(signal.SIGPIPE)
    try:
        assert main(["map", "info", str(DATA / "vaduz_centre.osm.gz"), "--json"]) == 0
        assert signal.getsignal(signal.SIGPIPE) == signal.SIG_DFL
    finally:
        signal.signal(signal.SIGPIPE, before)


def test_malformed_map_is_a_clean_error(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.osm"
    bad.write_text("<osm><node id='1' lat='x'")
    assert main(["map", "info", str(bad)]) == 2
    assert "map" in capsys.readouterr().err


def test_template_states_only_confident_facts() -> None:
    facts = [
        Fact(kind="person", track_id="Person_01", speed_kmh=5.04),
        Fact(kind="path", track_id="robot", osm_id="way/3", usage="footway", surface="sand",
             probability=0.9),
        Fact(kind="building", track_id="b1", osm_id="way/1", name="O", probability=0.95),
        Fact(kind="building", track_id="b2", osm_id="way/2", name="Museum", probability=0.3),
    ]
    text = template_description(facts, {"car": 16, "person": 1})
    assert text == ("A person, Person_01, walks at 5 km/h along a sand footway near "
                    "Building O. In view: 16 cars.")
    two = [*facts, Fact(kind="person", track_id="Person_02", speed_kmh=3.2)]
    two[1] = two[1].model_copy(update={"surface": "asphalt"})
    assert template_description(two).startswith(
        "2 persons, Person_01 (5 km/h) and Person_02 (3 km/h), walk along an asphalt footway")
    # a speed still too uncertain (a track just begun) is not stated
    unsure = [f.model_copy(update={"speed_sigma_kmh": 4.0}) if f.kind == "person" else f
              for f in facts]
    assert template_description(unsure).startswith("A person, Person_01, walks along a sand")


class _Resp:
    def __init__(self, status: int, retry_after: str | None = None) -> None:
        self.status_code = status
        self.headers = {} if retry_after is None else {"retry-after": retry_after}


def test_replay_resends_a_shed_window_before_the_next(monkeypatch: pytest.MonkeyPatch) -> None:
    """A window the gateway shed (503 + Retry-After) is sent again, after the wait it
    asks for, before any later window; other errors are not retried."""
    from pgg import serve

    slept: list[float] = []
    monkeypatch.setattr(serve.time, "sleep", slept.append)

    class Client:
        def __init__(self, answers: list[_Resp]) -> None:
            self.answers, self.sent = answers, 0

        def post(self, path: str, json: object) -> _Resp:
            self.sent += 1
            return self.answers.pop(0)

    shed_twice = Client([_Resp(503, "1"), _Resp(503, "2"), _Resp(200)])
    assert serve._post_window(shed_twice, {}).status_code == 200
    assert shed_twice.sent == 3 and slept == [1.0, 2.0]
    down = Client([_Resp(503), _Resp(200)])  # a 503 without Retry-After: Redis down
    assert serve._post_window(down, {}).status_code == 503 and down.sent == 1
    # it gives up after SHED_RETRY_S
    monkeypatch.setattr(serve, "SHED_RETRY_S", 3.0)
    slept.clear()
    always = Client([_Resp(503, "2")] * 10)
    assert serve._post_window(always, {}).status_code == 503
    assert slept == [2.0, 2.0] and always.sent == 3


@pytest.mark.parametrize(("env", "named"), [
    ({"PGG_LLM_URL": "ftp://llm.lan"}, "PGG_LLM_URL: PGG_LLM_URL='ftp://llm.lan' is no http"),
    ({"PGG_MAX_FRAMES": "5000"}, "PGG_MAX_FRAMES: PGG_MAX_FRAMES=5000 is above"),
    ({"PGG_MAX_BATCH": "0"}, "PGG_MAX_BATCH: Input should be greater than or equal to 1"),
])
def test_pgg_serve_with_a_bad_setting_exits_naming_it(
        env: dict[str, str], named: str, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    # one line and exit status 2, as for any other bad input; it was a pydantic traceback
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    assert main(["serve", "--port", "0", "--grpc-port", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"pgg: error: {named}") and "Traceback" not in err
