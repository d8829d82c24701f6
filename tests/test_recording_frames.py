"""The recorder's can.log line for each kind of frame is format_candump_line's."""

from __future__ import annotations

import json
import random
from pathlib import Path

import can

from dmadrive.candump import format_candump_line
from dmadrive.mcap_log import read_mcap
from dmadrive.recording import TrialRecorder


def _frames() -> list[can.Message]:
    rng = random.Random(3)
    frames = [
        # the trial's kind (the recorder's fast path), at the edges of id, time and length
        can.Message(timestamp=0.0, arbitration_id=0x000, is_extended_id=False, data=b""),
        can.Message(timestamp=0.9999996, arbitration_id=0x7FF, is_extended_id=False, data=bytes(range(8))),
        can.Message(timestamp=123456.789012, arbitration_id=0x181, is_extended_id=False, data=b"\xab\x0c"),
        # the others (format_candump_fields)
        can.Message(timestamp=1.5, arbitration_id=0x1ABCDE0, is_extended_id=True, data=b"\x01"),
        can.Message(timestamp=1.5, arbitration_id=0x20, is_extended_id=False, is_remote_frame=True, dlc=4),
        can.Message(timestamp=1.5, arbitration_id=0x4, is_error_frame=True, data=bytes(8)),
        can.Message(
            timestamp=1.5,
            arbitration_id=0x123,
            is_extended_id=False,
            is_fd=True,
            bitrate_switch=True,
            data=bytes(range(12)),
        ),
    ]
    for _ in range(200):
        n = rng.randrange(9)
        frames.append(
            can.Message(
                timestamp=rng.uniform(0.0, 5000.0),
                arbitration_id=rng.randrange(0x800),
                is_extended_id=False,
                data=bytes(rng.randrange(256) for _ in range(n)),
            )
        )
    return frames


def test_can_log_lines_are_candump_lines_for_every_kind_of_frame(tmp_path: Path) -> None:
    frames = _frames()
    rec = TrialRecorder(tmp_path, channel="bench0")
    for i, frame in enumerate(frames):
        rec.tap(frame, outgoing=bool(i % 2))
    stats = rec.close()
    assert stats["frames"] == len(frames) and stats["error"] is None
    lines = (tmp_path / "can.log").read_text().splitlines(keepends=True)
    assert lines == [format_candump_line(f, "bench0") for f in frames]
    content = read_mcap(tmp_path / "trial.mcap")
    data = [json.loads(m.data)["data"] for m in content.messages]
    assert data == [bytes(f.data).hex() for f in frames]


def test_a_frame_candump_cannot_print_is_left_out_of_can_log_only(tmp_path: Path) -> None:
    rec = TrialRecorder(tmp_path)
    rec.tap(can.Message(timestamp=-1.0, arbitration_id=0x10, is_extended_id=False, data=b"\x01"), outgoing=False)
    rec.tap(can.Message(timestamp=2.0, arbitration_id=0x10, is_extended_id=False, data=b"\x02"), outgoing=False)
    rec.close()
    assert (tmp_path / "can.log").read_text() == "(0000000002.000000) can0 010#02\n"
    assert len(read_mcap(tmp_path / "trial.mcap").messages) == 2
