"""SYNC -> COMMAND latency at a served bench (``dmadrive sim serve``), per host shape.

Starts ``dmadrive sim serve --period-ms P`` in its own process and connects one echo host
after another with python-can's stock socketcand client; each answers every SYNC with a
COMMAND carrying its counter (no control law: this is the transport's floor). The server
measures each session (``sim_backend/serve_latency.py``) and prints it when the host
leaves; this script collects those lines. Host shapes, each for ``--duration`` s:

- ``thread``: a plain thread doing ``bus.recv()`` and ``bus.send()`` (the floor);
- ``thread-nagle``: the same with ``tcp_tune=False`` (python-can's default, Nagle on);
- ``loop-thread``: a :class:`~dmadrive.canbus.CanLink` over the stock bus (python-can's
  Notifier thread hands each frame to an asyncio loop), the COMMAND sent from the loop;
- ``loop-fd``: the driver's path (``[can] interface = "socketcand"`` as the hardware backend
  opens it, :mod:`dmadrive.socketcand_bus`): the loop reads the socket itself;
- ``loop-fd+busy``: as ``loop-fd`` with a second thread in the host burning CPU in Python
  (a recorder or a plot in the same interpreter), at the default GIL switch interval;
- ``loop-fd+busy-si``: as ``loop-fd+busy`` with ``sys.setswitchinterval(--switch-ms)``.

Every host asks for SCHED_FIFO as ``dmadrive run`` does (``--no-fifo``: the normal
scheduler). Medians over ``--repeats`` sessions of each shape, interleaved; ratios against
``thread`` in the same run. No pass/fail.

    python scripts/benchmarks/sim_serve_latency.py [--period-ms 1] [--duration 3] [--repeats 3]
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import can

from dmadrive import protocol
from dmadrive.backend import open_bus as open_config_bus
from dmadrive.canbus import CanLink
from dmadrive.config import CanConfig
from dmadrive.rt import fifo_scheduling
from sim_backend.serve_process import ServeProcess

logging.getLogger("can.interfaces.socketcand").setLevel(logging.ERROR)

SYNC_ID = protocol.frame_id(protocol.FunctionCode.SYNC)


def command_for(sync: can.Message) -> can.Message | None:
    try:
        msg = protocol.decode(sync)
    except protocol.DecodeError:
        return None
    return protocol.encode(protocol.Command(msg.cycle, 0.0, 0.0)) if isinstance(msg, protocol.Sync) else None


def open_bus(port: int, tcp_tune: bool) -> can.BusABC:
    return can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="can0", tcp_tune=tcp_tune)


def thread_host(port: int, duration_s: float, tcp_tune: bool) -> None:
    bus = open_bus(port, tcp_tune)
    try:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            m = bus.recv(0.05)
            if m is not None and m.arbitration_id == SYNC_ID:
                reply = command_for(m)
                if reply is not None:
                    bus.send(reply)
    finally:
        bus.shutdown()


def burn(stop: threading.Event) -> None:
    x = 0
    while not stop.is_set():
        for i in range(1000):
            x += i * i


async def _loop_host(port: int, duration_s: float, fd: bool) -> None:
    if fd:
        options = {"host": "127.0.0.1", "port": port}
        bus = open_config_bus(CanConfig(interface="socketcand", channel="can0", options=options))
    else:
        bus = open_bus(port, True)
    link = CanLink(bus, own_bus=True)
    try:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            m = await link.recv(0.05)
            if m is not None and m.arbitration_id == SYNC_ID:
                reply = command_for(m)
                if reply is not None:
                    link.send(reply)
    finally:
        link.close()


def loop_host(port: int, duration_s: float, fd: bool, busy: bool, switch_s: float | None) -> None:
    stop = threading.Event()
    burner = threading.Thread(target=burn, args=(stop,), daemon=True) if busy else None
    before = sys.getswitchinterval()
    if switch_s is not None:
        sys.setswitchinterval(switch_s)
    if burner:
        burner.start()
    try:
        asyncio.run(_loop_host(port, duration_s, fd))
    finally:
        stop.set()
        if burner:
            burner.join()
        sys.setswitchinterval(before)


class Server:
    """``dmadrive sim serve`` in its own process (sim_backend/serve_process.py)."""

    def __init__(self, period_ms: float) -> None:
        self._dir = tempfile.TemporaryDirectory()
        self._proc = ServeProcess(Path(self._dir.name) / "serve.out", period_ms=period_ms)
        self.port = self._proc.can_port
        self.scheduling = str(self._proc.info.get("scheduling"))
        self._taken = 0  # sessions returned so far

    def next_session(self, timeout_s: float = 30.0) -> dict[str, Any]:
        """The latency summary of the next session not yet returned (waits for it to end)."""
        deadline = time.monotonic() + timeout_s
        while len(found := self._proc.sessions()) <= self._taken:
            if self._proc.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("sim serve ended, or reported no session")
            time.sleep(0.02)
        self._taken += 1
        return dict(found[self._taken - 1])

    def stop(self) -> None:
        self._proc.stop()
        self._dir.cleanup()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--period-ms", type=float, default=1.0)
    ap.add_argument("--duration", type=float, default=3.0, help="seconds per session")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--switch-ms", type=float, default=0.5, help="GIL switch interval for loop+busy-si, ms")
    ap.add_argument("--only", default="", help="comma-separated shapes")
    ap.add_argument("--no-fifo", action="store_true", help="hosts on the normal scheduler")
    a = ap.parse_args()
    shapes = {
        "thread": lambda port: thread_host(port, a.duration, True),
        "thread-nagle": lambda port: thread_host(port, a.duration, False),
        "loop-thread": lambda port: loop_host(port, a.duration, False, False, None),
        "loop-fd": lambda port: loop_host(port, a.duration, True, False, None),
        "loop-fd+busy": lambda port: loop_host(port, a.duration, True, True, None),
        "loop-fd+busy-si": lambda port: loop_host(port, a.duration, True, True, a.switch_ms / 1e3),
    }
    if a.only:
        shapes = {k: v for k, v in shapes.items() if k in a.only.split(",")}
    server = Server(a.period_ms)
    results: dict[str, list[dict[str, Any]]] = {k: [] for k in shapes}
    try:
        with fifo_scheduling(enabled=not a.no_fifo) as status:
            print(
                f"sim serve at T = {a.period_ms:g} ms (server: {server.scheduling}; hosts: {status.message}); "
                f"{a.duration:g} s per session, {a.repeats} sessions per shape, interleaved"
            )
            for _ in range(a.repeats):
                for name, run in shapes.items():
                    run(server.port)
                    results[name].append(server.next_session())
    finally:
        server.stop()

    def med(rows: list[dict[str, Any]], key: str) -> float:
        vals = [r[key] for r in rows if r[key] is not None]
        return statistics.median(vals) if vals else float("nan")

    base = med(results.get("thread", []), "p99_ms") if "thread" in results else float("nan")
    print(
        f"{'shape':<16} {'cycles':>7} {'late %':>7} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} "
        f"{'sock p50':>8} {'sock p99':>8}  p99 / thread"
    )
    for name, rows in results.items():
        late = 100 * sum(r["late"] + r["unanswered"] for r in rows) / max(1, sum(r["cycles"] for r in rows))
        p99 = med(rows, "p99_ms")
        print(
            f"{name:<16} {sum(r['cycles'] for r in rows):>7} {late:>7.2f} {med(rows, 'p50_ms'):>7.3f} "
            f"{p99:>7.3f} {med(rows, 'max_ms'):>7.3f} {med(rows, 'socket_p50_ms'):>8.3f} "
            f"{med(rows, 'socket_p99_ms'):>8.3f}  {p99 / base:.2f}"
        )
    print("SYNC -> COMMAND at the bench, all sessions of a shape, per 0.1 ms bin (bin start ms: count):")
    for name, rows in results.items():
        hist = [sum(col) for col in zip(*(r["histogram_0_1ms"] for r in rows), strict=True)]
        print(f"  {name:<16} " + " ".join(f"{i / 10:.1f}:{n}" for i, n in enumerate(hist) if n))


if __name__ == "__main__":
    main()
