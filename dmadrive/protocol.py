"""The dmadrive CAN protocol, sans-IO: typed messages in, ``can.Message`` out, and back.

Every scaling, range, unit, bit position and identifier comes from
``firmware_proto/dmadrive.dbc``, read with cantools once at import. At import the fields
are also compiled into shift/mask/scale tuples (the generic codec, every message), and the
per-cycle frames (SYNC, COMMAND, FEEDBACK) once more into precompiled ``struct`` layouts
and constants (the fast path, :data:`FAST_PATH`; about 1 µs per frame), so that
:func:`encode` and :func:`decode` cost a fraction of what cantools needs. The tests check
the codec against cantools bit for bit, and the fast path against the generic codec.

Identifiers: ``(function code << 4) | node_id``; SYNC (0x010) and COMMAND (0x020) are
broadcast, every other frame carries the controller's node id (1..15) in its low 4 bits
(node id 0 in a STATE_REQUEST addresses every controller). See firmware_proto/PROTOCOL.md
for the state machine, the cycle and the watchdog.

Units: torques in N·m at the motor shaft, positions in rad, velocities in rad/s, currents
in A; positive is the motor's positive direction. The cycle counter wraps at
:data:`CYCLE_MODULUS`; the FEEDBACK position wraps at :data:`POSITION_PERIOD_RAD`
(undo it with :class:`PositionUnwrapper`).
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import Final, TypeVar

import can
import cantools

import firmware_proto

from .errors import UserError

__all__ = [
    "BROADCAST_NODE_ID",
    "CYCLE_MODULUS",
    "FAST_PATH",
    "MAX_NODE_ID",
    "POSITION_PERIOD_RAD",
    "PROTOCOL_VERSION",
    "Arm",
    "ArmReply",
    "Command",
    "ControllerState",
    "DecodeError",
    "Decoder",
    "EncodeError",
    "Fault",
    "Feedback",
    "FeedbackStatus",
    "FunctionCode",
    "Heartbeat",
    "Message",
    "OutOfRange",
    "Param",
    "ParamGet",
    "ParamReply",
    "ParamSet",
    "PositionUnwrapper",
    "StateRequest",
    "StateRequestKind",
    "Sync",
    "UnknownId",
    "check_range",
    "cycle_delta",
    "data_frame_bits",
    "database",
    "decode",
    "encode",
    "frame_bits",
    "frame_id",
    "param_range",
    "signal_range",
    "wrap_position_rad",
]


# --------------------------------------------------------------------------- errors


class EncodeError(UserError):
    """A message that cannot be put on the bus (bad node id, not a whole number, ...)."""


class OutOfRange(EncodeError):
    """A signal value outside the range the DBC gives it; the message names both."""

    def __init__(self, signal: str, value: object, minimum: float, maximum: float, unit: str) -> None:
        self.signal = signal
        self.value = value
        self.minimum = minimum
        self.maximum = maximum
        self.unit = unit
        unit_text = f" {unit}" if unit else ""
        super().__init__(f"{signal}: must be in [{minimum:g}, {maximum:g}]{unit_text}, got {value!r}")


class DecodeError(ValueError):
    """A frame that is not a valid dmadrive message (wrong length, invalid enum, ...)."""


class UnknownId(DecodeError):
    """A frame whose arbitration id is not in the dmadrive id map."""


# --------------------------------------------------------------------------- the DBC


def _load_dbc() -> cantools.database.can.Database:
    # load_file is typed to return a CAN or a diagnostics (CDD) database; a .dbc is always CAN.
    db = cantools.database.load_file(str(firmware_proto.DBC_PATH), strict=True)
    if not isinstance(db, cantools.database.can.Database):
        raise RuntimeError(f"{firmware_proto.DBC_PATH}: not a CAN database")
    return db


_DB: Final = _load_dbc()


def database() -> cantools.database.can.Database:
    """The cantools database of the protocol (shared; do not modify)."""
    return _DB


def _dbc_attribute(name: str) -> int:
    """A database-level integer attribute of the DBC (``BA_ "name" value;``)."""
    if _DB.dbc is None or name not in _DB.dbc.attributes:
        raise RuntimeError(f"dmadrive.dbc: no database attribute {name}")
    return int(_DB.dbc.attributes[name].value)


PROTOCOL_VERSION: Final[int] = _dbc_attribute("DmaProtocolVersion")
_NODE_ID_BITS: Final[int] = _dbc_attribute("DmaNodeIdBits")
NODE_ID_MASK: Final[int] = (1 << _NODE_ID_BITS) - 1
MAX_NODE_ID: Final[int] = NODE_ID_MASK
BROADCAST_NODE_ID: Final[int] = 0


class FunctionCode(IntEnum):
    """High 7 bits of the arbitration id (``id >> 4``); lower value = higher priority."""

    SYNC = _DB.get_message_by_name("SYNC").frame_id >> _NODE_ID_BITS
    COMMAND = _DB.get_message_by_name("COMMAND").frame_id >> _NODE_ID_BITS
    FEEDBACK = _DB.get_message_by_name("FEEDBACK").frame_id >> _NODE_ID_BITS
    STATE_REQUEST = _DB.get_message_by_name("STATE_REQUEST").frame_id >> _NODE_ID_BITS
    HEARTBEAT = _DB.get_message_by_name("HEARTBEAT").frame_id >> _NODE_ID_BITS
    PARAM_SET = _DB.get_message_by_name("PARAM_SET").frame_id >> _NODE_ID_BITS
    PARAM_GET = _DB.get_message_by_name("PARAM_GET").frame_id >> _NODE_ID_BITS
    PARAM_REPLY = _DB.get_message_by_name("PARAM_REPLY").frame_id >> _NODE_ID_BITS
    ARM = _DB.get_message_by_name("ARM").frame_id >> _NODE_ID_BITS
    ARM_REPLY = _DB.get_message_by_name("ARM_REPLY").frame_id >> _NODE_ID_BITS


class _Field:
    """One DBC signal compiled to integer operations on the little-endian data word."""

    __slots__ = (
        "integral",
        "length",
        "mask",
        "maximum",
        "minimum",
        "name",
        "offset",
        "raw_max",
        "raw_min",
        "scale",
        "sign_bit",
        "start",
        "unit",
        "wraps",
    )

    def __init__(self, message: str, signal: cantools.database.can.Signal) -> None:
        if signal.byte_order != "little_endian" or signal.is_float:
            raise RuntimeError(f"{message}.{signal.name}: dmadrive codec expects little-endian integers")
        self.name = f"{message}.{signal.name}"
        self.start = signal.start
        self.length = signal.length
        self.mask = (1 << signal.length) - 1
        self.sign_bit = (1 << (signal.length - 1)) if signal.is_signed else 0
        self.scale = float(signal.scale)
        self.offset = float(signal.offset)
        self.unit = signal.unit or ""
        lo_raw = -(1 << (signal.length - 1)) if signal.is_signed else 0
        hi_raw = (1 << (signal.length - 1)) - 1 if signal.is_signed else self.mask
        self.wraps = bool(
            signal.dbc and "DmaWraps" in signal.dbc.attributes and signal.dbc.attributes["DmaWraps"].value
        )
        minimum = signal.minimum if signal.minimum is not None else lo_raw * self.scale + self.offset
        maximum = signal.maximum if signal.maximum is not None else hi_raw * self.scale + self.offset
        self.minimum = float(minimum)
        self.maximum = float(maximum)
        # The range is checked on the rounded raw value so that a decoded value (raw·scale,
        # which may be a few ulp off the DBC's decimal bound) always encodes again.
        self.raw_min = max(lo_raw, round((self.minimum - self.offset) / self.scale))
        self.raw_max = min(hi_raw, round((self.maximum - self.offset) / self.scale))
        self.integral = self.scale == 1.0 and self.offset == 0.0

    def pack(self, value: float) -> int:
        """The value's raw bits, shifted into place. Raises OutOfRange / EncodeError."""
        try:
            raw = round((value - self.offset) / self.scale)
        except (ValueError, OverflowError, TypeError):
            raise OutOfRange(self.name, value, self.minimum, self.maximum, self.unit) from None
        if self.wraps:
            return (raw & self.mask) << self.start
        if not self.raw_min <= raw <= self.raw_max:
            raise OutOfRange(self.name, value, self.minimum, self.maximum, self.unit)
        if self.integral and raw != value:
            raise EncodeError(f"{self.name}: must be a whole number, got {value!r}")
        return (raw & self.mask) << self.start

    def raw(self, word: int) -> int:
        raw = (word >> self.start) & self.mask
        if raw & self.sign_bit:
            raw -= self.mask + 1
        return raw

    def value(self, word: int) -> float:
        # raw() inlined: two decoded values per FEEDBACK field, every cycle
        raw = (word >> self.start) & self.mask
        if raw & self.sign_bit:
            raw -= self.mask + 1
        return raw * self.scale + self.offset

    @property
    def period(self) -> float:
        """Span of the raw range in physical units (the wrap period of a wrapping signal)."""
        return (self.mask + 1) * self.scale


