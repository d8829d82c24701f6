"""``dmadrive sim serve`` in a process of its own, as a lab (or a test, or a benchmark) runs it.

One place that knows how to start the server on free ports, read its ready line and stop
it: the tests of the served path and ``scripts/benchmarks/sim_serve_latency.py`` use it.
The server's stdout and stderr go to files (never a pipe nobody reads): stdout's first
line says where it listens (JSON, with ``--json``), and after each host a
``{"session": N, "latency": {...}}`` line follows (``sim_backend/serve_latency.py``),
which :meth:`ServeProcess.sessions` reads back.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

__all__ = ["ServeProcess", "serve_command"]


def serve_command(
    *, period_ms: float | None, mode: str | None = None, config: Path | None = None, clock: str | None = None
) -> list[str]:
    """The command line of a server on free ports (``0``) that reports in JSON (``None``:
    the server's default for that option)."""
    cmd = [sys.executable, "-m", "dmadrive", "sim", "serve", "--can-port", "0", "--prms-port", "0", "--json"]
    if mode is not None:
        cmd += ["--mode", mode]
    if period_ms is not None:
        cmd += ["--period-ms", f"{period_ms:g}"]
    if config is not None:
        cmd += ["--config", str(config)]
    if clock is not None:
        cmd += ["--clock", clock]
    return cmd


class ServeProcess:
    """A started ``dmadrive sim serve``; use ``with``. ``info`` is its ready line
    (``can_port``, ``prms_url``, ``scheduling``, ...).

    :param out_path: where the server's stdout goes (its ready and session lines); its
        stderr goes beside it (``<name>.stderr``).
    :param period_ms, mode, config, clock: the server's options (None: its default).
    :param ready_timeout_s: how long it may take to be ready (it imports the package).
    """

    def __init__(
        self,
        out_path: Path,
        *,
        period_ms: float | None = None,
        mode: str | None = None,
        config: Path | None = None,
        clock: str | None = None,
        ready_timeout_s: float = 60.0,
    ) -> None:
        self.out_path = out_path
        # stderr to a file beside stdout, not a pipe: nobody reads a pipe while the server
        # runs, and a server that logs more than a pipe holds (64 KiB) would block in its
        # next write, its bench thread with it.
        self.err_path = out_path.with_name(out_path.name + ".stderr")
        with open(out_path, "w") as out, open(self.err_path, "w") as err:
            self.proc = subprocess.Popen(
                serve_command(period_ms=period_ms, mode=mode, config=config, clock=clock),
                stdout=out,
                stderr=err,
                text=True,
            )
        deadline = time.monotonic() + ready_timeout_s
        while not out_path.read_text().endswith("\n"):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.proc.kill()
                self.proc.wait()
                raise RuntimeError(f"sim serve did not start: {self.stderr().strip() or 'no output'}")
            time.sleep(0.05)
        self.info: dict[str, Any] = json.loads(out_path.read_text().splitlines()[0])

    @property
    def can_port(self) -> int:
        return int(self.info["can_port"])

    def sessions(self) -> list[dict[str, Any]]:
        """The server's latency summary of each finished session so far."""
        lines = self.out_path.read_text().splitlines()
        return [json.loads(x)["latency"] for x in lines if '"session"' in x]

    def stop(self, timeout_s: float = 15.0) -> int:
        """SIGTERM, as a lab stops it; its exit code (0: a clean shutdown). Killed if it does
        not end within ``timeout_s``, and then the error says so."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
                raise RuntimeError(f"sim serve did not stop within {timeout_s} s of SIGTERM") from None
        return self.proc.returncode

    def stderr(self) -> str:
        """What the server has written to stderr so far (all of it once it has ended)."""
        try:
            return self.err_path.read_text(errors="replace")
        except FileNotFoundError:
            return ""

    def __enter__(self) -> ServeProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
