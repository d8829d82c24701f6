"""dmadrive.protocol: round trips, agreement with cantools, refusal of bad values, malformed
frames, the bus-load bit count and the position unwrapper."""

from __future__ import annotations

import math

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import firmware_proto
from dmadrive import protocol as P
from dmadrive.errors import UserError

DB = cantools.database.load_file(str(firmware_proto.DBC_PATH))
EXAMPLES = settings(max_examples=150, deadline=None)


def signal(message: str, name: str) -> cantools.database.can.Signal:
    return DB.get_message_by_name(message).get_signal_by_name(name)


def on_grid(message: str, name: str) -> st.SearchStrategy[float]:
    """Values on the signal's resolution grid over its whole DBC range (from cantools)."""
    sig = signal(message, name)
    lo = math.ceil(round((sig.minimum - sig.offset) / sig.scale, 6))
    hi = math.floor(round((sig.maximum - sig.offset) / sig.scale, 6))
    return st.integers(lo, hi).map(lambda raw: raw * sig.scale + sig.offset)


def cantools_bytes(frame_name: str, values: dict[str, float]) -> bytes:
    return bytes(DB.get_message_by_name(frame_name).encode(values, scaling=True, strict=True))


nodes = st.integers(1, 15)
cycles = st.integers(0, P.CYCLE_MODULUS - 1)
statuses = st.integers(0, 15).map(P.FeedbackStatus)
faults = st.integers(0, 255).map(P.Fault)


# --------------------------------------------------------------------------- round trips


@EXAMPLES
@given(cycles)
def test_sync_round_trip_and_cantools(cycle: int) -> None:
    frame = P.encode(P.Sync(cycle))
    assert frame.arbitration_id == 0x010 and not frame.is_extended_id
    assert bytes(frame.data) == cantools_bytes("SYNC", {"Cycle": cycle})
    assert P.decode(frame) == P.Sync(cycle)


@EXAMPLES
@given(cycles, on_grid("COMMAND", "TauSun"), on_grid("COMMAND", "TauRing"))
def test_command_round_trip_and_cantools(cycle: int, tau_sun: float, tau_ring: float) -> None:
    frame = P.encode(P.Command(cycle, tau_sun, tau_ring))
    assert frame.arbitration_id == 0x020 and frame.dlc == 5
    assert bytes(frame.data) == cantools_bytes("COMMAND", {"Cycle": cycle, "TauSun": tau_sun, "TauRing": tau_ring})
    back = P.decode(frame)
    assert isinstance(back, P.Command)
    assert back.cycle == cycle
    assert back.tau_sun_nm == pytest.approx(tau_sun, abs=1e-12)
    assert back.tau_ring_nm == pytest.approx(tau_ring, abs=1e-12)


@EXAMPLES
@given(
    nodes,
    cycles,
    on_grid("FEEDBACK", "Position"),
    on_grid("FEEDBACK", "Velocity"),
    on_grid("FEEDBACK", "Current"),
    statuses,
)
def test_feedback_round_trip_and_cantools(node, cycle, position, velocity, current, status) -> None:  # type: ignore[no-untyped-def]
    frame = P.encode(P.Feedback(node, cycle, position, velocity, current, status))
    assert frame.arbitration_id == 0x030 | node and frame.dlc == 8
    expected = cantools_bytes(
        "FEEDBACK",
        {
            "Cycle": cycle,
            "Position": position,
            "Velocity": velocity,
            "Current": current,
            "StatusEnabled": int(bool(status & P.FeedbackStatus.ENABLED)),
            "StatusFault": int(bool(status & P.FeedbackStatus.FAULT)),
            "StatusCurrentLimited": int(bool(status & P.FeedbackStatus.CURRENT_LIMITED)),
            "StatusCommandMissed": int(bool(status & P.FeedbackStatus.COMMAND_MISSED)),
        },
    )
    assert bytes(frame.data) == expected
    back = P.decode(frame)
    assert isinstance(back, P.Feedback)
    assert (back.node_id, back.cycle, back.status) == (node, cycle, status)
    assert back.position_rad == pytest.approx(position, abs=1e-9)
    assert back.velocity_rad_s == pytest.approx(velocity, abs=1e-9)
    assert back.current_a == pytest.approx(current, abs=1e-9)


