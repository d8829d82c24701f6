"""dmadrive.prms.PrmsParser: resynchronisation after garbage and partial frames, CRC errors,
gaps across the counter's wrap, calibration. Sans-IO: bytes in, events out."""

from __future__ import annotations

import itertools

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dmadrive.prms import (
    Calibration,
    CrcError,
    Gap,
    PrmsParser,
    PrmsSample,
    Resync,
    SequenceReset,
    encode_frame,
)
from firmware_proto.prms_format import FRAME_LEN, FRAME_STRUCT, SYNC, crc16

PERIOD_US = 500


def frames(start_seq: int, count: int, t0_us: int = 0) -> list[bytes]:
    return [
        encode_frame((start_seq + k) % 65536, (t0_us + k * PERIOD_US) % (1 << 32), 1000 + k, 0) for k in range(count)
    ]


def feed_all(parser: PrmsParser, data: bytes, cuts: list[int] | None = None) -> list:
    events: list = []
    points = sorted({0, len(data), *(c for c in (cuts or []) if 0 < c < len(data))})
    for a, b in itertools.pairwise(points):
        events += parser.feed(data[a:b])
    return events


def samples(events: list) -> list[PrmsSample]:
    return [e for e in events if isinstance(e, PrmsSample)]


def key(s: PrmsSample) -> tuple[int, int, int, int]:
    return (s.seq, s.timestamp_us, s.raw, s.status)


# -- garbage between frames ---------------------------------------------------------------

# Decoys are valid frames hidden in the garbage (a "frame-shaped run"): the parser must
# report them too, so they are told apart from the real frames by their raw value.
DECOY_RAW = -777_777


def _decoy(seq: int) -> bytes:
    return encode_frame(seq, 123, DECOY_RAW, 0)


garbage_piece = st.one_of(
    st.binary(max_size=40),
    st.just(SYNC),
    st.just(SYNC[:1]),
    st.integers(0, 65535).map(lambda s: _decoy(s)[: FRAME_LEN - 1]),  # a truncated frame
    st.tuples(st.integers(0, 65535), st.integers(1, FRAME_LEN - 1)).map(lambda a: _decoy(a[0])[a[1] :]),
    st.integers(0, 65535).map(_decoy),  # a whole valid frame inside the garbage
    st.integers(0, 65535).map(lambda s: SYNC + _decoy(s)[2:-1] + b"\x00"),  # frame-shaped, bad CRC
)
garbage = st.lists(garbage_piece, max_size=4).map(b"".join)


def valid_frames_by_brute_force(stream: bytes) -> list[tuple[int, int, int, int]]:
    """The oracle: every offset where a sync word starts 15 bytes with a matching CRC."""
    out = []
    for p in range(len(stream) - FRAME_LEN + 1):
        if stream[p : p + 2] == SYNC and crc16(stream[p : p + 13]) == int.from_bytes(stream[p + 13 : p + 15], "little"):
            _, seq, ts, raw, status, _ = FRAME_STRUCT.unpack_from(stream, p)
            out.append((seq, ts, raw, status))
    return out


