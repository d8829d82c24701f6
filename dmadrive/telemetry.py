"""Live telemetry: a running trial's channels on a Foxglove WebSocket server, read-only.

The recorder hands the messages its writer process writes to :meth:`Telemetry.publish`
(see :class:`~dmadrive.recording.TrialRecorder`'s ``publishers``), from a thread of the
trial's process (the writer decimates them first, as below): the same topics, the
same JSON Schemas and bodies as ``trial.mcap`` (:mod:`dmadrive.channels`), decimated to
about ``rate_hz`` (100 Hz) per topic by device time; events are never decimated. Nothing
is encoded when no client is subscribed. The cycle itself never sees any of this.

The server is foxglove-sdk's (``foxglove.start_server``), bound to a loopback address
(127.0.0.1 by default; anything else is refused: reach it from another machine through
``ssh -L``), advertising no capability: clients cannot publish, call services or set
parameters, and no listener is installed, so nothing a client sends can reach the driver.
Foxglove and Lichtblick connect to ``ws://127.0.0.1:PORT`` (see docs/telemetry.md).

One server per process (:func:`shared`), started on first use and kept for the trials
that follow, so a viewer stays connected across a campaign.
"""

from __future__ import annotations

import atexit
import ipaddress
import logging
import threading
from typing import Any

from .channels import CHANNELS
from .errors import UserError

log = logging.getLogger(__name__)

__all__ = ["Telemetry", "live_publishers", "shared"]

#: topics published every message (rare and each one matters)
_NEVER_DECIMATED = frozenset({"/events"})


def _check_loopback(host: str) -> None:
    if host == "localhost":
        return
    try:
        if ipaddress.ip_address(host).is_loopback:
            return
    except ValueError:
        pass
    raise UserError(
        f"telemetry.host: must be a loopback address (127.0.0.1, ::1), got {host!r}; "
        "to watch from another machine forward the port: ssh -L PORT:127.0.0.1:PORT"
    )


class Telemetry:
    """A read-only Foxglove WebSocket server carrying the trial channels.

    :param port: TCP port; 0 picks a free one (see :attr:`port`).
    :param rate_hz: the most messages per second per topic (device time), Hz.
    """

    def __init__(
        self, host: str = "127.0.0.1", port: int = 8765, rate_hz: float = 100.0, name: str = "dmadrive"
    ) -> None:
        import foxglove

        _check_loopback(host)
        if not rate_hz > 0:
            raise UserError(f"telemetry.rate_hz: must be > 0, got {rate_hz}")
        self.host = host
        self._interval_ns = int(1e9 / rate_hz)
        self._context = foxglove.Context()
        self._channels: dict[str, Any] = {
            spec.topic: foxglove.Channel(
                spec.topic,
                message_encoding="json",
                context=self._context,
                schema=foxglove.Schema(name=spec.schema_name, encoding="jsonschema", data=spec.schema_bytes),
            )
            for spec in CHANNELS.values()
        }
        self._next_ns = dict.fromkeys(self._channels, 0)
        try:
            # capabilities=[] and no server_listener/services: read-only by construction
            self._server = foxglove.start_server(
                name=name, host=host, port=port, capabilities=[], context=self._context
            )
        except Exception as exc:
            raise UserError(f"telemetry: cannot listen on {host}:{port}: {exc}") from None

    @property
    def port(self) -> int:
        return int(self._server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def publish(self, topic: str, log_time_ns: int, publish_time_ns: int, data: bytes) -> None:
        """Send one message to the subscribed clients, unless it comes within the
        decimation interval of the last one sent on ``topic``."""
        channel = self._channels.get(topic)
        if channel is None or not channel.has_sinks():
            return
        if topic not in _NEVER_DECIMATED:
            if log_time_ns < self._next_ns[topic] and log_time_ns >= self._next_ns[topic] - 10 * self._interval_ns:
                return
            self._next_ns[topic] = log_time_ns + self._interval_ns
        channel.log(data, log_time=log_time_ns)

    def close(self) -> None:
        """Stop the server (clients are disconnected)."""
        try:
            self._server.stop()
        except Exception:  # already stopped
            pass


_shared: Telemetry | None = None
_shared_key: tuple[str, int, float] | None = None
_lock = threading.Lock()


def shared(host: str, port: int, rate_hz: float) -> Telemetry:
    """The process's telemetry server, started on first use (stopped at exit)."""
    global _shared, _shared_key
    with _lock:
        key = (host, port, rate_hz)
        if _shared is not None and _shared_key != key and port != 0:
            _shared.close()
            _shared = None
        if _shared is None:
            _shared = Telemetry(host, port, rate_hz)
            _shared_key = key
            atexit.register(_shared.close)
            log.info("live telemetry on %s", _shared.url)
        return _shared


def live_publishers(cfg: Any) -> list[Any]:
    """The recorder's publishers for a trial of ``cfg``: the shared server's
    :meth:`Telemetry.publish` when ``[telemetry] mode`` is ``on``, or ``auto`` and the
    trial runs in real time (hardware, or the simulated bench's real-time clock);
    none otherwise. A server that cannot start is a warning, never a failed trial."""
    t = getattr(cfg, "telemetry", None)
    if t is None or t.mode == "off":
        return []
    if t.mode == "auto" and not (cfg.backend.kind == "hardware" or cfg.sim.clock == "realtime"):
        return []
    try:
        return [shared(t.host, t.port, t.rate_hz).publish]
    except UserError as exc:
        if t.mode == "on":
            raise
        log.warning("live telemetry off: %s", exc)
        return []
    except ImportError:
        log.warning("live telemetry off: foxglove-sdk is not installed")
        return []
