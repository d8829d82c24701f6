"""ServeProcess, the one way the tests and benchmarks start ``dmadrive sim serve``: a server
that writes a lot to stderr never blocks on it (nobody reads a pipe while it runs)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from sim_backend import serve_process
from sim_backend.serve_process import ServeProcess

# A stand-in server: 256 KiB on stderr (four times a pipe's 64 KiB) before its ready line,
# then it waits for SIGTERM as `sim serve` does and exits 0.
_CHATTY = (
    "import signal, sys, time\n"
    "signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))\n"
    "sys.stderr.write('warning: something\\n' * 13500); sys.stderr.flush()\n"
    "print('{\"can_port\": 1}', flush=True)\n"
    "while True: time.sleep(0.05)\n"
)


def test_a_server_that_logs_more_than_a_pipe_holds_still_starts_and_stops(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(serve_process, "serve_command", lambda **_: [sys.executable, "-c", _CHATTY])
    with ServeProcess(tmp_path / "serve.out", period_ms=1, ready_timeout_s=20) as server:
        assert server.can_port == 1
    assert server.proc.returncode == 0
    err = server.stderr()
    assert err.count("warning: something\n") == 13500


def test_a_server_that_fails_to_start_says_what_it_wrote(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    bad = "import sys; sys.stderr.write('error: no such mode\\n'); sys.exit(2)"
    monkeypatch.setattr(serve_process, "serve_command", lambda **_: [sys.executable, "-c", bad])
    with pytest.raises(RuntimeError, match="sim serve did not start: error: no such mode"):
        ServeProcess(tmp_path / "serve.out", period_ms=1, ready_timeout_s=20)