@EXAMPLES
@given(nodes, st.sampled_from(P.ControllerState), faults, st.integers(0, 255))
def test_heartbeat_round_trip_and_cantools(node, state, fault, version) -> None:  # type: ignore[no-untyped-def]
    frame = P.encode(P.Heartbeat(node, state, fault, version))
    assert frame.arbitration_id == 0x050 | node
    values: dict[str, float] = {"State": int(state), "ProtocolVersion": version, "FaultReserved": 0}
    for member in P.Fault:
        values["Fault" + "".join(w.capitalize() for w in member.name.split("_"))] = int(bool(fault & member))
    assert bytes(frame.data) == cantools_bytes("HEARTBEAT", values)
    assert P.decode(frame) == P.Heartbeat(node, state, fault, version)


@EXAMPLES
@given(st.integers(0, 15), st.sampled_from(P.StateRequestKind))
def test_state_request_round_trip_including_broadcast(node: int, kind: P.StateRequestKind) -> None:
    frame = P.encode(P.StateRequest(node, kind))
    assert frame.arbitration_id == 0x040 | node
    assert bytes(frame.data) == cantools_bytes("STATE_REQUEST", {"Request": int(kind)})
    assert P.decode(frame) == P.StateRequest(node, kind)


PARAM_SIGNAL = {
    P.Param.WATCHDOG_CYCLES: "WatchdogCycles",
    P.Param.CURRENT_LIMIT_A: "CurrentLimit",
    P.Param.TORQUE_CONSTANT_NM_PER_A: "TorqueConstant",
    P.Param.VELOCITY_LIMIT_RAD_S: "VelocityLimit",
    P.Param.HEARTBEAT_PERIOD_MS: "HeartbeatPeriod",
    P.Param.HOLD_CYCLES: "HoldCycles",
    P.Param.TRIAL_SPEED_LIMIT_RAD_S: "TrialSpeedLimit",
}


@st.composite
def param_values(draw: st.DrawFn) -> tuple[P.Param, float]:
    param = draw(st.sampled_from(P.Param))
    return param, draw(on_grid("PARAM_SET", PARAM_SIGNAL[param]))


@EXAMPLES
@given(nodes, param_values(), st.booleans())
def test_param_messages_round_trip_and_cantools(node: int, pv: tuple[P.Param, float], ok: bool) -> None:
    param, value = pv
    sig = PARAM_SIGNAL[param]
    frame = P.encode(P.ParamSet(node, param, value))
    assert frame.arbitration_id == 0x060 | node
    assert bytes(frame.data) == cantools_bytes("PARAM_SET", {"Param": int(param), sig: value})
    back = P.decode(frame)
    assert isinstance(back, P.ParamSet) and back.param is param
    assert back.value == pytest.approx(value, abs=1e-9)

    frame = P.encode(P.ParamGet(node, param))
    assert frame.arbitration_id == 0x070 | node
    assert P.decode(frame) == P.ParamGet(node, param)

    frame = P.encode(P.ParamReply(node, param, value, ok))
    assert frame.arbitration_id == 0x080 | node
    assert bytes(frame.data) == cantools_bytes(
        "PARAM_REPLY", {"Param": int(param), "Ok": int(ok), "ReplyReserved": 0, sig: value}
    )
    reply = P.decode(frame)
    assert isinstance(reply, P.ParamReply) and (reply.param, reply.ok) == (param, ok)
    assert reply.value == pytest.approx(value, abs=1e-9)


