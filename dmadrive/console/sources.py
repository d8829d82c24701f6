"""Where the console's messages come from: a recorded run, live telemetry, or a demo.

Every source only *receives*: :meth:`poll` returns the decoded messages ``(topic,
log_time_ns, body)`` that are due. The telemetry client sends nothing but its
``subscribe`` request (the server is read-only anyway: see :mod:`dmadrive.telemetry`).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

from ..errors import UserError

__all__ = ["DemoSource", "ReplaySource", "TelemetrySource", "free_port"]

Msg = tuple[str, int, dict[str, Any]]
#: the subprotocol of foxglove-sdk's server (the successor of foxglove.websocket.v1)
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")


class ReplaySource:
    """A recorded trial (``trial.mcap``, read without seeking) replayed at ``speed`` × real
    time from the first :meth:`poll`."""

    def __init__(self, run: Path, speed: float = 1.0) -> None:
        from ..mcap_log import read_mcap

        path = run / "trial.mcap"
        if not path.exists():
            raise UserError(f"{run}: no trial.mcap to replay")
        if not speed > 0:
            raise UserError(f"--speed: must be > 0, got {speed}")
        content = read_mcap(path)
        self.messages: list[Msg] = sorted(
            ((content.channels[m.channel_id].topic, m.log_time, json.loads(m.data)) for m in content.messages),
            key=lambda m: m[1],
        )
        self.run = run
        self.speed = speed
        self.complete = content.complete
        self._i = 0
        self._t0_wall: float | None = None
        self.description = f"replay of {run.name} ×{speed:g}"
        # A killed run's summary may be missing or half written: replay it all the same (not
        # through runs._read_json: the console imports nothing that could reach a bus).
        try:
            summary = json.loads((run / "summary.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            summary = {}
        self.summary: dict[str, Any] = summary if isinstance(summary, dict) else {}

    @property
    def done(self) -> bool:
        return self._i >= len(self.messages)

    def poll(self) -> list[Msg]:
        if not self.messages:
            return []
        now = time.monotonic()
        if self._t0_wall is None:
            self._t0_wall = now
        t_due = self.messages[0][1] + (now - self._t0_wall) * self.speed * 1e9
        start = self._i
        while self._i < len(self.messages) and self.messages[self._i][1] <= t_due:
            self._i += 1
        return self.messages[start : self._i]

    def close(self) -> None:
        pass


class TelemetrySource:
    """A client of a running experiment's telemetry (``ws://127.0.0.1:PORT``): subscribes
    to every channel, decodes what comes, never sends anything else."""

    def __init__(self, url: str, connect_timeout_s: float = 30.0) -> None:
        if not url.startswith(("ws://", "wss://")):
            raise UserError(f"--url: must start with ws:// or wss://, got {url!r}")
        self.url = url
        self.description = f"live {url}"
        self.status = "connecting"
        self._queue: deque[Msg] = deque(maxlen=100_000)
        self._stop = threading.Event()
        self._connect_timeout_s = connect_timeout_s
        self.sent: list[str] = []  # every op this client sent (the tests read it)
        self._thread = threading.Thread(target=self._run, name="console-telemetry", daemon=True)
        self._thread.start()

    done = False

    def poll(self) -> list[Msg]:
        out = []
        q = self._queue
        while q:
            out.append(q.popleft())
        return out

    def close(self) -> None:
        self._stop.set()

    def _run(self) -> None:
        from websockets.sync.client import connect

        deadline = time.monotonic() + self._connect_timeout_s
        while not self._stop.is_set():
            try:
                with connect(self.url, subprotocols=list(SUBPROTOCOLS), open_timeout=5) as ws:  # type: ignore[arg-type]
                    self.status = "connected"
                    self._session(ws)
            except Exception as exc:
                if self.status == "connected":
                    self.status = f"disconnected: {exc}"
                elif time.monotonic() > deadline:
                    self.status = f"cannot connect: {exc}"
                    return
                time.sleep(0.5)

    def _session(self, ws: Any) -> None:
        topics: dict[int, str] = {}
        while not self._stop.is_set():
            try:
                msg = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            if isinstance(msg, str):
                data = json.loads(msg)
                if data.get("op") == "advertise":
                    new = {int(c["id"]): str(c["topic"]) for c in data.get("channels", [])}
                    topics.update(new)
                    # subscription id = channel id: the one kind of message this client sends
                    ws.send(
                        json.dumps({"op": "subscribe", "subscriptions": [{"id": cid, "channelId": cid} for cid in new]})
                    )
                    self.sent.append("subscribe")
            elif msg and msg[0] == 0x01 and len(msg) >= 13:  # message data
                sub_id, t_ns = struct.unpack_from("<IQ", msg, 1)
                topic = topics.get(sub_id)
                if topic is not None:
                    try:
                        self._queue.append((topic, t_ns, json.loads(msg[13:])))
                    except ValueError:
                        pass


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class DemoSource(TelemetrySource):
    """A real-time simulated campaign started in a child process (``dmadrive run all
    --clock realtime``, telemetry on a free loopback port), watched live. Closing the
    console interrupts it (SIGINT: its safe stop) and waits for it."""

    def __init__(self, out_dir: Path) -> None:
        port = free_port()
        self._cfg = tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False)  # noqa: SIM115 (written, closed, then read by the child)
        self._cfg.write(f'[sim]\nclock = "realtime"\n\n[telemetry]\nmode = "on"\nport = {port}\n')
        self._cfg.close()
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "dmadrive",
                "run",
                "all",
                "--config",
                self._cfg.name,
                "--out",
                str(out_dir),
                "--no-plots",
                "--json",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        super().__init__(f"ws://127.0.0.1:{port}")
        self.description = f"demo: real-time simulated campaign (pid {self.proc.pid}) on {self.url}"

    def close(self) -> None:
        super().close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        try:
            os.unlink(self._cfg.name)
        except OSError:
            pass
