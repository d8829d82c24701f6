"""The sans-IO half of the socketcand server, checked against python-can's own client
parser and formatter so both sides of the wire agree without a socket."""

from __future__ import annotations

import can
import pytest
from can.interfaces.socketcand.socketcand import (
    convert_ascii_message_to_can_message,
    convert_can_message_to_ascii_message,
)
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_backend.socketcand import (
    Close,
    Command,
    CommandSplitter,
    FrameReceived,
    Garbage,
    Malformed,
    ModeChanged,
    Reply,
    SocketcandSession,
    encode_frame,
)


def _msg(can_id: int, data: bytes = b"", ext: bool = False, **kw: object) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=ext, **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("frame", "ts", "text"),
    [
        (_msg(0x123, bytes.fromhex("DEADBEEF")), 1699999999.123456, "< frame 123 1699999999.123456 DEADBEEF >"),
        (_msg(0x123), 23.4242421, "< frame 123 23.424242  >"),  # no data: two spaces, as socketcand
        (_msg(0x1ABCDEF0, b"\x01", ext=True), 0.0, "< frame 1ABCDEF0 0.000000 01 >"),
        (_msg(0x12, ext=True), 1.9999999, "< frame 00000012 2.000000  >"),
        (_msg(0x123, is_remote_frame=True, dlc=4), 1.0, "< rtr 123 1.000000 4 >"),
        (can.Message(arbitration_id=0x4, is_error_frame=True, data=bytes(8)), 1.0, "< error 004 1.000000 >"),
    ],
)
def test_encode_frame_exact_text(frame: can.Message, ts: float, text: str) -> None:
    assert encode_frame(frame, ts) == text.encode()


def test_encode_frame_refuses_what_raw_mode_cannot_carry() -> None:
    with pytest.raises(ValueError, match="CAN FD"):
        encode_frame(can.Message(arbitration_id=1, is_fd=True, data=bytes(12), is_extended_id=False), 0.0)
    with pytest.raises(ValueError, match="0x800"):
        encode_frame(_msg(0x800), 0.0)
    with pytest.raises(ValueError, match=">= 0"):
        encode_frame(_msg(0x1), -1.0)


ids = st.one_of(
    st.tuples(st.integers(0, 0x7FF), st.just(False)),
    st.tuples(st.integers(0, 0x1FFFFFFF), st.just(True)),
)


@settings(max_examples=300, deadline=None)
@given(ident=ids, data=st.binary(max_size=8), us=st.integers(0, 4_000_000_000 * 1_000_000))
def test_python_can_client_parses_what_we_encode(ident: tuple[int, bool], data: bytes, us: int) -> None:
    can_id, ext = ident
    parsed = convert_ascii_message_to_can_message(encode_frame(_msg(can_id, data, ext), us / 1e6).decode())
    assert parsed is not None
    assert (parsed.arbitration_id, parsed.is_extended_id, bytes(parsed.data), parsed.dlc) == (
        can_id,
        ext,
        data,
        len(data),
    )
    assert round(parsed.timestamp * 1e6) == us


def _raw_session() -> SocketcandSession:
    session = SocketcandSession("can0")
    assert session.receive(b"< open can0 >", 0.0) == [Reply(b"< ok >")]
    assert session.receive(b"< rawmode >", 0.0) == [Reply(b"< ok >"), ModeChanged(raw=True)]
    return session


@settings(max_examples=300, deadline=None)
@given(ident=ids, data=st.binary(max_size=8))
def test_we_parse_what_python_can_client_sends(ident: tuple[int, bool], data: bytes) -> None:
    can_id, ext = ident
    session = _raw_session()
    text = convert_can_message_to_ascii_message(_msg(can_id, data, ext))
    (event,) = session.receive(text.encode(), 12.5)
    assert isinstance(event, FrameReceived)
    frame = event.frame
    assert (frame.arbitration_id, frame.is_extended_id, bytes(frame.data), frame.dlc) == (can_id, ext, data, len(data))
    assert (frame.timestamp, frame.channel, frame.is_rx) == (12.5, "can0", True)