class _Layout:
    """One DBC message: its base id, length and compiled fields."""

    def __init__(self, name: str) -> None:
        msg = _DB.get_message_by_name(name)
        self.name = name
        self.dbc = msg
        self.base_id = msg.frame_id
        self.length = msg.length
        self.node_addressed = bool(
            msg.dbc and "DmaNodeAddressed" in msg.dbc.attributes and msg.dbc.attributes["DmaNodeAddressed"].value
        )
        self.fields = {s.name: _Field(name, s) for s in msg.signals}
        # Signals of a multiplexed message, by multiplexer value.
        self.by_mux: dict[int, _Field] = {}
        for s in msg.signals:
            for mux_id in s.multiplexer_ids or ():
                self.by_mux[mux_id] = self.fields[s.name]

    def __getitem__(self, signal: str) -> _Field:
        return self.fields[signal]


_SYNC = _Layout("SYNC")
_COMMAND = _Layout("COMMAND")
_FEEDBACK = _Layout("FEEDBACK")
_STATE_REQUEST = _Layout("STATE_REQUEST")
_HEARTBEAT = _Layout("HEARTBEAT")
_PARAM_SET = _Layout("PARAM_SET")
_PARAM_GET = _Layout("PARAM_GET")
_PARAM_REPLY = _Layout("PARAM_REPLY")
_ARM = _Layout("ARM")
_ARM_REPLY = _Layout("ARM_REPLY")
_LAYOUTS: Final = (
    _SYNC,
    _COMMAND,
    _FEEDBACK,
    _STATE_REQUEST,
    _HEARTBEAT,
    _PARAM_SET,
    _PARAM_GET,
    _PARAM_REPLY,
    _ARM,
    _ARM_REPLY,
)
if {m.name for m in _DB.messages} != {lay.name for lay in _LAYOUTS}:
    raise RuntimeError("dmadrive.dbc and dmadrive.protocol disagree on the set of messages")

CYCLE_MODULUS: Final[int] = _SYNC["Cycle"].mask + 1
"""The cycle counter counts 0, 1, ..., CYCLE_MODULUS - 1, 0, ... (one step per SYNC)."""

POSITION_PERIOD_RAD: Final[float] = _FEEDBACK["Position"].period
"""The FEEDBACK position wraps with this period (two's complement at the signal's width)."""


# --------------------------------------------------------------------------- enums


def _choices(layout: _Layout, signal: str) -> dict[int, str]:
    return {int(k): str(v) for k, v in (layout.dbc.get_signal_by_name(signal).choices or {}).items()}


class ControllerState(IntEnum):
    """The controller's state machine (PROTOCOL.md, "States")."""

    BOOT = 0
    IDLE = 1
    ENABLED = 2
    FAULT = 3


class StateRequestKind(IntEnum):
    ENABLE = 1
    DISABLE = 2
    CLEAR_FAULTS = 3


class Param(IntEnum):
    """Controller parameters; the unit is the name's suffix, the range is in the DBC."""

    WATCHDOG_CYCLES = 1
    CURRENT_LIMIT_A = 2
    TORQUE_CONSTANT_NM_PER_A = 3
    VELOCITY_LIMIT_RAD_S = 4
    HEARTBEAT_PERIOD_MS = 5
    #: the torque lease: SYNCs a COMMAND's torque holds for (PROTOCOL.md, "Envelope")
    HOLD_CYCLES = 6
    #: the per-trial speed envelope; above it the torque is zeroed and SPEED_ENVELOPE latches
    TRIAL_SPEED_LIMIT_RAD_S = 7


class Fault(IntFlag):
    """Latched fault bits of the HEARTBEAT (bit i = HEARTBEAT signal at start bit 8 + i).

    What sets each bit and how it clears: firmware_proto/PROTOCOL.md, "Faults".
    """

    WATCHDOG = 1 << 0
    OVER_CURRENT = 1 << 1
    OVER_TEMPERATURE = 1 << 2
    UNDER_VOLTAGE = 1 << 3
    ENCODER = 1 << 4
    VELOCITY_LIMIT = 1 << 5
    COMMAND_INVALID = 1 << 6
    SYNC_LOST = 1 << 7
    #: motor speed above TRIAL_SPEED_LIMIT_RAD_S while the torque was live (protocol 2)
    SPEED_ENVELOPE = 1 << 8


class FeedbackStatus(IntFlag):
    """Status bits of a FEEDBACK (bit i = FEEDBACK signal at start bit 8 + i)."""

    ENABLED = 1 << 0
    FAULT = 1 << 1
    CURRENT_LIMITED = 1 << 2
    COMMAND_MISSED = 1 << 3


