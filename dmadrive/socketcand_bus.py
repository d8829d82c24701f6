"""python-can's socketcand client, read from the event loop instead of a reader thread.

python-can's ``SocketCanDaemonBus`` (``interface = "socketcand"``) has no ``fileno()``, so
a :class:`can.Notifier` reads it in a thread of its own and hands each frame to the loop
with ``call_soon_threadsafe``. At 1 kHz that hop is the largest cost of the path: the
reader thread and the loop's thread take turns at the GIL for every frame, and a COMMAND
that leaves 1 ms after its SYNC is stale for the firmware. Measured against ``dmadrive sim
serve`` (``scripts/benchmarks/sim_serve_latency.py``), the reader thread path is several
times the floor at p99; read from the loop it is close to the floor.

:class:`SocketcandBus` is that same client, every byte of the protocol python-can's own
code (handshake, parsing, ``send``), with two additions for :class:`~dmadrive.canbus.CanLink`:

* :meth:`fileno`: the descriptor of its TCP socket, so that the loop watches it
  (``loop.add_reader``) and reads in its own thread. python-can keeps the socket in a
  private, name-mangled attribute and offers no accessor; this reads that attribute
  (and nothing else of python-can's internals). Should a python-can release rename it,
  :meth:`fileno` raises ``NotImplementedError`` and the link falls back to the reader
  thread, as for any bus without a descriptor.
* ``drains_on_readable = True``: one ``recv(1024)`` of python-can's brings every frame in
  that read (a SYNC and both FEEDBACKs), keeps them in a deque and returns the first; the
  socket is then no longer readable, so a reader that takes one frame per readiness would
  leave the FEEDBACKs until the next cycle. The link reads until ``recv(0)`` is empty.

:meth:`peer_closed` tells an orderly close by the server from a partial message (python-
can's ``recv`` returns None for both, and its socket stays readable at end of file).
"""

from __future__ import annotations

import socket
from typing import Any

from can.interfaces.socketcand import SocketCanDaemonBus

__all__ = ["SocketcandBus"]

# python-can's attribute for the TCP socket (``self.__socket`` in SocketCanDaemonBus)
_SOCKET_ATTR = "_SocketCanDaemonBus__socket"


class SocketcandBus(SocketCanDaemonBus):
    """python-can's socketcand client with :meth:`fileno` (see the module docstring).

    Takes exactly python-can's arguments (``channel``, ``host``, ``port``, ``tcp_tune``,
    ``can_filters``, ...)."""

    #: read until empty on each readiness of :meth:`fileno` (see the module docstring)
    drains_on_readable = True

    def __init__(self, channel: str, host: str, port: int, tcp_tune: bool = True, **kwargs: Any) -> None:
        super().__init__(channel=channel, host=host, port=port, tcp_tune=tcp_tune, **kwargs)

    def _socket(self) -> socket.socket:
        sock = getattr(self, _SOCKET_ATTR, None)
        if not isinstance(sock, socket.socket):
            raise NotImplementedError("this python-can's socketcand client keeps no socket where expected")
        return sock

    def fileno(self) -> int:
        """The TCP socket's descriptor, to watch for readability (never read it directly:
        python-can's ``recv`` must see every byte)."""
        return self._socket().fileno()

    def peer_closed(self) -> bool:
        """Whether the server closed the connection (end of file waiting on the socket),
        without consuming anything. False while bytes or nothing are waiting."""
        try:
            sock = self._socket()
            return sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b""
        except (BlockingIOError, InterruptedError):
            return False
        except (NotImplementedError, OSError):
            return True  # closed locally, or reset: nothing more will come either
