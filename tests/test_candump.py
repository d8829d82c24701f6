"""The candump -L log: exact line text, round trips, truncated files, the flusher."""

from __future__ import annotations

import time
from pathlib import Path

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmadrive.candump import CandumpFormatError, CandumpWriter, format_candump_line, read_candump


def _msg(can_id: int, data: bytes = b"", ts: float = 1699999999.123456, **kw: object) -> can.Message:
    kw.setdefault("is_extended_id", False)
    return can.Message(timestamp=ts, arbitration_id=can_id, data=data, **kw)  # type: ignore[arg-type]


def _same(a: can.Message, b: can.Message) -> None:
    assert round(a.timestamp * 1e6) == round(b.timestamp * 1e6)
    assert (a.arbitration_id, a.is_extended_id, a.is_remote_frame, a.is_error_frame, a.dlc, bytes(a.data)) == (
        b.arbitration_id,
        b.is_extended_id,
        b.is_remote_frame,
        b.is_error_frame,
        b.dlc,
        bytes(b.data),
    )


def test_exact_text_of_one_line(tmp_path: Path) -> None:
    path = tmp_path / "can.log"
    with CandumpWriter(path) as log:
        log.write(_msg(0x123, bytes.fromhex("DEADBEEF")))
    assert path.read_text() == "(1699999999.123456) can0 123#DEADBEEF\n"


@pytest.mark.parametrize(
    ("frame", "text"),
    [
        (_msg(0x7FF, ts=1.5), "(0000000001.500000) can0 7FF#"),
        (_msg(0x12345678, b"\x01\x02", is_extended_id=True), "(1699999999.123456) can0 12345678#0102"),
        (_msg(0x001, b"", is_extended_id=True), "(1699999999.123456) can0 00000001#"),
        (_msg(0x123, is_remote_frame=True, dlc=4), "(1699999999.123456) can0 123#R4"),
        (_msg(0x123, is_remote_frame=True, dlc=0), "(1699999999.123456) can0 123#R"),
        (_msg(0x004, bytes(8), is_error_frame=True), "(1699999999.123456) can0 20000004#0000000000000000"),
        (_msg(0x123, b"\xaa", is_fd=True, bitrate_switch=True), "(1699999999.123456) can0 123##1AA"),
        # integer microseconds first: 0.9999996 s carries into the seconds
        (_msg(0x010, ts=0.9999996), "(0000000001.000000) can0 010#"),
    ],
)
def test_line_format_matches_candump(frame: can.Message, text: str) -> None:
    assert format_candump_line(frame) == text + "\n"


def test_channel_is_the_writers(tmp_path: Path) -> None:
    path = tmp_path / "can.log"
    with CandumpWriter(path, channel="vcan0") as log:
        log.write(can.Message(timestamp=2.0, arbitration_id=0x42, is_extended_id=False, channel="virtual_bus"))
    assert path.read_text() == "(0000000002.000000) vcan0 042#\n"


def test_round_trip_standard_frames_dlc_0_to_8(tmp_path: Path) -> None:
    path = tmp_path / "can.log"
    sent = [
        _msg(0x100 + dlc, bytes(range(0xF0, 0xF0 + dlc)), ts=1699999999.0 + dlc * 0.000001 + dlc * 0.25)
        for dlc in range(9)
    ]
    with CandumpWriter(path) as log:
        for frame in sent:
            log.write(frame)
        assert log.frames_written == 9
    got = read_candump(path)
    assert got.truncated_lines == 0
    assert len(got) == 9
    for a, b in zip(sent, got, strict=True):
        _same(a, b)
        assert b.channel == "can0"


frames = st.builds(
    lambda can_id, data, us: _msg(can_id, data, ts=us / 1e6),
    st.integers(0, 0x7FF),
    st.binary(min_size=0, max_size=8),
    st.integers(0, 4_000_000_000 * 1_000_000),
)