def test_handshake_and_modes() -> None:
    session = SocketcandSession("can0")
    assert session.greeting() == b"< hi >"
    assert session.state == SocketcandSession.NO_BUS
    session.receive(b"< open can0 >", 0.0)
    assert session.state == SocketcandSession.BCM
    assert session.receive(b"< echo >", 0.0) == [Reply(b"< echo >")]
    session.receive(b"< rawmode >", 0.0)
    assert session.state == SocketcandSession.RAW
    assert session.receive(b"< rawmode >", 0.0) == [Reply(b"< ok >")]  # no mode change
    assert session.receive(b"< bcmmode >", 0.0) == [Reply(b"< ok >"), ModeChanged(raw=False)]
    # send works in BCM mode too, as in socketcand
    (event,) = session.receive(b"< sendrtr 7FF 3 >", 1.0)
    assert isinstance(event, FrameReceived)
    assert (event.frame.is_remote_frame, event.frame.dlc, event.frame.arbitration_id) == (True, 3, 0x7FF)


def test_wrong_bus_is_refused_and_closed() -> None:
    session = SocketcandSession("can0")
    events = session.receive(b"< open can1 >< rawmode >", 0.0)
    assert events[1] == Reply(b"< error could not open bus >")
    assert isinstance(events[2], Close)
    assert len(events) == 3  # nothing after the close is processed


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        (b"< send 123 2 01 >", "length 2 but 1 data bytes"),
        (b"< send 123 9 0 0 0 0 0 0 0 0 0 >", "not 0..8"),
        (b"< send 800 0 >", "out of range"),
        (b"< send 1 1 zz >", "not hex"),
        (b"< send 1 1 123 >", "not hex"),
        (b"< send xyz 0 >", "not hex"),
        (b"< send 123 >", "expected ID LEN"),
        (b"< sendrtr 123 1 05 >", "no data"),
        (b"< subscribe 0 0 123 >", "unknown command"),
        (b"< >", "empty command"),
        (b"hello\n", "expected < command >"),
    ],
)
def test_malformed_commands_get_an_error_and_keep_the_session(text: bytes, reason: str) -> None:
    session = _raw_session()
    events = session.receive(text, 0.0)
    assert len(events) == 2
    malformed, reply = events
    assert isinstance(malformed, Malformed) and reason in malformed.reason
    assert isinstance(reply, Reply) and reply.data.startswith(b"< error ") and reply.data.endswith(b" >")
    assert session.state == SocketcandSession.RAW
    (ok,) = session.receive(b"< send 123 1 ff >", 0.0)
    assert isinstance(ok, FrameReceived)


def test_commands_before_open_are_malformed() -> None:
    session = SocketcandSession("can0")
    events = session.receive(b"< rawmode >", 0.0)
    assert isinstance(events[0], Malformed) and events[0].reason == "unknown command"
    assert session.state == SocketcandSession.NO_BUS


def test_splitter_reassembles_split_and_coalesced_messages() -> None:
    splitter = CommandSplitter()
    assert splitter.feed(b"< se") == []
    assert splitter.feed(b"nd 123 0  >< echo") == [Command("< send 123 0  >")]
    assert splitter.feed(b" >\n  < rawmode >") == [Command("< echo >"), Command("< rawmode >")]


def test_splitter_reports_garbage_and_unclosed_openings() -> None:
    splitter = CommandSplitter(max_chars=20)
    assert splitter.feed(b"junk < echo >") == [Garbage("junk"), Command("< echo >")]
    assert splitter.feed(b"< never closed < echo >") == [Garbage("< never closed"), Command("< echo >")]
    assert splitter.feed(b"<" + b"x" * 30) == [Garbage("<" + "x" * 30)]
    assert splitter.feed(b"< echo >") == [Command("< echo >")]  # nothing left over
    assert splitter.feed(b"\xff\xfe") == [Garbage("\ufffd\ufffd")]
