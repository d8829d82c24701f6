"""Starts the recorder's writer processes: a small fork server of our own. POSIX.

Each trial's writer (:mod:`dmadrive.recording_writer`) is a process of its own. Started
fresh (``spawn``, or ``python -c``), each would import its modules again (about half a
second of CPU: ``mcap``, ``numpy``); :mod:`multiprocessing`'s ``forkserver`` avoids that,
but imports the trial's main script again in every child (so a lab script without an
``if __name__ == "__main__"`` guard would run itself there, and ``dmadrive``'s own entry
point imports the whole CLI). So: one helper process per trial process, started with
``python -c`` once (on the first recorder, from the recorder's thread, so a trial never
waits for it), imports the writer's modules and then, for each request, forks a writer
(a few ms): a plain fork of a process that has no thread. The request carries the
writer's two pipe ends (``SCM_RIGHTS``) and its arguments.

The helper is deaf to SIGINT, SIGTERM and SIGHUP and in a session of its own; it ends
when the trial's process closes its socket (exits, or is killed), and its writers do not
end with it: each ends when its own input does (see :mod:`dmadrive.recording_writer`).
Its children are reaped by the kernel (SIGCHLD ignored), so it leaves no zombies.
"""

from __future__ import annotations

import os
import pickle
import signal
import socket
import struct
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

__all__ = ["serve", "start_writer"]

_PID = struct.Struct("!i")
#: what the helper imports before it forks its first writer
_PRELOAD = ("dmadrive.recording_writer", "dmadrive.events")
#: the longest a request waits for the helper's answer (its first one: its start-up), s
_REPLY_TIMEOUT_S = 60.0

_lock = threading.Lock()
_helper: subprocess.Popen[bytes] | None = None
_sock: socket.socket | None = None


def _launch() -> None:
    """Start this process's helper (replacing one that has ended)."""
    global _helper, _sock
    if _sock is not None:
        _sock.close()
    ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    root = str(Path(__file__).resolve().parents[1])  # the same dmadrive as this process's
    code = (
        f"import sys; sys.path.insert(0, {root!r}); "
        f"from dmadrive.recording_spawner import serve; serve({theirs.fileno()})"
    )
    try:
        _helper = subprocess.Popen(
            [sys.executable, "-c", code],
            pass_fds=(theirs.fileno(),),
            stdin=subprocess.DEVNULL,
            start_new_session=True,  # a Ctrl-C to the trial's process group does not reach it
        )
    finally:
        theirs.close()
    ours.settimeout(_REPLY_TIMEOUT_S)  # a helper that never answers is replaced, never waited for forever
    _sock = ours


def start_writer(data_fd: int, back_fd: int, config: dict[str, Any]) -> int:
    """Fork a writer process with ``data_fd`` (its input) and ``back_fd`` (its reports) and
    ``config`` (:func:`dmadrive.recording_writer.main`'s); returns its pid. Blocks until the
    helper has forked it (on the first call, until the helper runs: call it off the trial's
    path). The caller still owns (and closes) its copies of both descriptors."""
    with _lock:
        for attempt in (1, 2):
            if _helper is None or _helper.poll() is not None or _sock is None:
                _launch()
            assert _sock is not None
            try:
                socket.send_fds(_sock, [pickle.dumps(config)], [data_fd, back_fd])
                reply = _sock.recv(_PID.size)
            except OSError:
                reply = b""
            if len(reply) == _PID.size:
                pid: int = _PID.unpack(reply)[0]
                if pid < 0:
                    raise RuntimeError("the recording writers' helper process could not fork a writer")
                return pid
            if attempt == 2:
                code = None if _helper is None else _helper.poll()
                raise RuntimeError(f"the recording writers' helper process ended (exit code {code})")
    raise AssertionError("unreachable")


# ---------------------------------------------------------------- the helper process


def serve(fd: int) -> None:
    """The helper's loop (``fd``: its end of the socket pair): fork one writer per request
    until the socket ends."""
    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is not None:
            signal.signal(sig, signal.SIG_IGN)
    signal.signal(signal.SIGCHLD, signal.SIG_IGN)  # the kernel reaps the writers
    import importlib

    for module in _PRELOAD:
        importlib.import_module(module)
    from multiprocessing.connection import Connection

    from .recording_writer import main

    sock = socket.socket(fileno=fd)
    while True:
        try:
            msg, fds, _, _ = socket.recv_fds(sock, 1 << 16, 2)
        except OSError:
            break
        if not msg:  # the trial's process closed its end: it has ended
            break
        try:
            config = pickle.loads(msg)
            pid = os.fork()
        except Exception:
            for f in fds:
                os.close(f)
            sock.sendall(_PID.pack(-1))
            continue
        if pid == 0:  # the writer
            code = 1
            try:
                sock.close()
                signal.signal(signal.SIGCHLD, signal.SIG_DFL)
                main(Connection(fds[0], writable=False), Connection(fds[1], readable=False), config)
                code = 0
            finally:
                os._exit(code)
        for f in fds:
            os.close(f)
        try:
            sock.sendall(_PID.pack(pid))
        except OSError:
            break
