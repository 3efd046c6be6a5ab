"""Fixtures: the scripted chat server (``llm_server.py``) on a free loopback port, in a thread."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator

import pytest
import uvicorn
from llm_server import ScriptedLlm


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="session")
def _llm_server() -> Iterator[ScriptedLlm]:
    llm = ScriptedLlm()
    port = _free_port()
    config = uvicorn.Config(llm.app(), host="127.0.0.1", port=port, log_level="error",
                            lifespan="off", ws="none", timeout_graceful_shutdown=1)
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10.0
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            pytest.fail("scripted LLM server did not start")
        time.sleep(0.01)
    llm.base_url = f"http://127.0.0.1:{port}"
    yield llm
    server.should_exit = True
    thread.join(timeout=5.0)


@pytest.fixture
def llm(_llm_server: ScriptedLlm) -> Iterator[ScriptedLlm]:
    _llm_server.reset()
    yield _llm_server
    _llm_server.reset()