@settings(max_examples=300, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(
    start=st.integers(0, 65535),
    gaps=st.lists(garbage, min_size=1, max_size=12),
    tail=garbage,
    cuts=st.lists(st.integers(0, 1000), max_size=30),
)
def test_every_valid_frame_exactly_once_through_garbage_and_cuts(
    start: int, gaps: list[bytes], tail: bytes, cuts: list[int]
) -> None:
    real = frames(start, len(gaps))
    stream = b"".join(g + f for g, f in zip(gaps, real, strict=True)) + tail
    parser = PrmsParser()
    got = [key(s) for s in samples(feed_all(parser, stream, cuts))]  # never raises
    assert got == valid_frames_by_brute_force(stream)
    # In particular each real frame, once and in order, whatever the garbage held.
    real_keys = [key(s) for s in samples(PrmsParser().feed(b"".join(real)))]
    assert [k for k in got if k[2] != DECOY_RAW] == real_keys
    assert parser.stats.bytes_read == len(stream)


def frame_ending_in_sync_byte(seq: int, ts_us: int) -> bytes:
    """A valid frame whose last byte (the CRC's high byte) is 0xA5, the first sync byte:
    the next frame can start on that very byte (two valid frames sharing it)."""
    return next(f for r in range(1000, 200_000) if (f := encode_frame(seq, ts_us, r, 0))[-1] == SYNC[0])


def shared_byte_stream(seq: int = 12) -> bytes:
    """Frame ``seq``'s tail overlapping the start of frame ``seq + 1`` by one byte."""
    return frame_ending_in_sync_byte(seq, seq * PERIOD_US) + encode_frame(seq + 1, (seq + 1) * PERIOD_US, 1000, 0)[1:]


def test_two_frames_sharing_a_byte_come_out_wherever_the_stream_is_cut() -> None:
    """Issue 10 §0.5: fed whole it gave frames 12 and 13, cut after byte 15 only 12 (the
    shared byte was dropped with frame 12 before the byte that completes frame 13's sync)."""
    stream = shared_byte_stream(12)
    whole = PrmsParser().feed(stream)
    assert [s.seq for s in samples(whole)] == [12, 13]
    for cut in range(1, len(stream)):
        parser = PrmsParser()
        assert parser.feed(stream[:cut]) + parser.feed(stream[cut:]) == whole, cut
        assert parser.pending_bytes == 0
    parser = PrmsParser()
    assert [e for i in range(len(stream)) for e in parser.feed(stream[i : i + 1])] == whole


def test_a_frame_ending_in_a_sync_byte_then_a_normal_frame_is_clean_when_cut_there() -> None:
    """The byte held back at a frame's end is not a skip, a resync or a pending byte."""
    first = frame_ending_in_sync_byte(40, 40 * PERIOD_US)
    nxt = encode_frame(41, 41 * PERIOD_US, 1000, 0)
    parser = PrmsParser()
    events = parser.feed(first) + parser.feed(nxt)
    assert [type(e) for e in events] == [PrmsSample, PrmsSample]
    assert parser.pending_bytes == 0
    assert parser.stats.skipped_bytes == 0 and parser.stats.resyncs == 0 and parser.stats.crc_errors == 0


@settings(max_examples=300, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(
    start=st.integers(0, 65000),
    shared=st.lists(st.booleans(), min_size=2, max_size=10),
    gaps=st.lists(garbage, min_size=10, max_size=10),
    cuts=st.lists(st.integers(0, 600), max_size=30),
    end_cuts=st.lists(st.integers(0, 9), max_size=10),
)
def test_frames_sharing_bytes_through_garbage_and_cuts(
    start: int, shared: list[bool], gaps: list[bytes], cuts: list[int], end_cuts: list[int]
) -> None:
    """The promise holds when valid frames share a byte: the frames of the brute-force
    oracle, however the stream is cut. ``shared[k]``: frame k ends in 0xA5 and frame k + 1
    starts on that byte (no garbage between them). ``end_cuts``: cuts right at the end of
    those frames, where the loss was (random cuts alone rarely land there)."""
    pieces: list[bytes] = []
    ends: list[int] = []
    length = 0
    for k, share in enumerate(shared):
        seq, ts = start + k, (start + k) * PERIOD_US
        f = frame_ending_in_sync_byte(seq, ts) if share else encode_frame(seq, ts, 1000 + k, 0)
        piece = f[1:] if k and shared[k - 1] else gaps[k] + f  # f[1:]: on the previous frame's last byte
        pieces.append(piece)
        length += len(piece)
        ends.append(length)
    stream = b"".join(pieces)
    parser = PrmsParser()
    got = [key(s) for s in samples(feed_all(parser, stream, cuts + [ends[k % len(ends)] for k in end_cuts]))]
    assert got == valid_frames_by_brute_force(stream)
    real = [k for k in got if k[2] != DECOY_RAW]
    assert [k[0] for k in real] == [start + k for k in range(len(shared))]


def test_false_sync_overlapping_a_real_frame_does_not_hide_it() -> None:
    real = frames(10, 2)
    # A sync word followed by a few bytes, then the real frame inside the 15-byte window.
    stream = real[0] + SYNC + b"\x01\x02\x03" + real[1]
    events = PrmsParser().feed(stream)
    assert [type(e) for e in events] == [PrmsSample, CrcError, Resync, PrmsSample]
    assert events[2] == Resync(5)
    assert [s.seq for s in samples(events)] == [10, 11]


def test_frame_cut_short_whose_crc_the_next_frame_completes_loses_nothing() -> None:
    # A frame whose CRC's high byte is 0xA5, the first byte of every frame: cut short by
    # its last byte, the next frame's first byte completes it with a valid CRC.
    seq = next(s for s in range(1, 65536) if encode_frame(s, s * PERIOD_US, 1000, 0)[-1] == SYNC[0])
    before, cut, after = (encode_frame(s, s * PERIOD_US, 1000, 0) for s in (seq - 1, seq, seq + 1))
    events = PrmsParser().feed(before + cut[:-1] + after)
    # Both overlapping valid frames come out; here the debris even carries the real payload.
    assert [s.seq for s in samples(events)] == [seq - 1, seq, seq + 1]
    assert [e for e in events if not isinstance(e, PrmsSample)] == []


def test_frame_cut_short_without_the_coincidence_is_a_crc_error_and_a_resync() -> None:
    seq = next(s for s in range(1, 65536) if encode_frame(s, s * PERIOD_US, 1000, 0)[-1] != SYNC[0])
    before, cut, after = (encode_frame(s, s * PERIOD_US, 1000, 0) for s in (seq - 1, seq, seq + 1))
    parser = PrmsParser()
    events = parser.feed(before + cut[:-1] + after)
    assert [type(e) for e in events] == [PrmsSample, CrcError, Resync, Gap, PrmsSample]
    assert events[2] == Resync(FRAME_LEN - 1) and events[3] == Gap(1)


def test_sync_pattern_inside_a_frame_is_neither_an_error_nor_a_skip() -> None:
    inner = encode_frame(0x5AA5, 1000, 7, 0)  # seq bytes are A5 5A: a sync inside the frame
    nxt = encode_frame(0x5AA6, 1500, 7, 0)
    parser = PrmsParser()
    assert [s.seq for s in samples(parser.feed(inner))] == [0x5AA5]
    events = parser.feed(nxt[:3]) + parser.feed(nxt[3:])
    assert [type(e) for e in events] == [PrmsSample]
    assert parser.stats.crc_errors == 0 and parser.stats.skipped_bytes == 0 and parser.pending_bytes == 0


@settings(max_examples=100, derandomize=True)
@given(cut=st.integers(1, FRAME_LEN * 3 - 1))
def test_one_byte_at_a_time_or_cut_anywhere_gives_the_same_events(cut: int) -> None:
    data = b"".join(frames(65534, 3))
    whole = PrmsParser().feed(data)
    parser = PrmsParser()
    split = parser.feed(data[:cut]) + parser.feed(data[cut:])
    bytewise_parser = PrmsParser()
    bytewise = [e for i in range(len(data)) for e in bytewise_parser.feed(data[i : i + 1])]
    assert whole == split == bytewise
    assert [s.seq for s in samples(whole)] == [65534, 65535, 0]


# -- CRC errors ----------------------------------------------------------------------------


@settings(max_examples=200, derandomize=True)
@given(frame_index=st.integers(0, 4), bit=st.integers(2 * 8, FRAME_LEN * 8 - 1))
def test_a_flipped_bit_is_a_counted_crc_error_and_a_gap_of_one(frame_index: int, bit: int) -> None:
    real = frames(100, 5)
    damaged = bytearray(real[frame_index])
    damaged[bit // 8] ^= 1 << (bit % 8)
    stream = b"".join(real[:frame_index]) + bytes(damaged) + b"".join(real[frame_index + 1 :])
    parser = PrmsParser()
    events = parser.feed(stream)
    assert parser.stats.crc_errors >= 1
    assert any(isinstance(e, CrcError) and e.frame == bytes(damaged) for e in events)
    assert [s.seq for s in samples(events)] == [100 + k for k in range(5) if k != frame_index]
    if 0 < frame_index < 4:  # the gap shows when the next frame arrives after a known one
        assert [e for e in events if isinstance(e, Gap)] == [Gap(1)]
        assert parser.stats.lost == 1
    if frame_index > 0 and SYNC not in bytes(damaged)[1:]:
        # Damaged in place: exactly one CRC error, and no resync is claimed.
        assert parser.stats.crc_errors == 1
        assert parser.stats.resyncs == 0


def test_a_flipped_bit_in_the_sync_word_is_a_resync() -> None:
    real = frames(7, 3)
    damaged = bytearray(real[1])
    damaged[0] ^= 0x10
    parser = PrmsParser()
    events = parser.feed(real[0] + bytes(damaged) + real[2])
    assert [type(e) for e in events] == [PrmsSample, Resync, Gap, PrmsSample]
    assert events[1] == Resync(FRAME_LEN) and events[2] == Gap(1)
    assert parser.stats.crc_errors == 0 and parser.stats.skipped_bytes == FRAME_LEN


# -- gaps ----------------------------------------------------------------------------------


@settings(max_examples=200, derandomize=True)
@given(start=st.integers(0, 65535), before=st.integers(1, 5), missing=st.integers(1, 30_000))
def test_a_skipped_sequence_is_a_gap_of_its_size_across_the_wrap(start: int, before: int, missing: int) -> None:
    all_frames = frames(start, before + missing + 2)
    kept = all_frames[:before] + all_frames[before + missing :]
    parser = PrmsParser()
    events = parser.feed(b"".join(kept))
    assert [e for e in events if isinstance(e, Gap)] == [Gap(missing)]
    assert parser.stats.gaps == 1 and parser.stats.lost == missing
    gap_at = next(i for i, e in enumerate(events) if isinstance(e, Gap))
    assert events[gap_at + 1].seq == (start + before + missing) % 65536  # just before that sample


def test_gap_across_the_wrap_by_hand() -> None:
    f = frames(65533, 6)  # seq 65533, 65534, 65535, 0, 1, 2
    events = PrmsParser().feed(f[0] + f[1] + f[4] + f[5])  # 65535 and 0 missing
    assert [e for e in events if not isinstance(e, PrmsSample)] == [Gap(2)]


def test_gap_longer_than_the_counter_range_is_counted_from_the_device_clock() -> None:
    f = frames(40_000, 3)
    later = encode_frame((40_002 + 70_001) % 65536, (2 + 70_001) * PERIOD_US, 5, 0)
    parser = PrmsParser()
    events = parser.feed(b"".join(f) + later)
    assert [e for e in events if isinstance(e, Gap)] == [Gap(70_000)]


def test_counter_going_back_is_a_sequence_reset_not_a_gap() -> None:
    before = frames(5000, 3, t0_us=10_000_000)
    after_restart = frames(0, 2, t0_us=0)  # the device rebooted: counter and clock restart
    parser = PrmsParser()
    events = parser.feed(b"".join(before + after_restart))
    assert [e for e in events if not isinstance(e, PrmsSample)] == [SequenceReset(5002, 0)]
    assert parser.stats.gaps == 0 and parser.stats.lost == 0 and parser.stats.sequence_resets == 1


def test_repeated_frame_is_a_sequence_reset() -> None:
    f = frames(9, 2)
    events = PrmsParser().feed(f[0] + f[1] + f[1])
    assert [e for e in events if not isinstance(e, PrmsSample)] == [SequenceReset(10, 10)]


def test_reset_sequence_forgets_the_counter() -> None:
    f = frames(0, 10)
    parser = PrmsParser()
    parser.feed(f[0])
    parser.reset_sequence()
    assert [type(e) for e in parser.feed(f[9])] == [PrmsSample]


def test_discard_pending_counts_the_partial_frame() -> None:
    parser = PrmsParser()
    f = frames(0, 2)
    parser.feed(f[0] + f[1][:9])
    assert parser.pending_bytes == 9
    assert parser.discard_pending() == 9
    assert parser.stats.skipped_bytes == 9 and parser.pending_bytes == 0
    # The next stream starts clean: no frame is glued to the dead partial one, and the
    # discarded bytes (the caller reports them) are not reported again as a resync.
    assert [type(e) for e in parser.feed(f[1])] == [PrmsSample]


# -- calibration ---------------------------------------------------------------------------


def test_calibration_gain_offset_tare() -> None:
    cal = Calibration(gain_n_per_count=0.02, offset_n=1.5, tare_n=0.5)
    parser = PrmsParser(cal)
    (s,) = parser.feed(encode_frame(0, 0, -250, 0))
    assert s.force_n == 0.02 * -250 + 1.5 - 0.5
    assert s.raw == -250
    tared = cal.tared([100, 200, 300])
    assert tared.force_n(200) == 0.0
    parser.calibration = tared
    (s,) = parser.feed(encode_frame(1, 500, 300, 0))
    assert s.force_n == tared.force_n(300) == 0.02 * 100


def test_parser_never_raises_on_arbitrary_bytes() -> None:
    import random

    rng = random.Random(4)
    parser = PrmsParser()
    data = bytes(rng.randrange(256) for _ in range(20_000)) + SYNC * 50
    for i in range(0, len(data), 97):
        parser.feed(data[i : i + 97])
    assert parser.stats.bytes_read == len(data)
    assert FRAME_LEN * parser.stats.samples + parser.stats.skipped_bytes + parser.pending_bytes == len(data)


# -- the whole-frames shortcut ---------------------------------------------------------------


def _state(p: PrmsParser) -> tuple[object, ...]:
    return (
        bytes(p._buf), p._base, p._expect, p._covered, p._skipped_since_frame, p._last_seq, p._last_ts,
        p._period_us, p.stats.as_dict(),
    )  # fmt: skip


chunk_piece = st.one_of(
    # whole frames back to back: the shortcut's case (with jumps, repeats, a wrap of the counter)
    st.tuples(st.integers(0, 65535), st.integers(1, 4)).map(lambda a: b"".join(frames(a[0], a[1], a[0] * 500))),
    st.integers(0, 65535).map(lambda s: encode_frame(s, s * 500, 0x5AA5, 0)),  # a sync pattern inside the payload
    st.integers(0, 65535).map(lambda s: frame_ending_in_sync_byte(s, s * 500)),  # ends in a first sync byte
    garbage_piece,
)


@settings(max_examples=300, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(chunks=st.lists(chunk_piece, min_size=1, max_size=12))
def test_whole_frame_chunks_give_what_the_byte_scan_gives(chunks: list[bytes]) -> None:
    # bytes may take the whole-frames shortcut; a memoryview always goes through the byte scan
    quick, scan = PrmsParser(Calibration(0.5, 2.0)), PrmsParser(Calibration(0.5, 2.0))
    for chunk in chunks:
        assert quick.feed(chunk) == scan.feed(memoryview(chunk))
        assert _state(quick) == _state(scan)


def test_the_shortcut_takes_a_clean_chunk_and_leaves_the_rest() -> None:
    p = PrmsParser()
    clean = b"".join(frames(0, 2))
    assert [s.seq for s in p.feed(clean)] == [0, 1]
    assert p._feed_whole_frames(b"".join(frames(2, 2))) is not None  # what feed takes for a clean chunk
    bad_crc = clean[:-1] + bytes([clean[-1] ^ 1])
    for other in (clean[:-1], clean + SYNC[:1], encode_frame(4, 0, 0x5AA5, 0), bad_crc, b"x" + clean[1:], b""):
        before = _state(p)
        assert p._feed_whole_frames(other) is None
        assert _state(p) == before  # nothing changed: the byte scan takes it from the start