def _camel(name: str | None) -> str:
    if name is None:  # a composite IntFlag value has no name; every member here has one
        raise RuntimeError("an unnamed flag value has no DBC signal")
    return "".join(part.capitalize() for part in name.split("_"))


def _bit_group(layout: _Layout, prefix: str, flags: type[IntFlag]) -> tuple[int, int]:
    """Check that the flag's bits are consecutive 1-bit DBC signals; return (shift, mask)."""
    members = list(flags)
    first = layout[prefix + _camel(members[0].name)]
    for member in members:
        field = layout[prefix + _camel(member.name)]
        if field.length != 1 or field.start != first.start + member.value.bit_length() - 1:
            raise RuntimeError(f"{field.name}: bit position disagrees with {flags.__name__}.{member.name}")
    return first.start, (1 << len(members)) - 1


def _check_enum(layout: _Layout, signal: str, enum: type[IntEnum]) -> None:
    if _choices(layout, signal) != {m.value: m.name for m in enum}:
        raise RuntimeError(f"{layout.name}.{signal}: DBC value table disagrees with {enum.__name__}")


_check_enum(_HEARTBEAT, "State", ControllerState)
_check_enum(_STATE_REQUEST, "Request", StateRequestKind)
for _lay in (_PARAM_SET, _PARAM_GET, _PARAM_REPLY):
    _check_enum(_lay, "Param", Param)
_FAULT_SHIFT, _FAULT_MASK = _bit_group(_HEARTBEAT, "Fault", Fault)
_STATUS_SHIFT, _STATUS_MASK = _bit_group(_FEEDBACK, "Status", FeedbackStatus)
# IntFlag(int) is slow; the per-cycle decode looks status values up instead.
_STATUS_VALUES: Final = tuple(FeedbackStatus(i) for i in range(_STATUS_MASK + 1))
_STATES: Final = {m.value: m for m in ControllerState}
_REQUESTS: Final = {m.value: m for m in StateRequestKind}
_PARAMS: Final = {m.value: m for m in Param}
# Which multiplexed DBC signal carries each parameter.
_PARAM_SIGNAL: Final = {
    Param.WATCHDOG_CYCLES: "WatchdogCycles",
    Param.CURRENT_LIMIT_A: "CurrentLimit",
    Param.TORQUE_CONSTANT_NM_PER_A: "TorqueConstant",
    Param.VELOCITY_LIMIT_RAD_S: "VelocityLimit",
    Param.HEARTBEAT_PERIOD_MS: "HeartbeatPeriod",
    Param.HOLD_CYCLES: "HoldCycles",
    Param.TRIAL_SPEED_LIMIT_RAD_S: "TrialSpeedLimit",
}
for _lay in (_PARAM_SET, _PARAM_REPLY):
    for _p, _sig in _PARAM_SIGNAL.items():
        if _lay.by_mux.get(_p.value) is not _lay.fields[_sig]:
            raise RuntimeError(f"{_lay.name}.{_sig}: not multiplexed on Param = {_p.value}")


def param_range(param: Param) -> tuple[float, float, str]:
    """(minimum, maximum, unit) of a parameter as the DBC defines it."""
    field = _PARAM_SET.by_mux[param.value]
    return field.minimum, field.maximum, field.unit


def signal_range(message: str, signal: str) -> tuple[float, float, str]:
    """(minimum, maximum, unit) of a DBC signal, e.g. ``signal_range("COMMAND", "TauSun")``."""
    layout = next((lay for lay in _LAYOUTS if lay.name == message), None)
    if layout is None or signal not in layout.fields:
        raise KeyError(f"no signal {message}.{signal} in dmadrive.dbc")
    field = layout.fields[signal]
    return field.minimum, field.maximum, field.unit


# --------------------------------------------------------------------------- messages


@dataclass(slots=True)  # not frozen: built every cycle (0.24 vs 1.0 us); nothing mutates it
class Sync:
    """Start of a cycle. ``cycle`` in [0, CYCLE_MODULUS)."""

    cycle: int


@dataclass(slots=True)  # not frozen: built every cycle (0.24 vs 1.0 us); nothing mutates it
class Command:
    """Both motor torques for the cycle ``cycle`` (the latest SYNC's counter), N·m at the motor shaft."""

    cycle: int
    tau_sun_nm: float
    tau_ring_nm: float


@dataclass(slots=True)  # not frozen: built every cycle (0.24 vs 1.0 us); nothing mutates it
class Feedback:
    """One controller's sample at SYNC ``cycle``; ``position_rad`` wraps at POSITION_PERIOD_RAD."""

    node_id: int
    cycle: int
    position_rad: float
    velocity_rad_s: float
    current_a: float
    status: FeedbackStatus


@dataclass(frozen=True, slots=True)
class Heartbeat:
    node_id: int
    state: ControllerState
    faults: Fault
    protocol_version: int


@dataclass(frozen=True, slots=True)
class StateRequest:
    """``node_id`` 0 (BROADCAST_NODE_ID) addresses every controller."""

    node_id: int
    request: StateRequestKind


@dataclass(frozen=True, slots=True)
class ParamSet:
    node_id: int
    param: Param
    value: float


@dataclass(frozen=True, slots=True)
class ParamGet:
    node_id: int
    param: Param


@dataclass(frozen=True, slots=True)
class ParamReply:
    """The parameter's value after the request; ``ok`` False = refused, value unchanged."""

    node_id: int
    param: Param
    value: float
    ok: bool


@dataclass(frozen=True, slots=True)
class Arm:
    """Arm the cut-off of controller ``node_id``: from SYNC ``cycle + cutoff_after`` (on the
    unwrapped counter, so the cut-off may lie several counter wraps ahead) it applies zero
    torque whatever the COMMANDs say. ``cycle`` is the reference, normally the latest SYNC
    the host saw; ``cutoff_after`` 0 disarms. See PROTOCOL.md, "Armed cut-off"."""

    node_id: int
    cycle: int
    cutoff_after: int


@dataclass(frozen=True, slots=True)
class ArmReply:
    """The arm the controller holds after an :class:`Arm` (read-back); ``ok`` False = refused
    (then ``cycle``/``cutoff_after`` echo the request); ``armed`` whether an arm is held."""

    node_id: int
    cycle: int
    cutoff_after: int
    ok: bool
    armed: bool


Message = Sync | Command | Feedback | Heartbeat | StateRequest | ParamSet | ParamGet | ParamReply | Arm | ArmReply


# --------------------------------------------------------------------------- encode


def _node(node_id: int, allow_broadcast: bool = False) -> int:
    low = BROADCAST_NODE_ID if allow_broadcast else 1
    if type(node_id) is not int or not low <= node_id <= MAX_NODE_ID:
        raise EncodeError(f"node_id: must be an integer in [{low}, {MAX_NODE_ID}], got {node_id!r}")
    return node_id


