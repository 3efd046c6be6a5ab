"""Shared fixtures: a real ``redis-server`` on a free loopback port.

``redis_server`` (function scope) gives each test its own server, so fault tests
may ``stop()`` / ``start()`` / ``pause()`` it freely; ``redis_session`` is one
server for a whole session (``flush()`` it if a test needs a clean slate);
``redis_factory`` starts extra or persistent (AOF, fsync always) servers. Every
server runs with ``--save "" --appendonly no`` unless ``persistent=True``, in its own
tmp dir, and is killed on teardown. Tests skip when no redis-server is installed.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

REDIS_BIN = shutil.which("redis-server") or "/usr/bin/redis-server"
_START_TIMEOUT_S = 10.0


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _ping(port: int, timeout_s: float = 0.5) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=timeout_s) as s:
            s.sendall(b"PING\r\n")
            return s.recv(64).startswith(b"+PONG")
    except OSError:
        return False


class RedisServer:
    """A ``redis-server`` child process on 127.0.0.1.

    Attributes:
        port: its TCP port (kept across ``stop()`` / ``start()``).
        url: ``redis://127.0.0.1:<port>/0``.
        dir: its working directory (AOF files live here when persistent).
    """

    def __init__(self, workdir: Path, *, persistent: bool = False) -> None:
        self.dir = workdir
        self.persistent = persistent
        self.port = _free_port()
        self._proc: subprocess.Popen[bytes] | None = None
        self._paused = False
        self._started_once = False

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def _args(self) -> list[str]:
        args = [REDIS_BIN, "--port", str(self.port), "--bind", "127.0.0.1",
                "--dir", str(self.dir), "--save", "", "--daemonize", "no",
                "--logfile", str(self.dir / "redis.log")]
        if self.persistent:
            return [*args, "--appendonly", "yes", "--appendfsync", "always"]
        return [*args, "--appendonly", "no"]

    def start(self) -> None:
        """Start (or restart, on the same port) and wait until it answers PING."""
        if self.running:
            return
        for _attempt in range(3):
            self._proc = subprocess.Popen(self._args(), stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL)
            deadline = time.monotonic() + _START_TIMEOUT_S
            while time.monotonic() < deadline and self._proc.poll() is None:
                if _ping(self.port):
                    self._paused = False
                    self._started_once = True
                    return
                time.sleep(0.01)
            self._kill()
            if not self._started_once:
                self.port = _free_port()  # lost the race for the port; try another
            else:
                time.sleep(0.2)  # a restart keeps its port (clients hold the URL)
        log = (self.dir / "redis.log")
        tail = log.read_text(errors="replace")[-2000:] if log.exists() else ""
        raise RuntimeError(f"redis-server did not answer PING on port {self.port}:\n{tail}")

    def _kill(self) -> None:
        if self._proc is None:
            return
        if self._paused:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self._proc.pid, signal.SIGCONT)
        if self._proc.poll() is None:
            self._proc.kill()
        self._proc.wait(timeout=10)
        self._proc = None
        self._paused = False

    def stop(self) -> None:
        """SIGKILL, as a crash would (nothing is flushed); waits until it is gone."""
        self._kill()

    def pause(self) -> None:
        """SIGSTOP: connections stay open but nothing answers (a hung server)."""
        if self._proc is not None and not self._paused:
            os.kill(self._proc.pid, signal.SIGSTOP)
            self._paused = True

    def resume(self) -> None:
        """SIGCONT after :meth:`pause`."""
        if self._proc is not None and self._paused:
            os.kill(self._proc.pid, signal.SIGCONT)
            self._paused = False

    def flush(self) -> None:
        """FLUSHALL (and SCRIPT FLUSH), for tests sharing :func:`redis_session`."""
        with socket.create_connection(("127.0.0.1", self.port), timeout=2.0) as s:
            s.sendall(b"FLUSHALL\r\nSCRIPT FLUSH\r\n")
            reply = b""
            while reply.count(b"\r\n") < 2:
                chunk = s.recv(64)
                if not chunk:
                    break
                reply += chunk


def _require_redis() -> None:
    if not os.access(REDIS_BIN, os.X_OK):
        pytest.skip(f"redis-server not installed ({REDIS_BIN})")


@pytest.fixture
def redis_factory(tmp_path_factory: pytest.TempPathFactory
                  ) -> Iterator[Callable[..., RedisServer]]:
    """``make(persistent=False) -> RedisServer`` (started); all are killed on teardown."""
    _require_redis()
    servers: list[RedisServer] = []

    def make(*, persistent: bool = False) -> RedisServer:
        server = RedisServer(tmp_path_factory.mktemp("redis"), persistent=persistent)
        servers.append(server)
        server.start()
        return server

    yield make
    for server in servers:
        server.stop()


@pytest.fixture
def redis_server(redis_factory: Callable[..., RedisServer]) -> RedisServer:
    """A fresh, non-persistent server for one test (safe to stop / start / pause)."""
    return redis_factory()


@pytest.fixture(scope="session")
def redis_session(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RedisServer]:
    """One non-persistent server for the whole session (do not stop it)."""
    _require_redis()
    server = RedisServer(tmp_path_factory.mktemp("redis-session"))
    server.start()
    yield server
    server.stop()
