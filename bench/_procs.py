"""Child processes for the service benchmark: redis-server and uvicorn services.

Each child runs in its own session (Ctrl-C in the terminal reaches only the
benchmark, which then stops its children by pid), logs to a file in the run's
temporary directory, and is stopped with SIGTERM, then SIGKILL.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import httpx
import redis

ROOT = Path(__file__).resolve().parents[1]
START_TIMEOUT_S = 60.0
REDIS_SERVER = "/usr/bin/redis-server"


def free_port() -> int:
    """A free loopback TCP port (the usual bind-to-0 race applies)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Child:
    """A child process started by the benchmark; :meth:`stop` ends it by its pid."""

    def __init__(self, name: str, argv: Sequence[str], port: int, log_dir: Path,
                 env: Mapping[str, str] | None = None) -> None:
        self.name, self.port = name, port
        self.url = f"http://127.0.0.1:{port}"
        self.log_path = log_dir / f"{name}.log"
        self._log = self.log_path.open("wb")
        self.proc = subprocess.Popen(list(argv), cwd=ROOT, env={**os.environ, **(env or {})},
                                     stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def log_tail(self, n: int = 4000) -> str:
        try:
            return self.log_path.read_bytes()[-n:].decode(errors="replace")
        except OSError:
            return ""

    def check_alive(self) -> None:
        if self.proc.poll() is not None:
            raise RuntimeError(f"{self.name} exited with {self.proc.returncode}:\n"
                               f"{self.log_tail()}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._log.close()


def _wait(child: Child, ready: object) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        child.check_alive()
        try:
            if ready():  # type: ignore[operator]
                return
        except (httpx.HTTPError, redis.RedisError, OSError):
            pass
        time.sleep(0.1)
    raise RuntimeError(f"{child.name} not ready in {START_TIMEOUT_S} s:\n{child.log_tail()}")


def start_redis(log_dir: Path) -> Child:
    """redis-server on a free loopback port, in ``log_dir``, no RDB/AOF persistence."""
    port = free_port()
    data = log_dir / "redis"
    data.mkdir(exist_ok=True)
    child = Child("redis", [REDIS_SERVER, "--port", str(port), "--bind", "127.0.0.1",
                            "--dir", str(data), "--save", "", "--appendonly", "no",
                            "--daemonize", "no", "--protected-mode", "no"], port, log_dir)
    child.url = f"redis://127.0.0.1:{port}/0"
    try:
        _wait(child, lambda: redis.Redis(port=port, socket_timeout=1.0).ping())
    except BaseException:
        child.stop()
        raise
    return child


def start_service(module: str, log_dir: Path, env: Mapping[str, str] | None = None,
                  name: str | None = None) -> Child:
    """``uvicorn services.<module>.app:create_app --factory`` on a free loopback port."""
    port = free_port()
    argv = [sys.executable, "-m", "uvicorn", f"services.{module}.app:create_app", "--factory",
            "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning",
            "--no-access-log"]
    full_env = {"PYTHONPATH": str(ROOT), "PGG_LOG_LEVEL": "warning", **(env or {})}
    child = Child(name or module, argv, port, log_dir, full_env)
    try:
        _wait(child, lambda: httpx.get(child.url + "/healthz", timeout=1.0).status_code == 200)
    except BaseException:
        child.stop()
        raise
    return child