@EXAMPLES
@given(nodes, cycles, st.integers(0, 65535), st.booleans(), st.booleans())
def test_arm_and_arm_reply_round_trip_and_cantools(node: int, cycle: int, after: int, ok: bool, armed: bool) -> None:
    frame = P.encode(P.Arm(node, cycle, after))
    assert frame.arbitration_id == 0x090 | node and frame.dlc == 4
    assert bytes(frame.data) == cantools_bytes("ARM", {"Cycle": cycle, "CutoffAfter": after, "ArmReserved": 0})
    assert P.decode(frame) == P.Arm(node, cycle, after)
    frame = P.encode(P.ArmReply(node, cycle, after, ok, armed))
    assert frame.arbitration_id == 0x0A0 | node
    expected = {"Cycle": cycle, "CutoffAfter": after, "Ok": int(ok), "Armed": int(armed), "ArmReplyReserved": 0}
    assert bytes(frame.data) == cantools_bytes("ARM_REPLY", expected)
    assert P.decode(frame) == P.ArmReply(node, cycle, after, ok, armed)


def test_arm_refuses_a_cut_off_beyond_its_16_bits() -> None:
    with pytest.raises(P.OutOfRange, match=r"ARM\.CutoffAfter"):
        P.encode(P.Arm(1, 0, 65536))


def test_param_range_comes_from_the_dbc() -> None:
    sig = signal("PARAM_SET", "WatchdogCycles")
    assert P.param_range(P.Param.WATCHDOG_CYCLES) == (sig.minimum, sig.maximum, "cycles")
    assert P.param_range(P.Param.WATCHDOG_CYCLES)[0] == 3  # the issue: configurable down to 3


def test_every_dbc_message_is_covered_and_ids_follow_the_priority_order() -> None:
    ids = {m.name: m.frame_id for m in DB.messages}
    assert (
        ids["SYNC"]
        < ids["COMMAND"]
        < ids["FEEDBACK"]
        < min(v for k, v in ids.items() if k not in ("SYNC", "COMMAND", "FEEDBACK"))
    )
    assert P.PROTOCOL_VERSION == DB.dbc.attributes["DmaProtocolVersion"].value >= 1
    assert 2 ** signal("SYNC", "Cycle").length == P.CYCLE_MODULUS
    assert P.frame_id(P.FunctionCode.FEEDBACK, 2) == 0x032


def test_decoded_values_encode_again_at_the_range_edges() -> None:
    # raw * scale may land a few ulp outside the DBC's decimal bound; it must still encode.
    for value in (0.5, -0.5):
        cmd = P.decode(P.encode(P.Command(0, value, -value)))
        assert P.decode(P.encode(cmd)) == cmd
    fb = P.Feedback(1, 0, 131.07175, 1310.71, 16.382, P.FeedbackStatus(0))
    again = P.decode(P.encode(fb))
    assert P.decode(P.encode(again)) == again


def test_hand_checked_command_bytes() -> None:
    # 0.5 N·m / 2e-5 = 25000 = 0x61A8; -0.25 N·m = -12500 = 0xCF2C (two's complement)
    frame = P.encode(P.Command(3, 0.5, -0.25))
    assert bytes(frame.data) == bytes([0x03, 0xA8, 0x61, 0x2C, 0xCF])


# --------------------------------------------------------------------------- refusals


