"""Before a trial on a socketcand bus: is the far end a ``dmadrive sim serve`` simulating
another bench than the one this host will drive?

A served bench is one mode, one period and one start angle. A host that assumes another
plans its approach (trajectory, cut-off cycle, soft limits) for a bench that is not
there, and its figures are wrong without any error on the wire. So before the trial the
host opens a short connection of its own and sends the socketcand extension
``< dmadrive_bench mode=... period_ms=... start_angle_rad=... >``
(see ``sim_backend/socketcand.py``). ``sim serve`` answers ``< ok >`` or
``< error dmadrive_bench: <reason> >``; a real socketcand daemon (a real bench behind a
gateway) does not know the verb and answers otherwise or not at all, which means "not a
simulated bench": nothing to check.

This is plain TCP text, no CAN frame and no DBC change; a stock socketcand client never
sends it.
"""

from __future__ import annotations

import socket

from .config import Config
from .errors import UserError

BENCH_QUERY_VERB = "dmadrive_bench"
_REFUSAL = f"< error {BENCH_QUERY_VERB}: "


def bench_query(cfg: Config) -> bytes:
    """The query for the bench ``cfg`` describes (its experiment's mode and period)."""
    e, b = cfg.experiment, cfg.bench
    return (
        f"< {BENCH_QUERY_VERB} mode={e.mode.value} period_ms={e.period_ms!r} start_angle_rad={b.start_angle_rad!r} >"
    ).encode("ascii")


def _read_message(sock: socket.socket, buffer: bytearray) -> str | None:
    """The next ``< ... >`` message, or None if the peer closed first."""
    while b">" not in buffer:
        chunk = sock.recv(256)
        if not chunk:
            return None
        buffer += chunk
    end = buffer.index(b">") + 1
    text = bytes(buffer[:end]).decode("ascii", "replace").strip()
    del buffer[:end]
    return text


def check_served_bench(cfg: Config, timeout_s: float = 2.0) -> None:
    """Raise :class:`UserError` with the server's reason if ``[can]`` is a socketcand bus
    served by ``dmadrive sim serve`` that simulates another bench than ``cfg``'s.

    Returns quietly for any other interface, and for a socketcand server that does not
    answer the query (not a simulated bench). A server that cannot be reached at all is
    left to the backend, which reports it when it opens the bus."""
    c = cfg.can
    if c.interface != "socketcand":
        return
    host = str(c.options.get("host", "127.0.0.1"))
    port = int(c.options.get("port", 29536))
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as sock:
            buffer = bytearray()
            if _read_message(sock, buffer) != "< hi >":
                return
            sock.sendall(bench_query(cfg))
            reply = _read_message(sock, buffer)
    except OSError:
        return
    if reply is not None and reply.startswith(_REFUSAL):
        reason = reply[len(_REFUSAL) :].rstrip(">").strip()
        raise UserError(f"can: the simulated bench at {host}:{port} refuses this trial: {reason}", field="can")
