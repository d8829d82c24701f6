"""dmadrive.protocol's fast path for SYNC, COMMAND and FEEDBACK against its generic codec.

The fast path must be invisible: for any message, well-formed or not (out of range, NaN,
infinite, not a number, a float where an int is due, a bad node id), it gives the same
frame byte for byte, or raises the same error with the same text; for any frame, well-formed
or not (any payload, any length), it decodes the same message or raises the same error.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmadrive import protocol as P

EXAMPLES = settings(max_examples=400, deadline=None)

FRAME_SLOTS = (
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
)


def _outcome(fn: Callable[[], Any]) -> tuple[str, Any]:
    """What a call did: ("frame", its attributes), ("message", type and repr) or ("error", type and text)."""
    try:
        out = fn()
    except Exception as exc:
        return "error", (type(exc), str(exc))
    if isinstance(out, can.Message):
        return "frame", tuple(bytes(out.data) if s == "data" else getattr(out, s) for s in FRAME_SLOTS)
    return "message", (type(out), repr(out))  # repr: tells -0.0 from 0.0


def _edges(message: str, signal: str) -> list[float]:
    """The signal's range ends, half a step and one step beyond, and one ulp either side."""
    lo, hi, _ = P.signal_range(message, signal)
    step = P.database().get_message_by_name(message).get_signal_by_name(signal).scale
    out = []
    for x in (lo, hi):
        out += [
            x,
            math.nextafter(x, -math.inf),
            math.nextafter(x, math.inf),
            x - 0.5 * step,
            x + 0.5 * step,
            x - step,
            x + step,
        ]
    return out


def values(message: str, signal: str) -> st.SearchStrategy[Any]:
    """Anything a caller might pass as a signal value: in range, at and past the edges,
    huge, NaN, ±inf, ints, bools, and things that are not numbers at all."""
    lo, hi, _ = P.signal_range(message, signal)
    span = hi - lo
    return st.one_of(
        st.floats(lo, hi),
        st.floats(lo - span, hi + span),
        st.sampled_from(_edges(message, signal)),
        st.floats(allow_nan=True, allow_infinity=True),
        st.sampled_from([math.nan, math.inf, -math.inf, -0.0, 0.0]),
        st.integers(-(1 << 70), 1 << 70),
        st.booleans(),
        st.sampled_from([None, "0.1", b"\x00", 1j]),
    )


counts = st.one_of(st.integers(-300, 600), st.sampled_from([0.0, 3.0, 3.5, 255.0, 256.0, math.nan, True, None, "1"]))
node_ids = st.one_of(st.integers(-2, 20), st.sampled_from([True, 1.0, None]))
statuses = st.one_of(st.integers(0, 15).map(P.FeedbackStatus), st.integers(-64, 64), st.sampled_from([None, 1.5]))


def test_the_per_cycle_messages_are_on_the_fast_path() -> None:
    # If this fails after a DBC change, the fast functions no longer match the layout and
    # the message fell back to the generic codec: correct, but slow. Update the fast path.
    assert {"SYNC", "COMMAND", "FEEDBACK"} == P.FAST_PATH
    assert P._ENCODERS[P.Command] is not P._GENERIC_ENCODERS[P.Command]


@EXAMPLES
@given(counts)
def test_sync_encode_matches_the_generic_path(cycle: Any) -> None:
    msg = P.Sync(cycle)
    assert _outcome(lambda: P.encode(msg)) == _outcome(lambda: P._encode_generic(msg))


@EXAMPLES
@given(counts, values("COMMAND", "TauSun"), values("COMMAND", "TauRing"))
def test_command_encode_matches_the_generic_path(cycle: Any, tau_sun: Any, tau_ring: Any) -> None:
    msg = P.Command(cycle, tau_sun, tau_ring)
    fast, generic = _outcome(lambda: P.encode(msg)), _outcome(lambda: P._encode_generic(msg))
    assert fast == generic


@EXAMPLES
@given(
    node_ids,
    counts,
    values("FEEDBACK", "Position"),
    values("FEEDBACK", "Velocity"),
    values("FEEDBACK", "Current"),
    statuses,
)
def test_feedback_encode_matches_the_generic_path(
    node: Any, cycle: Any, pos: Any, vel: Any, cur: Any, status: Any
) -> None:
    msg = P.Feedback(node, cycle, pos, vel, cur, status)
    assert _outcome(lambda: P.encode(msg)) == _outcome(lambda: P._encode_generic(msg))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 0.51, -0.5000101])
def test_fast_command_refuses_what_the_generic_path_refuses(bad: float) -> None:
    # spelled out besides the property test: a non-finite or out-of-range torque is an error
    # naming the signal, never a clipped or zero frame
    with pytest.raises(P.OutOfRange) as info:
        P.encode(P.Command(1, bad, 0.0))
    assert info.value.signal == "COMMAND.TauSun"


frame_ids = st.one_of(
    st.sampled_from([0x010, 0x020]),
    st.integers(1, P.MAX_NODE_ID).map(lambda n: 0x030 | n),
    st.just(0x030),  # FEEDBACK at node 0: not in the id map
)


@EXAMPLES
@given(frame_ids, st.binary(min_size=0, max_size=8), st.integers(0, 9), st.booleans())
def test_decode_matches_the_generic_path(arbitration_id: int, data: bytes, dlc_delta: int, dlc_from_data: bool) -> None:
    dlc = len(data) if dlc_from_data else dlc_delta
    frame = can.Message(arbitration_id=arbitration_id, data=data, dlc=dlc, is_extended_id=False)
    assert _outcome(lambda: P.decode(frame)) == _outcome(lambda: P._decode_generic(frame))


@EXAMPLES
@given(st.sampled_from([0x010, 0x020, 0x031]), st.binary(min_size=8, max_size=8))
def test_every_payload_decodes_like_the_generic_path(arbitration_id: int, word: bytes) -> None:
    length = {0x010: 1, 0x020: 5, 0x031: 8}[arbitration_id]
    frame = can.Message(arbitration_id=arbitration_id, data=word[:length], is_extended_id=False)
    fast = P.decode(frame)
    assert repr(fast) == repr(P._decode_generic(frame))
    # and what was decoded encodes back to the same bytes when in range (both paths agree on that too)
    assert _outcome(lambda: P.encode(fast)) == _outcome(lambda: P._encode_generic(fast))