OUT_OF_RANGE = [
    (P.Command(0, 0.50002, 0.0), "COMMAND.TauSun"),
    (P.Command(0, 0.0, -0.50002), "COMMAND.TauRing"),
    (P.Command(P.CYCLE_MODULUS, 0.0, 0.0), "COMMAND.Cycle"),
    (P.Sync(-1), "SYNC.Cycle"),
    (P.Feedback(1, 0, 0.0, 1310.72, 0.0, P.FeedbackStatus(0)), "FEEDBACK.Velocity"),
    (P.Feedback(1, 0, 0.0, 0.0, -16.386, P.FeedbackStatus(0)), "FEEDBACK.Current"),
    (P.ParamSet(1, P.Param.WATCHDOG_CYCLES, 2), "PARAM_SET.WatchdogCycles"),
    (P.ParamSet(1, P.Param.CURRENT_LIMIT_A, 16.001), "PARAM_SET.CurrentLimit"),
    (P.ParamSet(1, P.Param.HEARTBEAT_PERIOD_MS, 5), "PARAM_SET.HeartbeatPeriod"),
    (P.ParamReply(1, P.Param.VELOCITY_LIMIT_RAD_S, 0.5, True), "PARAM_REPLY.VelocityLimit"),
    (P.Heartbeat(1, P.ControllerState.IDLE, P.Fault(0), 256), "HEARTBEAT.ProtocolVersion"),
]


@pytest.mark.parametrize(("msg", "name"), OUT_OF_RANGE)
def test_out_of_range_is_refused_naming_the_signal_and_range(msg: P.Message, name: str) -> None:
    with pytest.raises(P.OutOfRange) as info:
        P.encode(msg)
    text = str(info.value)
    assert text.startswith(name + ": must be in [")
    assert info.value.signal == name
    assert isinstance(info.value, UserError)
    with pytest.raises(P.OutOfRange):
        P.check_range(msg)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_torque_is_refused(bad: float) -> None:
    with pytest.raises(P.OutOfRange, match=r"COMMAND\.TauSun"):
        P.encode(P.Command(0, bad, 0.0))
    with pytest.raises(P.OutOfRange, match=r"FEEDBACK\.Position"):
        P.encode(P.Feedback(1, 0, bad, 0.0, 0.0, P.FeedbackStatus(0)))


def test_bad_node_ids_and_fractional_counts_are_refused() -> None:
    with pytest.raises(P.EncodeError, match="node_id"):
        P.encode(P.Feedback(0, 0, 0.0, 0.0, 0.0, P.FeedbackStatus(0)))
    with pytest.raises(P.EncodeError, match="node_id"):
        P.encode(P.ParamGet(16, P.Param.WATCHDOG_CYCLES))
    with pytest.raises(P.EncodeError, match="whole number"):
        P.encode(P.ParamSet(1, P.Param.WATCHDOG_CYCLES, 20.5))
    with pytest.raises(TypeError, match="not a dmadrive message"):
        P.encode("SYNC")  # type: ignore[arg-type]


@EXAMPLES
@given(st.floats(-1e6, 1e6))
def test_position_wraps_instead_of_refusing(position: float) -> None:
    back = P.decode(P.encode(P.Feedback(1, 0, position, 0.0, 0.0, P.FeedbackStatus(0))))
    assert isinstance(back, P.Feedback)
    expected = P.wrap_position_rad(position)
    # compare on the circle: a value half a step below +P/2 may round to -P/2
    diff = (
        back.position_rad - expected + P.POSITION_PERIOD_RAD / 2
    ) % P.POSITION_PERIOD_RAD - P.POSITION_PERIOD_RAD / 2
    assert abs(diff) <= 0.000125 + 1e-9
    assert -P.POSITION_PERIOD_RAD / 2 <= back.position_rad < P.POSITION_PERIOD_RAD / 2


# --------------------------------------------------------------------------- malformed frames


def raw_frame(arbitration_id: int, data: bytes, **kw: object) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False, **kw)  # type: ignore[arg-type]


