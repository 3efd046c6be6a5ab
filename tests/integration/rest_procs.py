"""Real uvicorn services on free loopback ports, as separate processes (REST tests)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[2]
START_TIMEOUT_S = 60.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Proc:
    """A child process serving HTTP on ``url``; :meth:`stop` ends it by its pid.

    Its stdout and stderr go to a temporary log file (never a pipe that could fill
    up and block it); :meth:`log` reads it, and a failed start shows its tail.
    ``wait=False`` returns at once, so several services can start side by side
    (then :meth:`wait_ready` each).
    """

    def __init__(self, args: Sequence[str], port: int, env: Mapping[str, str] | None = None,
                 ready_path: str = "/healthz", *, wait: bool = True) -> None:
        self.args = list(args)
        self.port = port
        self.url = f"http://127.0.0.1:{port}"
        self.ready_path = ready_path
        full_env = {**os.environ, "PYTHONPATH": str(ROOT), **(env or {})}
        self._log = tempfile.TemporaryFile()  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen([sys.executable, *args], cwd=ROOT, env=full_env,
                                     stdout=self._log, stderr=subprocess.STDOUT)
        if wait:
            self.wait_ready()

    def log(self) -> str:
        self._log.flush()
        self._log.seek(0)
        return self._log.read().decode(errors="replace")

    def wait_ready(self, timeout_s: float = START_TIMEOUT_S) -> None:
        """Wait until ``ready_path`` answers 200; stop it and raise if it never does."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                out = self.log()
                self.stop()
                raise RuntimeError(f"{self.args} exited with {self.proc.returncode}:\n{out}")
            try:
                if httpx.get(self.url + self.ready_path, timeout=1.0).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        out = self.log()
        self.stop()
        raise RuntimeError(f"{self.args} did not answer {self.ready_path} in {timeout_s} s:\n"
                           f"{out[-3000:]}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        if not self._log.closed:
            self._log.close()


def uvicorn_service(module: str, env: Mapping[str, str] | None = None, *,
                    wait: bool = True) -> Proc:
    """``python -m uvicorn services.<module>.app:create_app --factory`` on a free port."""
    port = free_port()
    return Proc(["-m", "uvicorn", f"services.{module}.app:create_app", "--factory",
                 "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning"],
                port, env, wait=wait)


def start_services(specs: Mapping[str, tuple[str, Mapping[str, str] | None]]) -> dict[str, Proc]:
    """Start ``name -> (module, env)`` side by side and wait for all; all or none run."""
    procs: dict[str, Proc] = {}
    try:
        for name, (module, env) in specs.items():
            procs[name] = uvicorn_service(module, env, wait=False)
        for proc in procs.values():
            proc.wait_ready()
    except BaseException:
        for proc in procs.values():
            proc.stop()
        raise
    return procs