def frame_id(kind: FunctionCode, node_id: int = 0) -> int:
    """Arbitration id of a frame of function ``kind`` addressed to/from ``node_id``."""
    return (int(kind) << _NODE_ID_BITS) | node_id


def _frame(arbitration_id: int, word: int, length: int) -> can.Message:
    return can.Message(
        arbitration_id=arbitration_id,
        data=word.to_bytes(length, "little"),
        is_extended_id=False,
        dlc=length,
    )


_S_CYCLE = _SYNC["Cycle"]
_C_CYCLE, _C_SUN, _C_RING = _COMMAND["Cycle"], _COMMAND["TauSun"], _COMMAND["TauRing"]
_F_CYCLE, _F_POS, _F_VEL, _F_CUR = (
    _FEEDBACK["Cycle"],
    _FEEDBACK["Position"],
    _FEEDBACK["Velocity"],
    _FEEDBACK["Current"],
)


def _enc_sync(m: Sync) -> can.Message:
    return _frame(_SYNC.base_id, _S_CYCLE.pack(m.cycle), _SYNC.length)


def _enc_command(m: Command) -> can.Message:
    word = _C_CYCLE.pack(m.cycle) | _C_SUN.pack(m.tau_sun_nm) | _C_RING.pack(m.tau_ring_nm)
    return _frame(_COMMAND.base_id, word, _COMMAND.length)


def _enc_feedback(m: Feedback) -> can.Message:
    word = (
        _F_CYCLE.pack(m.cycle)
        | ((int(m.status) & _STATUS_MASK) << _STATUS_SHIFT)
        | _F_POS.pack(m.position_rad)
        | _F_VEL.pack(m.velocity_rad_s)
        | _F_CUR.pack(m.current_a)
    )
    return _frame(_FEEDBACK.base_id | _node(m.node_id), word, _FEEDBACK.length)


def _enc_heartbeat(m: Heartbeat) -> can.Message:
    word = (
        _HEARTBEAT["State"].pack(ControllerState(m.state).value)
        | ((int(m.faults) & _FAULT_MASK) << _FAULT_SHIFT)
        | _HEARTBEAT["ProtocolVersion"].pack(m.protocol_version)
    )
    return _frame(_HEARTBEAT.base_id | _node(m.node_id), word, _HEARTBEAT.length)


def _enc_state_request(m: StateRequest) -> can.Message:
    word = _STATE_REQUEST["Request"].pack(StateRequestKind(m.request).value)
    return _frame(_STATE_REQUEST.base_id | _node(m.node_id, allow_broadcast=True), word, _STATE_REQUEST.length)


def _enc_param_set(m: ParamSet) -> can.Message:
    param = Param(m.param)
    word = _PARAM_SET["Param"].pack(param.value) | _PARAM_SET.by_mux[param.value].pack(m.value)
    return _frame(_PARAM_SET.base_id | _node(m.node_id), word, _PARAM_SET.length)


def _enc_param_get(m: ParamGet) -> can.Message:
    word = _PARAM_GET["Param"].pack(Param(m.param).value)
    return _frame(_PARAM_GET.base_id | _node(m.node_id), word, _PARAM_GET.length)


def _enc_param_reply(m: ParamReply) -> can.Message:
    param = Param(m.param)
    word = (
        _PARAM_REPLY["Param"].pack(param.value)
        | _PARAM_REPLY["Ok"].pack(1 if m.ok else 0)
        | _PARAM_REPLY.by_mux[param.value].pack(m.value)
    )
    return _frame(_PARAM_REPLY.base_id | _node(m.node_id), word, _PARAM_REPLY.length)


def _enc_arm(m: Arm) -> can.Message:
    word = _ARM["Cycle"].pack(m.cycle) | _ARM["CutoffAfter"].pack(m.cutoff_after)
    return _frame(_ARM.base_id | _node(m.node_id), word, _ARM.length)


def _enc_arm_reply(m: ArmReply) -> can.Message:
    word = (
        _ARM_REPLY["Cycle"].pack(m.cycle)
        | _ARM_REPLY["CutoffAfter"].pack(m.cutoff_after)
        | _ARM_REPLY["Ok"].pack(1 if m.ok else 0)
        | _ARM_REPLY["Armed"].pack(1 if m.armed else 0)
    )
    return _frame(_ARM_REPLY.base_id | _node(m.node_id), word, _ARM_REPLY.length)


_ENCODERS: Final[dict[type, Callable[..., can.Message]]] = {
    Sync: _enc_sync,
    Command: _enc_command,
    Feedback: _enc_feedback,
    Heartbeat: _enc_heartbeat,
    StateRequest: _enc_state_request,
    ParamSet: _enc_param_set,
    ParamGet: _enc_param_get,
    ParamReply: _enc_param_reply,
    Arm: _enc_arm,
    ArmReply: _enc_arm_reply,
}


def encode(msg: Message) -> can.Message:
    """The CAN frame of ``msg``.

    Raises :class:`OutOfRange` (naming ``MESSAGE.Signal`` and its range) for a value
    outside the DBC range, :class:`EncodeError` for a bad node id or a non-integral
    count, ``ValueError`` for an invalid enum value. The FEEDBACK position is a wrapping
    signal: any finite value is sent modulo POSITION_PERIOD_RAD.
    """
    try:
        encoder = _ENCODERS[type(msg)]
    except KeyError:
        raise TypeError(f"not a dmadrive message: {msg!r}") from None
    return encoder(msg)


def check_range(msg: Message) -> None:
    """Raise :class:`OutOfRange` / :class:`EncodeError` if ``msg`` could not be encoded.

    The firmware uses it on decoded frames: a decoded message may carry raw values that
    fit the bits but lie outside the DBC range (e.g. a torque of 0.6 N·m)."""
    encode(msg)


def wrap_position_rad(position_rad: float) -> float:
    """``position_rad`` as the FEEDBACK carries it: wrapped into [-P/2, P/2) with P = POSITION_PERIOD_RAD."""
    half = POSITION_PERIOD_RAD / 2
    return (position_rad + half) % POSITION_PERIOD_RAD - half


_HALF_CYCLE: Final = CYCLE_MODULUS // 2


def cycle_delta(newer: int, older: int) -> int:
    """Cycles from ``older`` to ``newer`` on the wrapping counter, in [-M/2, M/2)."""
    return (newer - older + _HALF_CYCLE) % CYCLE_MODULUS - _HALF_CYCLE


class PositionUnwrapper:
    """Undo the FEEDBACK position's wrap: feed every wrapped sample of one motor in order.

    Unambiguous as long as the motor moves less than half of POSITION_PERIOD_RAD
    (131 rad) between two samples; at the velocity limit (1300 rad/s) that is 100 ms.
    """

    def __init__(self, period_rad: float = POSITION_PERIOD_RAD) -> None:
        self.period_rad = period_rad
        self._last: float | None = None
        self._offset_rad = 0.0

    def reset(self) -> None:
        self._last = None
        self._offset_rad = 0.0

    def update(self, wrapped_rad: float) -> float:
        """The continuous position for this wrapped sample, rad."""
        last = self._last
        if last is not None:
            step = wrapped_rad - last
            half = self.period_rad / 2
            if step > half:
                self._offset_rad -= self.period_rad
            elif step < -half:
                self._offset_rad += self.period_rad
        self._last = wrapped_rad
        return wrapped_rad + self._offset_rad

    __call__ = update


