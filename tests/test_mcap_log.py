"""McapLog's message fast path writes what the mcap library's Writer.add_message writes."""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from dmadrive import mcap_log
from dmadrive.channels import CHANNELS
from dmadrive.mcap_log import McapLog, read_mcap


def _write(path: Path, fast: bool, messages: list[tuple[str, int, int, bytes, int]]) -> bytes:
    log = McapLog(path, CHANNELS.values(), metadata={"trial": "x"})
    assert log._fast is not None, "mcap 1.x: the fast path must be in use"
    if not fast:
        log._fast = None  # every message through Writer.add_message
    for i, (topic, log_ns, pub_ns, data, seq) in enumerate(messages):
        log.write(topic, log_ns, pub_ns, data, seq)
        if i % 997 == 996:
            log.flush()  # a chunk closed by a flush, as the recorder's timer does
    log.close()
    return path.read_bytes()


def _messages(n: int) -> list[tuple[str, int, int, bytes, int]]:
    rng = random.Random(7)
    topics = list(CHANNELS)
    out = []
    t_ns = 5_000_000
    for i in range(n):
        # times mostly rising, sometimes back in time (a frame stamped before the cycle's
        # SYNC): the statistics' and chunks' start/end times must follow both ways
        t_ns += rng.choice((0, 250_000, 1_000_000)) if rng.random() > 0.05 else -3_000_000
        body = f'{{"i":{i},"pad":"{"x" * rng.randrange(0, 300)}"}}'.encode()
        out.append((rng.choice(topics), max(t_ns, 0), 1_700_000_000_000_000_000 + i, body, rng.randrange(0, 3)))
    return out


@pytest.mark.parametrize("n", [0, 1, 5000])
def test_fast_path_file_is_byte_identical_to_the_library_s(tmp_path: Path, n: int) -> None:
    # 5000 messages of up to ~330 bytes cross the 64 KiB chunk size many times
    messages = _messages(n)
    fast = _write(tmp_path / "fast.mcap", True, messages)
    slow = _write(tmp_path / "slow.mcap", False, messages)
    assert fast == slow
    content = read_mcap(tmp_path / "fast.mcap")
    assert content.complete and len(content.messages) == n
    assert [m.data for m in content.messages] == [m[3] for m in messages]


def test_fast_path_falls_back_when_the_writer_lacks_the_internals(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(mcap_log, "_chunk_internals", lambda writer: None)
    log = McapLog(tmp_path / "t.mcap", CHANNELS.values())
    log.write(next(iter(CHANNELS)), 10, 20, b"{}")
    log.close()
    content = read_mcap(tmp_path / "t.mcap")
    assert content.complete and [(m.log_time, m.publish_time) for m in content.messages] == [(10, 20)]
