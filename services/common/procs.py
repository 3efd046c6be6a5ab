"""Child processes for integration tests and benchmarks: redis-server and uvicorn services.

Each child listens on a free loopback port, runs in its own session (Ctrl-C in the
terminal reaches only the parent, which then stops its children by pid), writes
stdout and stderr to a log file (never a pipe that could fill up and block it) and
is stopped with SIGTERM, then SIGKILL. A child that fails to become ready is stopped
and the error shows the tail of its log.

Used from a source checkout (``ROOT``, the children's working directory and
``PYTHONPATH``), not from an installed service.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO

import httpx

ROOT = Path(__file__).resolve().parents[2]
START_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 10.0
HOST = "127.0.0.1"

Env = Mapping[str, str] | None
ServiceSpecs = Mapping[str, tuple[str, Env]]


def free_port() -> int:
    """A free loopback TCP port (the usual bind-to-0 race applies)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def http_ready(url: str) -> Callable[[], bool]:
    """A readiness check: ``GET url`` answers 200 within 1 s."""
    return lambda: httpx.get(url, timeout=1.0).status_code == 200


def redis_ready(port: int) -> Callable[[], bool]:
    """A readiness check: the Redis on ``port`` answers ``PING`` with ``PONG``.

    Raw RESP over a socket, so that redis-py stays in ``pgg/state`` (STYLE.md).
    """

    def ping() -> bool:
        with socket.create_connection((HOST, port), timeout=1.0) as s:
            s.sendall(b"PING\r\n")
            return s.recv(64).startswith(b"+PONG")

    return ping


