"""A real ``mmteleop server`` in a subprocess on a free loopback port.

For the tests and benchmarks that need a server process of their own (crash and
resume, the hostile suite, the live benchmarks, the browser tests).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import ssl
import subprocess
import sys
import time
from pathlib import Path

import httpx


def free_port(host: str = "127.0.0.1") -> int:
    """A free TCP port on ``host`` (loopback by default)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class ServerProcess:
    """``python -m mmteleop.cli server SCENARIO --port P --log LOG`` until stopped."""

    def __init__(self, scenario: Path, log: Path, *extra: str, port: int | None = None,
                 env: dict[str, str] | None = None,
                 program: list[str] | None = None, host: str = "127.0.0.1",
                 verify: ssl.SSLContext | None = None) -> None:  # fmt: skip
        """``program``: the command that runs ``mmteleop`` (default: this interpreter's
        ``-m mmteleop.cli``); ``host``: its bind address; with ``--ssl-certfile`` in
        ``extra`` the URL is ``https://`` and ``verify`` is the trust to wait with."""
        self.host = host
        self.port = port or free_port(host)
        scheme = "https" if "--ssl-certfile" in extra else "http"
        self.url = f"{scheme}://{host}:{self.port}"
        self.verify: ssl.SSLContext | bool = verify if verify is not None else True
        self.log = log
        cmd = [
            *(program or [sys.executable, "-m", "mmteleop.cli"]),
            "server",
            str(scenario),
            "--host",
            host,
            "--port",
            str(self.port),
            "--log",
            str(log),
            *extra,
        ]
        self.stderr = log.with_suffix(".stderr")
        self._err = self.stderr.open("w")
        self.proc = subprocess.Popen(
            cmd,
            stdout=subprocess.DEVNULL,
            stderr=self._err,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
        )
        try:
            self._wait_up()
        except BaseException:
            self.proc.kill()  # a server that never came up leaves nothing running
            self.proc.wait(10)
            self._err.close()
            raise
        self.tokens = {k: v["token"] for k, v in json.loads(self.token_file.read_text()).items()}

    @property
    def token_file(self) -> Path:
        """The server's token file, beside its log."""
        return self.log.with_name(self.log.name + ".tokens.json")

    def _wait_up(self, timeout_s: float = 60.0) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {self.stderr.read_text()}")
            try:
                if httpx.get(self.url + "/health", timeout=1.0,
                             verify=self.verify).status_code == 200:  # fmt: skip
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"server not up after {timeout_s} s: {self.stderr.read_text()}")

    def headers(self, console: str) -> dict[str, str]:
        """The bearer header of ``console``'s token."""
        return {"Authorization": f"Bearer {self.tokens[console]}"}

    def kill9(self) -> None:
        """SIGKILL: no shutdown code runs."""
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)
        self._err.close()

    def stop(self) -> None:
        """SIGTERM (the server shuts down cleanly), then SIGKILL if it hangs."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._err.close()