MALFORMED = [
    (raw_frame(0x020, bytes(4)), P.DecodeError, "COMMAND: length must be 5"),
    (raw_frame(0x031, bytes(7)), P.DecodeError, "FEEDBACK: length must be 8"),
    (raw_frame(0x010, b""), P.DecodeError, "SYNC: length"),
    (raw_frame(0x011, bytes(1)), P.UnknownId, "0x011"),
    (raw_frame(0x030, bytes(8)), P.UnknownId, "0x030"),  # feedback from node 0 does not exist
    (raw_frame(0x7FF, bytes(8)), P.UnknownId, "0x7FF"),
    (can.Message(arbitration_id=0x020, data=bytes(5), is_extended_id=True), P.UnknownId, "11-bit"),
    (raw_frame(0x020, b"", is_remote_frame=True, dlc=5), P.UnknownId, "11-bit"),
    (raw_frame(0x051, bytes([7, 0, 0, 1])), P.DecodeError, "HEARTBEAT.State: invalid value 7"),
    (raw_frame(0x041, bytes([0])), P.DecodeError, "STATE_REQUEST.Request: invalid value 0"),
    (raw_frame(0x061, bytes([9, 1, 0, 0])), P.DecodeError, "PARAM_SET.Param: invalid value 9"),
    (raw_frame(0x071, bytes([0])), P.DecodeError, "PARAM_GET.Param: invalid value 0"),
]


@pytest.mark.parametrize(("frame", "error", "text"), MALFORMED)
def test_malformed_frames_raise_decode_error(frame: can.Message, error: type[Exception], text: str) -> None:
    with pytest.raises(error, match=text.replace("[", r"\[")):
        P.decode(frame)


def test_decoder_counts_and_never_raises() -> None:
    decoder = P.Decoder()
    good = P.encode(P.Sync(1))
    for frame, _, _ in MALFORMED:
        assert decoder.decode(frame) is None
    assert decoder.decode(good) == P.Sync(1)
    unknown = sum(1 for _, err, _ in MALFORMED if err is P.UnknownId)
    assert decoder.unknown_ids == unknown
    assert decoder.decode_errors == len(MALFORMED) - unknown
    assert decoder.frames == len(MALFORMED) + 1
    assert decoder.last_error is not None


def test_decode_does_not_range_check_but_check_range_does() -> None:
    # 30000 * 2e-5 = 0.6 N·m fits the 16 bits but not the DBC range: the firmware decides.
    frame = raw_frame(0x020, bytes([0]) + (30000).to_bytes(2, "little", signed=True) + bytes(2))
    cmd = P.decode(frame)
    assert isinstance(cmd, P.Command) and cmd.tau_sun_nm == pytest.approx(0.6)
    with pytest.raises(P.OutOfRange, match=r"COMMAND\.TauSun"):
        P.check_range(cmd)


# --------------------------------------------------------------------------- frame_bits


def reference_frame_bits(frame: can.Message) -> int:
    """Bit-by-bit model of ISO 11898-1 classical frames, independent of protocol.py."""
    arb, dlc = frame.arbitration_id, frame.dlc
    rtr = int(frame.is_remote_frame)

    def bits(value: int, width: int) -> list[int]:
        return [int(c) for c in format(value, f"0{width}b")]

    if frame.is_extended_id:
        stream = [0, *bits(arb >> 18, 11), 1, 1, *bits(arb & 0x3FFFF, 18), rtr, 0, 0]
    else:
        stream = [0, *bits(arb, 11), rtr, 0, 0]
    stream += bits(dlc, 4)
    if not rtr:
        for byte in frame.data:
            stream += bits(byte, 8)
    # CRC as polynomial division of the stream times x^15 by the CAN generator
    poly = 0xC599  # x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1, with the x^15 term
    rem = int("".join(map(str, stream)), 2) << 15
    for shift in range(rem.bit_length() - 16, -1, -1):
        if rem >> (shift + 15) & 1:
            rem ^= poly << shift
    stream += bits(rem, 15)
    out: list[int] = []
    run = 0
    for bit in stream:
        run = run + 1 if out and out[-1] == bit else 1
        out.append(bit)
        if run == 5:
            out.append(1 - bit)
            run = 1
    return len(out) + 10 + 3