# --------------------------------------------------------------------------- decode


def _word(frame: can.Message, layout: _Layout) -> int:
    data = frame.data
    if len(data) != layout.length or frame.dlc != layout.length:
        raise DecodeError(f"{layout.name}: length must be {layout.length}, got dlc {frame.dlc} with {len(data)} bytes")
    return int.from_bytes(data, "little")


def _dec_sync(frame: can.Message, node_id: int) -> Sync:
    return Sync(_S_CYCLE.raw(_word(frame, _SYNC)))


def _dec_command(frame: can.Message, node_id: int) -> Command:
    w = _word(frame, _COMMAND)
    return Command(_C_CYCLE.raw(w), _C_SUN.value(w), _C_RING.value(w))


def _dec_feedback(frame: can.Message, node_id: int) -> Feedback:
    w = _word(frame, _FEEDBACK)
    return Feedback(
        node_id,
        _F_CYCLE.raw(w),
        _F_POS.value(w),
        _F_VEL.value(w),
        _F_CUR.value(w),
        _STATUS_VALUES[(w >> _STATUS_SHIFT) & _STATUS_MASK],
    )


_E = TypeVar("_E", bound=IntEnum)


def _enum(table: Mapping[int, _E], layout: _Layout, signal: str, word: int) -> _E:
    raw = layout[signal].raw(word)
    try:
        return table[raw]
    except KeyError:
        raise DecodeError(f"{layout.name}.{signal}: invalid value {raw}") from None


def _dec_heartbeat(frame: can.Message, node_id: int) -> Heartbeat:
    w = _word(frame, _HEARTBEAT)
    return Heartbeat(
        node_id,
        _enum(_STATES, _HEARTBEAT, "State", w),
        Fault((w >> _FAULT_SHIFT) & _FAULT_MASK),
        _HEARTBEAT["ProtocolVersion"].raw(w),
    )


def _dec_state_request(frame: can.Message, node_id: int) -> StateRequest:
    w = _word(frame, _STATE_REQUEST)
    return StateRequest(node_id, _enum(_REQUESTS, _STATE_REQUEST, "Request", w))


def _dec_param_set(frame: can.Message, node_id: int) -> ParamSet:
    w = _word(frame, _PARAM_SET)
    param = _enum(_PARAMS, _PARAM_SET, "Param", w)
    return ParamSet(node_id, param, _PARAM_SET.by_mux[param.value].value(w))


def _dec_param_get(frame: can.Message, node_id: int) -> ParamGet:
    w = _word(frame, _PARAM_GET)
    return ParamGet(node_id, _enum(_PARAMS, _PARAM_GET, "Param", w))


def _dec_param_reply(frame: can.Message, node_id: int) -> ParamReply:
    w = _word(frame, _PARAM_REPLY)
    param = _enum(_PARAMS, _PARAM_REPLY, "Param", w)
    return ParamReply(node_id, param, _PARAM_REPLY.by_mux[param.value].value(w), bool(_PARAM_REPLY["Ok"].raw(w)))


def _dec_arm(frame: can.Message, node_id: int) -> Arm:
    w = _word(frame, _ARM)
    return Arm(node_id, _ARM["Cycle"].raw(w), _ARM["CutoffAfter"].raw(w))


def _dec_arm_reply(frame: can.Message, node_id: int) -> ArmReply:
    w = _word(frame, _ARM_REPLY)
    f = _ARM_REPLY.fields
    return ArmReply(node_id, f["Cycle"].raw(w), f["CutoffAfter"].raw(w), bool(f["Ok"].raw(w)), bool(f["Armed"].raw(w)))


_DECODERS_BY_LAYOUT: Final[dict[str, Callable[[can.Message, int], Message]]] = {
    _SYNC.name: _dec_sync,
    _COMMAND.name: _dec_command,
    _FEEDBACK.name: _dec_feedback,
    _HEARTBEAT.name: _dec_heartbeat,
    _STATE_REQUEST.name: _dec_state_request,
    _PARAM_SET.name: _dec_param_set,
    _PARAM_GET.name: _dec_param_get,
    _PARAM_REPLY.name: _dec_param_reply,
    _ARM.name: _dec_arm,
    _ARM_REPLY.name: _dec_arm_reply,
}


def _id_map() -> dict[int, tuple[Callable[[can.Message, int], Message], int]]:
    table: dict[int, tuple[Callable[[can.Message, int], Message], int]] = {}
    for layout in _LAYOUTS:
        dec = _DECODERS_BY_LAYOUT[layout.name]
        if not layout.node_addressed:
            table[layout.base_id] = (dec, 0)
            continue
        first = BROADCAST_NODE_ID if layout is _STATE_REQUEST else 1
        for node_id in range(first, MAX_NODE_ID + 1):
            table[layout.base_id | node_id] = (dec, node_id)
    return table


_BY_ID: Final = _id_map()


# --------------------------------------------------------------------------- fast path
#
# SYNC, COMMAND and FEEDBACK cross the bus three to four times per cycle in each
# direction, so their codec is compiled once more at import, from the same DBC fields:
# a precompiled struct layout per message, the scale, offset, raw range, shift and mask
# of every signal as plain constants, one function per direction and message, and one
# positional can.Message per frame. No per-field method calls, no per-field objects.
# Anything the fast path does not take as it comes (a value out of range, NaN or
# infinite, not a plain int where one is due, a bad node id, a wrong length) is handed
# to the generic codec above, so errors and edge cases are the generic path's by
# construction; tests/test_protocol.py compares the two on random values.
#
# Each fast function knows its message's signals by name. If the DBC gives a message
# other signals than these (someone extends COMMAND, say), that message is left on the
# generic path rather than encoded wrongly; FAST_PATH says which messages are on it.

_GENERIC_ENCODERS: Final = dict(_ENCODERS)
_GENERIC_BY_ID: Final = dict(_BY_ID)

_STRUCT_CODES: Final = {8: "b", 16: "h", 32: "i", 64: "q"}
_WORD_CODES: Final = {1: "B", 2: "H", 4: "I", 8: "Q"}