class Child:
    """A child process listening on ``port``; :meth:`stop` ends it by its pid.

    Args:
        name: label for errors and the log file name (``<log_dir>/<name>.log``).
        argv: the full command line, executable first.
        port: the loopback TCP port it listens on.
        env: variables added to (or replacing) this process's environment.
        log_dir: where its log goes; ``None`` keeps it in an anonymous temporary
            file, gone after :meth:`stop` (a named file outlives it, for a post-mortem).
        ready: readiness check for :meth:`wait_ready`; ``None``: ``GET <url>/healthz``
            answers 200.
        url: what clients connect to; ``None``: ``http://127.0.0.1:<port>``.
    """

    def __init__(self, name: str, argv: Sequence[str], port: int, *, env: Env = None,
                 log_dir: Path | None = None, ready: Callable[[], bool] | None = None,
                 url: str | None = None) -> None:
        self.name, self.argv, self.port = name, list(argv), port
        self.url = url or f"http://{HOST}:{port}"
        self._ready = ready or http_ready(f"http://{HOST}:{port}/healthz")
        self.log_path = log_dir / f"{name}.log" if log_dir is not None else None
        self._log: IO[bytes] = (self.log_path.open("wb") if self.log_path is not None
                                else tempfile.TemporaryFile())  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(self.argv, cwd=ROOT, env={**os.environ, **(env or {})},
                                     stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)

    @property
    def pid(self) -> int:
        """The child's process id."""
        return self.proc.pid

    def log(self) -> str:
        """Everything it has logged so far ("" once an anonymous log is closed)."""
        if not self._log.closed:
            fd = self._log.fileno()
            # pread leaves the file offset, which the child shares, where it is.
            return os.pread(fd, os.fstat(fd).st_size, 0).decode(errors="replace")
        if self.log_path is not None:
            try:
                return self.log_path.read_bytes().decode(errors="replace")
            except OSError:
                return ""
        return ""

    def log_tail(self, n: int = 4000) -> str:
        """The last ``n`` characters of its log."""
        return self.log()[-n:]

    def check_alive(self) -> None:
        """Raise ``RuntimeError`` (with the log's tail) if it has exited."""
        if self.proc.poll() is not None:
            raise RuntimeError(f"{self.name} exited with {self.proc.returncode}:\n"
                               f"{self.log_tail()}")

    def wait_ready(self, timeout_s: float = START_TIMEOUT_S) -> None:
        """Poll the readiness check every 0.1 s; stop it and raise if it never passes.

        Raises:
            RuntimeError: it exited, or was not ready within ``timeout_s`` seconds.
        """
        deadline = time.monotonic() + timeout_s
        try:
            while time.monotonic() < deadline:
                self.check_alive()
                try:
                    if self._ready():
                        return
                except (httpx.HTTPError, OSError):
                    pass
                time.sleep(0.1)
            raise RuntimeError(f"{self.name} ({self.argv}) not ready in {timeout_s} s:\n"
                               f"{self.log_tail()}")
        except BaseException:
            self.stop()
            raise

    def stop(self) -> None:
        """SIGTERM, then SIGKILL after ``STOP_TIMEOUT_S`` s; close the log. Idempotent."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(STOP_TIMEOUT_S)
        if not self._log.closed:
            self._log.close()


def start_redis(log_dir: Path) -> Child:
    """``redis-server`` on a free loopback port, data in ``log_dir/redis``, no persistence.

    Its ``url`` is ``redis://127.0.0.1:<port>/0``; returns once it answers PING.

    Raises:
        FileNotFoundError: no ``redis-server`` on ``PATH``.
        RuntimeError: it exited or did not answer within ``START_TIMEOUT_S`` s.
    """
    binary = shutil.which("redis-server")
    if binary is None:
        raise FileNotFoundError("redis-server not found on PATH "
                                "(install it, e.g. `apt-get install redis-server`)")
    port = free_port()
    data = log_dir / "redis"
    data.mkdir(exist_ok=True)
    child = Child("redis", [binary, "--port", str(port), "--bind", HOST, "--dir", str(data),
                            "--save", "", "--appendonly", "no", "--daemonize", "no",
                            "--protected-mode", "no"],
                  port, log_dir=log_dir, ready=redis_ready(port),
                  url=f"redis://{HOST}:{port}/0")
    child.wait_ready()
    return child


def start_python(name: str, args: Sequence[str], port: int, *, env: Env = None,
                 log_dir: Path | None = None, ready_path: str = "/healthz",
                 wait: bool = True) -> Child:
    """``python <args>`` (this interpreter, ``ROOT`` on ``PYTHONPATH``) serving HTTP on ``port``.

    Args:
        name: label for errors and the log file.
        args: the interpreter's arguments, e.g. ``["-m", "pgg.cli", "serve", ...]``.
        port: the port ``args`` make it listen on.
        env: extra environment variables.
        log_dir: see :class:`Child`.
        ready_path: the path that answers 200 once it is ready.
        wait: wait until ready; ``False`` returns at once, so that several can start
            side by side (then :meth:`Child.wait_ready` each).
    """
    child = Child(name, [sys.executable, *args], port,
                  env={"PYTHONPATH": str(ROOT), **(env or {})}, log_dir=log_dir,
                  ready=http_ready(f"http://{HOST}:{port}{ready_path}"))
    if wait:
        child.wait_ready()
    return child


def start_service(module: str, env: Env = None, *, name: str | None = None,
                  log_dir: Path | None = None, wait: bool = True, workers: int = 1) -> Child:
    """``uvicorn services.<module>.app:create_app --factory`` on a free loopback port.

    Uvicorn and the app (``PGG_LOG_LEVEL``, unless ``env`` sets it) log at warning
    level, without access logs. ``name`` defaults to ``module``; ready once
    ``/healthz`` answers 200 (unless ``wait=False``, see :func:`start_python`).
    ``workers`` > 1 runs that many uvicorn worker processes on the port (the child
    is their supervisor); only for stages without process-local state (a gateway
    with ``PGG_REDIS_URL``, the stage services).
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    port = free_port()
    more = ["--workers", str(workers)] if workers > 1 else []
    return start_python(name or module,
                        ["-m", "uvicorn", f"services.{module}.app:create_app", "--factory",
                         "--host", HOST, "--port", str(port), "--log-level", "warning",
                         "--no-access-log", *more],
                        port, env={"PGG_LOG_LEVEL": "warning", **(env or {})},
                        log_dir=log_dir, wait=wait)


def start_services(specs: ServiceSpecs, *, log_dir: Path | None = None) -> dict[str, Child]:
    """Start ``name -> (module, env)`` side by side and wait for all; all or none run."""
    children: dict[str, Child] = {}
    try:
        for name, (module, env) in specs.items():
            children[name] = start_service(module, env, name=name, log_dir=log_dir,
                                           wait=False)
        for child in children.values():
            child.wait_ready()
    except BaseException:
        for child in children.values():
            child.stop()
        raise
    return children