frames = st.builds(
    lambda arb, ext, data: can.Message(arbitration_id=arb if ext else arb & 0x7FF, data=data, is_extended_id=ext),
    st.integers(0, 0x1FFFFFFF),
    st.booleans(),
    st.binary(max_size=8) | st.lists(st.sampled_from([0x00, 0xFF, 0x0F, 0xF0, 0x1F, 0xF8]), max_size=8).map(bytes),
)


@settings(max_examples=400, deadline=None)
@given(frames)
def test_frame_bits_matches_a_bit_level_reference(frame: can.Message) -> None:
    bits = P.frame_bits(frame)
    assert bits == reference_frame_bits(frame)
    n = len(frame.data)
    if not frame.is_extended_id:
        # unstuffed length and the worst case of Davis et al. (2007) for standard frames
        assert 47 + 8 * n <= bits <= 47 + 8 * n + (34 + 8 * n - 1) // 4
    assert P.frame_bits(frame, intermission=False) == bits - 3


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 0x1FFFFFFF), st.booleans(), st.integers(0, 8))
def test_frame_bits_of_remote_frames_match_the_reference(arb: int, ext: bool, dlc: int) -> None:
    frame = can.Message(arbitration_id=arb if ext else arb & 0x7FF, is_extended_id=ext, is_remote_frame=True, dlc=dlc)
    assert P.frame_bits(frame) == reference_frame_bits(frame)


def test_frame_bits_known_cases() -> None:
    assert (
        P.frame_bits(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False, dlc=0, is_remote_frame=True))
        >= 47
    )
    assert P.frame_bits(can.Message(is_error_frame=True)) == P.ERROR_FRAME_BITS + 3
    with pytest.raises(ValueError, match="classical"):
        P.frame_bits(can.Message(arbitration_id=1, data=bytes(12), is_fd=True, is_extended_id=False))


@settings(max_examples=200, deadline=None)
@given(
    cycles,
    on_grid("COMMAND", "TauSun"),
    on_grid("COMMAND", "TauRing"),
    st.lists(
        st.tuples(
            on_grid("FEEDBACK", "Position"), on_grid("FEEDBACK", "Velocity"), on_grid("FEEDBACK", "Current"), statuses
        ),
        min_size=2,
        max_size=2,
    ),
)
def test_one_kilohertz_cycle_uses_under_half_the_bus(cycle, tau_sun, tau_ring, feedbacks) -> None:  # type: ignore[no-untyped-def]
    frames_ = [P.encode(P.Sync(cycle)), P.encode(P.Command(cycle, tau_sun, tau_ring))]
    frames_ += [P.encode(P.Feedback(node, cycle, *fb)) for node, fb in zip((1, 2), feedbacks, strict=True)]
    bits_per_cycle = sum(P.frame_bits(f) for f in frames_)
    assert bits_per_cycle * 1000 < 0.5 * 1_000_000


# --------------------------------------------------------------------------- wrap helpers


@EXAMPLES
@given(st.floats(-500.0, 500.0), st.lists(st.floats(-130.0, 130.0), max_size=60))
def test_position_unwrapper_recovers_the_continuous_position(start: float, steps: list[float]) -> None:
    unwrap = P.PositionUnwrapper()
    position = start
    assert unwrap.update(P.wrap_position_rad(position)) == pytest.approx(P.wrap_position_rad(start), abs=1e-6)
    offset = P.wrap_position_rad(start) - start  # the first sample defines the origin's turn
    for step in steps:
        position += step
        assert unwrap.update(P.wrap_position_rad(position)) == pytest.approx(position + offset, abs=1e-6)


def test_cycle_delta_wraps() -> None:
    assert P.cycle_delta(0, P.CYCLE_MODULUS - 1) == 1
    assert P.cycle_delta(P.CYCLE_MODULUS - 1, 0) == -1
    assert P.cycle_delta(5, 5) == 0
    assert P.cycle_delta(130, 0) == 130 - P.CYCLE_MODULUS