def _struct_layout(layout: _Layout) -> tuple[struct.Struct, tuple[str, ...]] | None:
    """The message as one struct (one code per signal, pad bytes between them) and the
    signal names in its order; None unless every signal fills whole bytes."""
    fmt, names, bit = "<", [], 0
    for f in sorted(layout.fields.values(), key=lambda f: f.start):
        code = _STRUCT_CODES.get(f.length)
        if code is None or f.start % 8 or f.start < bit:
            return None
        fmt += "x" * ((f.start - bit) // 8) + (code if f.sign_bit else code.upper())
        names.append(f.name.split(".", 1)[1])
        bit = f.start + f.length
    fmt += "x" * (layout.length - bit // 8)
    packer = struct.Struct(fmt)
    return (packer, tuple(names)) if packer.size == layout.length else None


def _word_layout(layout: _Layout) -> struct.Struct | None:
    """The whole message as one little-endian unsigned word, for fields that are not byte-aligned."""
    code = _WORD_CODES.get(layout.length)
    return struct.Struct("<" + code) if code else None


#: can.Message's slots, every one of which :func:`_new_frame` sets
_FRAME_SLOTS: Final = frozenset(
    {
        "timestamp",
        "arbitration_id",
        "is_extended_id",
        "is_remote_frame",
        "is_error_frame",
        "channel",
        "dlc",
        "data",
        "is_fd",
        "is_rx",
        "bitrate_switch",
        "error_state_indicator",
    }
)


def _new_frame(arbitration_id: int, dlc: int, data: bytearray) -> can.Message:
    """The frame ``can.Message(arbitration_id=arbitration_id, is_extended_id=False, dlc=dlc,
    data=data)`` builds, slot for slot, without python-can's ``__init__`` (its thirteen
    parameters and checks cost more than the frame's encoding). The fast path uses it
    only if :func:`_new_frame_matches` holds for the python-can at hand."""
    m = _new_object(_Msg)
    m.timestamp = 0.0
    m.arbitration_id = arbitration_id
    m.is_extended_id = False
    m.is_remote_frame = False
    m.is_error_frame = False
    m.channel = None
    m.dlc = dlc
    m.data = data
    m.is_fd = False
    m.is_rx = True
    m.bitrate_switch = False
    m.error_state_indicator = False
    return m


def _new_frame_matches() -> bool:
    """Whether :func:`_new_frame` gives what python-can's constructor gives: can.Message has
    exactly the slots it sets (plus ``__weakref__``), and a frame built both ways agrees in
    every one of them."""
    slots = {s for cls in can.Message.__mro__ for s in getattr(cls, "__slots__", ())} - {"__weakref__"}
    if slots != _FRAME_SLOTS:
        return False
    data = bytearray(b"\x01\x02\x03")
    ours = _new_frame(0x123, 3, data)
    theirs = can.Message(arbitration_id=0x123, is_extended_id=False, dlc=3, data=data)
    return all(getattr(ours, s) == getattr(theirs, s) for s in slots)


_Msg: Final = can.Message
_new_object: Final = object.__new__
_SYNC_S = _struct_layout(_SYNC)
_COMMAND_S = _struct_layout(_COMMAND)
_FEEDBACK_W = _word_layout(_FEEDBACK)
_STATUS_NAMES: Final = {"Status" + _camel(str(m.name)) for m in FeedbackStatus}

# SYNC
_SY_ID, _SY_LEN = _SYNC.base_id, _SYNC.length
_SY_CMIN, _SY_CMAX = _S_CYCLE.raw_min, _S_CYCLE.raw_max
# COMMAND
_CM_ID, _CM_LEN = _COMMAND.base_id, _COMMAND.length
_CM_CMIN, _CM_CMAX = _C_CYCLE.raw_min, _C_CYCLE.raw_max
_CM_S_SCALE, _CM_S_OFF, _CM_S_MIN, _CM_S_MAX = _C_SUN.scale, _C_SUN.offset, _C_SUN.raw_min, _C_SUN.raw_max
_CM_R_SCALE, _CM_R_OFF, _CM_R_MIN, _CM_R_MAX = _C_RING.scale, _C_RING.offset, _C_RING.raw_min, _C_RING.raw_max
# FEEDBACK: cycle, status bits, position (wrapping), velocity, current in one word
_FB_ID, _FB_LEN = _FEEDBACK.base_id, _FEEDBACK.length
_FB_C_START, _FB_C_MASK, _FB_CMIN, _FB_CMAX = _F_CYCLE.start, _F_CYCLE.mask, _F_CYCLE.raw_min, _F_CYCLE.raw_max
_FB_P_START, _FB_P_MASK, _FB_P_SIGN = _F_POS.start, _F_POS.mask, _F_POS.sign_bit
_FB_P_SCALE, _FB_P_OFF = _F_POS.scale, _F_POS.offset
_FB_V_START, _FB_V_MASK, _FB_V_SIGN = _F_VEL.start, _F_VEL.mask, _F_VEL.sign_bit
_FB_V_SCALE, _FB_V_OFF, _FB_V_MIN, _FB_V_MAX = _F_VEL.scale, _F_VEL.offset, _F_VEL.raw_min, _F_VEL.raw_max
_FB_I_START, _FB_I_MASK, _FB_I_SIGN = _F_CUR.start, _F_CUR.mask, _F_CUR.sign_bit
_FB_I_SCALE, _FB_I_OFF, _FB_I_MIN, _FB_I_MAX = _F_CUR.scale, _F_CUR.offset, _F_CUR.raw_min, _F_CUR.raw_max
_BAD_FLOAT: Final = (ValueError, OverflowError, TypeError)  # round(nan), round(inf), not a number


def _fast_enc_sync(m: Sync) -> can.Message:
    cycle = m.cycle
    if type(cycle) is not int or not _SY_CMIN <= cycle <= _SY_CMAX:
        return _enc_sync(m)
    return _new_frame(_SY_ID, _SY_LEN, bytearray(_SY_PACK(cycle)))


def _fast_dec_sync(frame: can.Message, node_id: int) -> Sync:
    data = frame.data
    if len(data) != _SY_LEN or frame.dlc != _SY_LEN:
        return _dec_sync(frame, node_id)  # raises DecodeError
    return Sync(_SY_UNPACK(data)[0])


def _fast_enc_command(m: Command) -> can.Message:
    cycle = m.cycle
    try:
        sun = round((m.tau_sun_nm - _CM_S_OFF) / _CM_S_SCALE)
        ring = round((m.tau_ring_nm - _CM_R_OFF) / _CM_R_SCALE)
    except _BAD_FLOAT:
        return _enc_command(m)
    if (
        type(cycle) is not int
        or not _CM_CMIN <= cycle <= _CM_CMAX
        or not _CM_S_MIN <= sun <= _CM_S_MAX
        or not _CM_R_MIN <= ring <= _CM_R_MAX
    ):
        return _enc_command(m)  # raises OutOfRange / EncodeError, or takes what it accepts
    return _new_frame(_CM_ID, _CM_LEN, bytearray(_CM_PACK(cycle, sun, ring)))


def _fast_dec_command(frame: can.Message, node_id: int) -> Command:
    data = frame.data
    if len(data) != _CM_LEN or frame.dlc != _CM_LEN:
        return _dec_command(frame, node_id)
    cycle, sun, ring = _CM_UNPACK(data)
    return Command(cycle, sun * _CM_S_SCALE + _CM_S_OFF, ring * _CM_R_SCALE + _CM_R_OFF)


def _fast_enc_feedback(m: Feedback) -> can.Message:
    node, cycle = m.node_id, m.cycle
    try:
        pos = round((m.position_rad - _FB_P_OFF) / _FB_P_SCALE)
        vel = round((m.velocity_rad_s - _FB_V_OFF) / _FB_V_SCALE)
        cur = round((m.current_a - _FB_I_OFF) / _FB_I_SCALE)
        status = int(m.status)
    except _BAD_FLOAT:
        return _enc_feedback(m)
    if (
        type(node) is not int
        or not 1 <= node <= MAX_NODE_ID
        or type(cycle) is not int
        or not _FB_CMIN <= cycle <= _FB_CMAX
        or not _FB_V_MIN <= vel <= _FB_V_MAX
        or not _FB_I_MIN <= cur <= _FB_I_MAX
    ):
        return _enc_feedback(m)
    word = (
        cycle << _FB_C_START
        | (status & _STATUS_MASK) << _STATUS_SHIFT
        | (pos & _FB_P_MASK) << _FB_P_START  # the position wraps: no range to check
        | (vel & _FB_V_MASK) << _FB_V_START
        | (cur & _FB_I_MASK) << _FB_I_START
    )
    return _new_frame(_FB_ID | node, _FB_LEN, bytearray(_FB_PACK(word)))


def _fast_dec_feedback(frame: can.Message, node_id: int) -> Feedback:
    data = frame.data
    if len(data) != _FB_LEN or frame.dlc != _FB_LEN:
        return _dec_feedback(frame, node_id)
    w = _FB_UNPACK(data)[0]
    # sign extension of a two's-complement field: (raw ^ sign) - sign
    pos = (((w >> _FB_P_START) & _FB_P_MASK) ^ _FB_P_SIGN) - _FB_P_SIGN
    vel = (((w >> _FB_V_START) & _FB_V_MASK) ^ _FB_V_SIGN) - _FB_V_SIGN
    cur = (((w >> _FB_I_START) & _FB_I_MASK) ^ _FB_I_SIGN) - _FB_I_SIGN
    return Feedback(
        node_id,
        (w >> _FB_C_START) & _FB_C_MASK,
        pos * _FB_P_SCALE + _FB_P_OFF,
        vel * _FB_V_SCALE + _FB_V_OFF,
        cur * _FB_I_SCALE + _FB_I_OFF,
        _STATUS_VALUES[(w >> _STATUS_SHIFT) & _STATUS_MASK],
    )


def _install_fast_path() -> frozenset[str]:
    """Put the fast codec in the encode/decode tables for the messages whose DBC layout it
    matches; returns their names."""
    if not _new_frame_matches():
        return frozenset()
    fast: dict[str, tuple[type, Callable[..., can.Message], Callable[..., Message]]] = {}
    if _SYNC_S is not None and _SYNC_S[1] == ("Cycle",):
        fast["SYNC"] = (Sync, _fast_enc_sync, _fast_dec_sync)
    if _COMMAND_S is not None and _COMMAND_S[1] == ("Cycle", "TauSun", "TauRing"):
        fast["COMMAND"] = (Command, _fast_enc_command, _fast_dec_command)
    feedback_signals = {"Cycle", "Position", "Velocity", "Current"} | _STATUS_NAMES
    if _FEEDBACK_W is not None and set(_FEEDBACK.fields) == feedback_signals and _FEEDBACK["Position"].wraps:
        fast["FEEDBACK"] = (Feedback, _fast_enc_feedback, _fast_dec_feedback)
    for name, (cls, enc, dec) in fast.items():
        _ENCODERS[cls] = enc
        layout = next(lay for lay in _LAYOUTS if lay.name == name)
        for frame_id_, (_, node_id) in list(_BY_ID.items()):
            if frame_id_ & ~NODE_ID_MASK == layout.base_id:
                _BY_ID[frame_id_] = (dec, node_id)
    return frozenset(fast)


# Bound names the fast functions call (a missing layout leaves that message generic).
if _SYNC_S is not None:
    _SY_PACK, _SY_UNPACK = _SYNC_S[0].pack, _SYNC_S[0].unpack
if _COMMAND_S is not None:
    _CM_PACK, _CM_UNPACK = _COMMAND_S[0].pack, _COMMAND_S[0].unpack
if _FEEDBACK_W is not None:
    _FB_PACK, _FB_UNPACK = _FEEDBACK_W.pack, _FEEDBACK_W.unpack

FAST_PATH: Final[frozenset[str]] = _install_fast_path()
"""The messages encoded and decoded by the fast path (the others by the generic codec)."""


def _encode_generic(msg: Message) -> can.Message:
    """:func:`encode` through the generic codec only (for tests and benchmarks)."""
    try:
        encoder = _GENERIC_ENCODERS[type(msg)]
    except KeyError:
        raise TypeError(f"not a dmadrive message: {msg!r}") from None
    return encoder(msg)


def _decode_generic(frame: can.Message) -> Message:
    """:func:`decode` through the generic codec only (for tests and benchmarks)."""
    if frame.is_extended_id or frame.is_error_frame or frame.is_remote_frame or frame.is_fd:
        raise UnknownId(f"not a classical 11-bit data frame: id 0x{frame.arbitration_id:X}")
    try:
        dec, node_id = _GENERIC_BY_ID[frame.arbitration_id]
    except KeyError:
        raise UnknownId(f"unknown arbitration id 0x{frame.arbitration_id:03X}") from None
    return dec(frame, node_id)


def decode(frame: can.Message) -> Message:
    """The message in ``frame``; raises :class:`DecodeError` (:class:`UnknownId` for an id
    outside the map) for anything that is not a valid dmadrive frame.

    Values are not range-checked here (use :func:`check_range`); enums are.
    """
    if frame.is_extended_id or frame.is_error_frame or frame.is_remote_frame or frame.is_fd:
        raise UnknownId(f"not a classical 11-bit data frame: id 0x{frame.arbitration_id:X}")
    try:
        dec, node_id = _BY_ID[frame.arbitration_id]
    except KeyError:
        raise UnknownId(f"unknown arbitration id 0x{frame.arbitration_id:03X}") from None
    return dec(frame, node_id)


class Decoder:
    """:func:`decode` for the cycle: never raises, counts what it drops.

    ``frames`` every frame seen, ``unknown_ids`` frames outside the id map (or not classical
    11-bit data frames), ``decode_errors`` frames in the map that did not decode;
    ``last_error`` the latest reason.
    """

    __slots__ = ("decode_errors", "frames", "last_error", "unknown_ids")

    def __init__(self) -> None:
        self.frames = 0
        self.unknown_ids = 0
        self.decode_errors = 0
        self.last_error: str | None = None

    def decode(self, frame: can.Message) -> Message | None:
        self.frames += 1
        try:
            return decode(frame)
        except UnknownId as exc:
            self.unknown_ids += 1
            self.last_error = str(exc)
        except DecodeError as exc:
            self.decode_errors += 1
            self.last_error = str(exc)
        return None


# --------------------------------------------------------------------------- bus load

_CRC15_POLY: Final = 0x4599  # CAN CRC-15: x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1


def _crc15_bits(crc: int, value: int, width: int) -> int:
    """Feed ``width`` bits of ``value``, most significant first, into the CAN CRC-15."""
    for i in range(width - 1, -1, -1):
        top = ((crc >> 14) ^ (value >> i)) & 1
        crc = (crc << 1) & 0x7FFF
        if top:
            crc ^= _CRC15_POLY
    return crc


# Byte-at-a-time CRC table: frame_bits runs for every frame the host sees (bus load).
_CRC15_TABLE: Final = tuple(_crc15_bits(0, i, 8) for i in range(256))


# Bits after the CRC sequence, never stuffed: CRC delimiter 1, ACK slot 1, ACK delimiter 1,
# end of frame 7. Then the intermission between frames, 3 bits, during which no frame starts.
_TAIL_BITS: Final = 10
INTERMISSION_BITS: Final = 3
# An error frame: 6-bit error flag, up to 6 bits of superposed flags, 8-bit delimiter.
ERROR_FRAME_BITS: Final = 20
# Stuffing as a state machine, so that it runs a byte at a time from tables. The state
# after any bit is (value of the last bit, length of its run, 1..4): a fifth equal bit
# brings a stuff bit, which is the first bit of a run of the other value. Packed into
# 0..7 as ``bit * 4 + run - 1``.
_AFTER_IDLE: Final = 4  # the bus idles recessive (1): SOF (0) starts the first run


def _stuff_step(state: int, value: int, width: int) -> tuple[int, int]:
    """Feed ``width`` bits of ``value``, most significant first: (stuff bits, new state)."""
    bit, run, stuffed = state >> 2, (state & 3) + 1, 0
    for i in range(width - 1, -1, -1):
        if (value >> i) & 1 == bit:
            run += 1
            if run == 5:
                stuffed += 1
                bit, run = bit ^ 1, 1
        else:
            bit, run = bit ^ 1, 1
    return stuffed, bit * 4 + run - 1


def _stuff_table(width: int) -> tuple[int, ...]:
    """``[state << width | value]`` -> ``stuff_bits << 3 | new_state``, for every state and value."""
    out = []
    for state in range(8):
        for value in range(1 << width):
            stuffed, new = _stuff_step(state, value, width)
            out.append(stuffed << 3 | new)
    return tuple(out)


_STUFF8: Final = _stuff_table(8)  # a data byte, the CRC's low byte
_STUFF7: Final = _stuff_table(7)  # the CRC's top 7 bits

# (id, extended, rtr, dlc) -> (bits from SOF to DLC, their stuff bits, stuff state after
# them, CRC after them): ids repeat, data does not.
_HEADERS: dict[tuple[int, bool, int, int], tuple[int, int, int, int]] = {}
_MAX_HEADERS: Final = 4096


def _header(arb: int, extended: bool, rtr: int, dlc: int) -> tuple[int, int, int, int]:
    if extended:
        # SOF, base id (11), SRR = 1, IDE = 1, id extension (18), RTR, r1 = 0, r0 = 0, DLC
        head = f"0{arb >> 18:011b}11{arb & 0x3FFFF:018b}{rtr}00{dlc:04b}"
    else:
        # SOF, id (11), RTR, IDE = 0, r0 = 0, DLC
        head = f"0{arb:011b}{rtr}00{dlc:04b}"
    value, width = int(head, 2), len(head)
    stuffed, state = _stuff_step(_AFTER_IDLE, value, width)
    return width, stuffed, state, _crc15_bits(0, value, width)


def frame_bits(frame: can.Message, intermission: bool = True) -> int:
    """Bits a classical CAN frame occupies on the wire, stuff bits included.

    Counts the frame's bit stream (SOF, arbitration, control, data, CRC-15), the stuff
    bit a transmitter inserts after every five equal bits from SOF to the end of the CRC
    sequence, the fixed tail (CRC delimiter, ACK slot and delimiter, EOF) and, with
    ``intermission``, the 3-bit intermission that separates it from the next frame. An
    8-byte standard frame takes 111 to 135 bits with intermission. An error frame counts
    ERROR_FRAME_BITS (+ intermission). CAN FD frames raise ValueError.
    """
    if frame.is_error_frame:
        return ERROR_FRAME_BITS + (INTERMISSION_BITS if intermission else 0)
    if frame.is_fd:
        raise ValueError("frame_bits counts classical CAN frames only, got a CAN FD frame")
    return data_frame_bits(
        frame.arbitration_id, frame.is_extended_id, frame.is_remote_frame, frame.dlc, frame.data, intermission
    )


def data_frame_bits(
    arbitration_id: int,
    is_extended_id: bool,
    is_remote_frame: bool,
    dlc: int,
    data: bytes | bytearray,
    intermission: bool = True,
) -> int:
    """:func:`frame_bits` of a classical data (or remote) frame given by its fields: what a
    record of a frame needs to keep to be sized later. ``data`` beyond ``dlc`` (or 8 bytes)
    is not sent.

    It runs for every frame the host sees (the bus load), so CRC and stuffing go a byte
    at a time through tables; the header's share is cached per id.
    """
    if not 0 <= dlc <= 15:
        raise ValueError(f"dlc must be in [0, 15], got {dlc}")
    rtr = 1 if is_remote_frame else 0
    key = (arbitration_id, is_extended_id, rtr, dlc)
    cached = _HEADERS.get(key)
    if cached is None:
        if len(_HEADERS) >= _MAX_HEADERS:  # a bus full of foreign ids must not grow memory
            _HEADERS.clear()
        cached = _HEADERS[key] = _header(*key)
    bits, stuffed, state, crc = cached
    if not rtr:
        data = data[: min(dlc, 8)]
        bits += 8 * len(data)
        crc_table, stuff8 = _CRC15_TABLE, _STUFF8
        for byte in data:
            crc = ((crc << 8) & 0x7FFF) ^ crc_table[((crc >> 7) ^ byte) & 0xFF]
            e = stuff8[state << 8 | byte]
            stuffed += e >> 3
            state = e & 7
    e = _STUFF7[state << 7 | crc >> 8]
    e = _STUFF8[(e & 7) << 8 | (crc & 0xFF)] + (e & ~7)
    return bits + 15 + (e >> 3) + stuffed + _TAIL_BITS + (INTERMISSION_BITS if intermission else 0)
