"""The recorded and published channels of a trial: topics, JSON Schemas, message bodies.

One definition serves the MCAP recording (``trial.mcap``), the live telemetry and the
readers (:func:`dmadrive.load_run`), so a Foxglove layout made on a recording works live.

Messages are JSON objects (``message_encoding = "json"``, ``schema encoding =
"jsonschema"``). A value that was not measured (NaN, infinity) is ``null``: JSON has no
NaN and Foxglove's parser refuses it. Times inside messages are seconds; the MCAP record
carries ``log_time`` = the device's time of the sample (the bench clock: the cycle's SYNC
instant for the controllers, the PRMS's own timestamp for the force) and ``publish_time``
= the host's wall clock (ns since the epoch) when the host handed the sample on.

Signs and units follow the driver: torques in N·m (positive accelerates the motor in its
positive direction), positions in rad (unwrapped), speeds in rad/s, currents in A, force
in N (compression of the PRMS spring is positive).

Events use Foxglove's well-known ``foxglove.Log`` schema, so Foxglove's Log panel shows
them; nothing else has a well-known schema that fits (there is none for CAN frames or
for a scalar force), so the other channels have their own, flat, plottable schemas.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

__all__ = [
    "CHANNELS",
    "LOG_LEVEL",
    "ChannelSpec",
    "encode",
    "finite",
]

_NUM: dict[str, Any] = {"type": ["number", "null"]}
_INT: dict[str, Any] = {"type": "integer"}
_BOOL: dict[str, Any] = {"type": "boolean"}
_STR: dict[str, Any] = {"type": "string"}


def _schema(title: str, description: str, properties: dict[str, dict[str, Any]]) -> dict[str, Any]:
    return {"title": title, "description": description, "type": "object", "properties": properties}


@dataclass(frozen=True)
class ChannelSpec:
    """One channel: its topic, schema name and JSON Schema."""

    topic: str
    schema_name: str
    schema: dict[str, Any]

    @property
    def schema_bytes(self) -> bytes:
        return json.dumps(self.schema, separators=(",", ":"), sort_keys=True).encode()


def _feedback(role: str) -> ChannelSpec:
    return ChannelSpec(
        f"/{role}/feedback",
        "dmadrive.MotorFeedback",
        _schema(
            "dmadrive.MotorFeedback",
            f"The {role} controller's FEEDBACK of one cycle (sampled at the cycle's SYNC).",
            {
                "cycle": _INT,
                "position_rad": _NUM,
                "velocity_rad_s": _NUM,
                "current_a": _NUM,
                "status": _INT,
                "received_s": _NUM,
            },
        ),
    )


#: Foxglove's well-known log message (levels: 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL)
_FOXGLOVE_LOG = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": _INT, "nsec": _INT}},
        "level": {"type": "integer", "enum": [0, 1, 2, 3, 4, 5]},
        "message": _STR,
        "name": _STR,
        "file": _STR,
        "line": {"type": "integer", "minimum": 0},
    },
}

#: ``foxglove.Log`` levels by name
LOG_LEVEL = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}

CHANNELS: dict[str, ChannelSpec] = {
    c.topic: c
    for c in (
        _feedback("sun"),
        _feedback("ring"),
        ChannelSpec(
            "/command",
            "dmadrive.Command",
            _schema(
                "dmadrive.Command",
                "The COMMAND as sent: both torques after the host's limits, answering `cycle`.",
                {"cycle": _INT, "tau_sun_nm": _NUM, "tau_ring_nm": _NUM, "sent": _BOOL},
            ),
        ),
        ChannelSpec(
            "/observer",
            "dmadrive.ObserverEstimate",
            _schema(
                "dmadrive.ObserverEstimate",
                "The collision observer's estimate of the external force at the tip (N), and the "
                "controller's state and output of the same cycle: the torques it chose for the next "
                "COMMAND (before the host's limits) and the link angle and speed it used.",
                {
                    "cycle": _INT,
                    "estimate_n": _NUM,
                    "tau_sun_nm": _NUM,
                    "tau_ring_nm": _NUM,
                    "link_angle_rad": _NUM,
                    "link_speed_rad_s": _NUM,
                },
            ),
        ),
        ChannelSpec(
            "/prms/force",
            "dmadrive.Force",
            _schema(
                "dmadrive.Force",
                "One PRMS sample: the spring force (compression positive), N.",
                {"force_n": _NUM, "seq": _INT, "device_t_s": _NUM, "host_t_s": _NUM},
            ),
        ),
        ChannelSpec(
            "/cycle/timing",
            "dmadrive.CycleTiming",
            _schema(
                "dmadrive.CycleTiming",
                "When one cycle's frames came and went, s on the link clock (null: did not happen).",
                {
                    "cycle": _INT,
                    "sync_s": _NUM,
                    "feedback_s": _NUM,
                    "command_s": _NUM,
                    "latency_s": _NUM,
                    "deadline_s": _NUM,
                    "returned_s": _NUM,
                    "events": _INT,
                },
            ),
        ),
        ChannelSpec(
            "/can/rx",
            "dmadrive.CanFrame",
            _schema(
                "dmadrive.CanFrame",
                "A raw CAN frame the host received (error frames included), as on the wire.",
                {
                    "id": _INT,
                    "extended": _BOOL,
                    "error": _BOOL,
                    "remote": _BOOL,
                    "fd": _BOOL,
                    "dlc": _INT,
                    "data": {"type": "string", "description": "payload, hex"},
                },
            ),
        ),
        ChannelSpec(
            "/can/tx",
            "dmadrive.CanFrame",
            _schema(
                "dmadrive.CanFrame",
                "A raw CAN frame the host sent, as python-can accepted it.",
                {
                    "id": _INT,
                    "extended": _BOOL,
                    "error": _BOOL,
                    "remote": _BOOL,
                    "fd": _BOOL,
                    "dlc": _INT,
                    "data": {"type": "string", "description": "payload, hex"},
                },
            ),
        ),
        ChannelSpec("/events", "foxglove.Log", _FOXGLOVE_LOG),
    )
}


def finite(x: float) -> float | None:
    """``x``, or ``None`` where JSON cannot carry it (NaN, infinity)."""
    return x if x == x and x not in (math.inf, -math.inf) else None


def encode(body: dict[str, Any]) -> bytes:
    """A message body as compact JSON bytes (NaN/inf must already be ``None``)."""
    return json.dumps(body, separators=(",", ":"), allow_nan=False).encode()