@settings(max_examples=200, deadline=None)
@given(frame=frames)
def test_any_standard_frame_round_trips_to_the_microsecond(
    frame: can.Message, tmp_path_factory: pytest.TempPathFactory
) -> None:
    path = tmp_path_factory.mktemp("rt") / "can.log"
    with CandumpWriter(path) as log:
        log.write(frame)
    (got,) = read_candump(path)
    _same(frame, got)


def test_other_kinds_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "can.log"
    sent = [
        _msg(0x1ABCDEF0, b"\x01", is_extended_id=True),
        _msg(0x321, is_remote_frame=True, dlc=3),
        _msg(0x040, bytes([0, 0, 0, 0, 0, 0, 1, 2]), is_error_frame=True),
    ]
    with CandumpWriter(path) as log:
        for frame in sent:
            log.write(frame)
    got = read_candump(path)
    for a, b in zip(sent, got, strict=True):
        _same(a, b)


def test_truncated_last_line_is_counted_not_raised(tmp_path: Path) -> None:
    path = tmp_path / "can.log"
    with CandumpWriter(path) as log:
        for i in range(5):
            log.write(_msg(0x200 + i, b"\x11\x22\x33\x44", ts=10.0 + i))
    whole = path.read_bytes()
    # Cut inside the last frame's data: the remainder would parse as a shorter frame.
    path.write_bytes(whole[:-4])
    got = read_candump(path)
    assert len(got) == 4
    assert got.truncated_lines == 1
    assert [f.arbitration_id for f in got] == [0x200, 0x201, 0x202, 0x203]
    # Cut right after a newline: nothing is truncated.
    cut = whole.rindex(b"\n", 0, len(whole) - 1) + 1
    path.write_bytes(whole[:cut])
    got = read_candump(path)
    assert (len(got), got.truncated_lines) == (4, 0)


def test_bad_middle_line_names_file_and_line(tmp_path: Path) -> None:
    path = tmp_path / "can.log"
    path.write_text("(1.000000) can0 123#00\n(2.000000) can0 12#00\n(3.000000) can0 123#00\n")
    with pytest.raises(CandumpFormatError, match=r"can\.log:2:"):
        read_candump(path)


def test_reads_python_can_canutils_output_and_python_can_reads_ours(tmp_path: Path) -> None:
    theirs = tmp_path / "theirs.log"
    with can.CanutilsLogWriter(theirs, channel="can0") as writer:
        writer.on_message_received(_msg(0x123, b"\x01\x02", ts=5.25))
        writer.on_message_received(_msg(0x12345, b"", ts=6.5, is_extended_id=True))
    got = read_candump(theirs)
    assert [(f.arbitration_id, f.is_extended_id, bytes(f.data)) for f in got] == [
        (0x123, False, b"\x01\x02"),
        (0x12345, True, b""),
    ]
    ours = tmp_path / "ours.log"
    with CandumpWriter(ours) as log:
        log.write(_msg(0x7AB, b"\xfe", ts=7.000001))
    (back,) = list(can.CanutilsLogReader(ours))
    _same(_msg(0x7AB, b"\xfe", ts=7.000001), back)


def test_background_flush_puts_lines_on_disk_without_flush_or_close(tmp_path: Path) -> None:
    path = tmp_path / "can.log"
    log = CandumpWriter(path, flush_period_s=0.05)
    try:
        log.write(_msg(0x123, b"\x01"))
        deadline = time.monotonic() + 10.0
        while not path.read_text() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert path.read_text() == "(1699999999.123456) can0 123#01\n"
    finally:
        log.close()


def test_bad_input_is_named(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="0x800"):
        format_candump_line(_msg(0x800))
    with pytest.raises(ValueError, match=">= 0"):
        format_candump_line(_msg(0x1, ts=-1.0))
    with pytest.raises(ValueError, match="channel"):
        CandumpWriter(tmp_path / "x.log", channel="can 0")
    log = CandumpWriter(tmp_path / "y.log")
    log.close()
    log.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        log.write(_msg(0x1))
