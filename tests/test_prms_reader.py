"""dmadrive.prms.PrmsReader: on a stream fed by hand (lockstep), on a connect factory that
fails and recovers, and against the simulated device over TCP (3 s at 2 kHz, a stall, a
disconnect) and over a pseudo-terminal. No timed assertions: counts, order and events."""

from __future__ import annotations

import asyncio

import pytest

from dmadrive.errors import DmadriveError, UserError
from dmadrive.prms import (
    Calibration,
    Disconnected,
    Gap,
    PrmsReader,
    PrmsSample,
    Reconnected,
    Stall,
    encode_frame,
    open_prms_reader,
)
from sim_backend.prms_device import PrmsFrameSource, PrmsPtyDevice, PrmsTcpDevice, demo_force_n, pty_available

GUARD_S = 30.0  # a hang fails the test instead of the suite; never reached when it works


def frames(start: int, count: int, raw: int = 100) -> bytes:
    return b"".join(encode_frame((start + k) % 65536, (start + k) * 500, raw, 0) for k in range(count))


# -- a stream fed by hand, as the lockstep bench does ---------------------------------------


async def test_fed_stream_without_stall_detection_ends_with_disconnected() -> None:
    stream = asyncio.StreamReader()
    reader = PrmsReader.from_stream(stream, stall_timeout_s=None, calibration=Calibration(0.5, 1.0))
    stream.feed_data(frames(0, 3)[:20])
    stream.feed_data(frames(0, 3)[20:] + frames(3, 1)[:4])  # a partial frame left at EOF
    stream.feed_eof()
    events = [e async for e in reader]
    assert [type(e) for e in events] == [PrmsSample] * 3 + [Disconnected]
    assert events[0].force_n == 0.5 * 100 + 1.0
    assert events[-1].discarded_bytes == 4
    assert reader.stats.samples == 3 and reader.stats.skipped_bytes == 4 and reader.stats.disconnects == 1


async def test_silence_on_a_fed_stream_is_one_stall_event_not_a_hang() -> None:
    stream = asyncio.StreamReader()
    reader = PrmsReader.from_stream(stream, stall_timeout_s=0.02)
    stream.feed_data(frames(0, 2))
    events = []

    async def consume() -> None:
        async for e in reader:
            events.append(e)
            if isinstance(e, Stall):
                await asyncio.sleep(0.1)  # silence continues: no second Stall for it
                stream.feed_data(frames(2, 1))
                stream.feed_eof()

    await asyncio.wait_for(consume(), GUARD_S)
    assert [type(e) for e in events] == [PrmsSample, PrmsSample, Stall, PrmsSample, Disconnected]
    assert reader.stats.stalls == 1


async def test_tare_zeroes_the_current_force() -> None:
    stream = asyncio.StreamReader()
    reader = PrmsReader.from_stream(stream, stall_timeout_s=None)
    with pytest.raises(DmadriveError, match="no sample"):
        reader.tare()
    stream.feed_data(frames(0, 30, raw=250))
    stream.feed_data(frames(30, 1, raw=350))
    stream.feed_eof()
    got = []
    async for e in reader:
        if isinstance(e, PrmsSample):
            got.append(e)
            if len(got) == 30:
                assert reader.tare() == pytest.approx(2.5)
    assert got[-1].force_n == pytest.approx(1.0)  # 350 counts - 250 tared, at 0.01 N/count


async def test_samples_iterator_skips_anomalies_but_counts_them() -> None:
    stream = asyncio.StreamReader()
    reader = PrmsReader.from_stream(stream, stall_timeout_s=None)
    stream.feed_data(frames(0, 2) + b"garbage" + frames(5, 2))
    stream.feed_eof()
    got = [s.seq async for s in reader.samples()]
    assert got == [0, 1, 5, 6]
    assert reader.stats.lost == 3 and reader.stats.resyncs == 1 and reader.stats.skipped_bytes == 7


def _chunks() -> list[bytes]:
    """A stream cut into reads: clean chunks, a frame split across two, garbage, a gap."""
    stream = frames(0, 3) + frames(3, 2) + b"garbage" + frames(9, 2) + frames(11, 1)
    return [stream[:45], stream[45:52], stream[52:90], stream[90:]]


async def _fed(cal: Calibration | None = None) -> tuple[PrmsReader, asyncio.StreamReader]:
    stream = asyncio.StreamReader()
    return PrmsReader.from_stream(stream, stall_timeout_s=None, calibration=cal), stream


async def test_sample_batches_give_the_samples_chunk_by_chunk() -> None:
    # the same samples, values and counters as samples(), one list per read with a sample
    cal = Calibration(0.5, 1.0)
    one, s1 = await _fed(cal)
    batched, s2 = await _fed(cal)
    singles: list[PrmsSample] = []
    lists: list[list[PrmsSample]] = []

    async def take_singles() -> None:
        async for x in one.samples():
            singles.append(x)

    async def take_lists() -> None:
        async for b in batched.sample_batches():
            lists.append(b)

    tasks = [asyncio.create_task(take_singles()), asyncio.create_task(take_lists())]
    per_read: list[int] = []
    for chunk in _chunks():
        before = len(singles)
        s1.feed_data(chunk)
        s2.feed_data(chunk)
        await asyncio.sleep(0)  # each reader reads and parses this chunk now
        await asyncio.sleep(0)
        per_read.append(len(singles) - before)
    s1.feed_eof()
    s2.feed_eof()
    await asyncio.wait_for(asyncio.gather(*tasks), GUARD_S)
    assert [s.seq for s in singles] == [0, 1, 2, 3, 4, 9, 10, 11]
    assert [len(b) for b in lists] == [n for n in per_read if n]  # never an empty list
    assert [s for b in lists for s in b] == singles
    assert all(s.force_n == 0.5 * 100 + 1.0 for s in singles)
    assert batched.stats == one.stats
    assert batched.stats.lost == 4 and batched.stats.resyncs == 1 and batched.stats.disconnects == 1


async def test_every_view_skips_what_it_does_not_yield_and_counts_it() -> None:
    # stall, disconnect and reconnect: events() yields them, samples() and the batches not
    async def run(view: str) -> tuple[list[object], PrmsReader]:
        streams: list[asyncio.StreamReader] = []

        async def connect() -> asyncio.StreamReader:
            s = asyncio.StreamReader()
            s.feed_data(frames(10 * len(streams), 2))
            if not streams:
                s.feed_eof()
            streams.append(s)
            return s

        reader = PrmsReader(connect, stall_timeout_s=0.02, backoff_initial_s=0.001, backoff_max_s=0.002)
        got: list[object] = []

        async def consume() -> None:
            async for x in getattr(reader, view)():
                got.append(x)
                n = sum(len(y) if isinstance(y, list) else isinstance(y, PrmsSample) for y in got)
                if n == 4 and not isinstance(x, Stall):
                    # silence on the second stream while the reader waits: one Stall
                    asyncio.get_running_loop().call_later(0.1, streams[-1].feed_data, frames(12, 1))
                if n == 5:
                    await reader.close()

        await asyncio.wait_for(consume(), GUARD_S)
        return got, reader

    events, r_events = await run("events")
    samples, r_samples = await run("samples")
    batches, r_batches = await run("sample_batches")
    kinds = [type(e) for e in events]
    assert kinds == [PrmsSample] * 2 + [Disconnected, Reconnected, Gap] + [PrmsSample] * 2 + [Stall, PrmsSample]
    assert samples == [e for e in events if type(e) is PrmsSample]
    assert [s for b in batches for s in b] == samples  # type: ignore[attr-defined]
    assert all(type(b) is list and b for b in batches)
    for r in (r_events, r_samples, r_batches):
        assert (r.stats.stalls, r.stats.disconnects, r.stats.reconnects, r.stats.gaps) == (1, 1, 1, 1)


# -- reconnection with back-off ---------------------------------------------------------------


async def test_reconnects_with_backoff_after_the_stream_ends() -> None:
    attempts: list[int] = []
    streams: list[asyncio.StreamReader] = []

    async def connect() -> asyncio.StreamReader:
        attempts.append(len(attempts))
        if len(attempts) in (2, 3):  # the port is gone for two attempts
            raise FileNotFoundError("no such port")
        s = asyncio.StreamReader()
        start = 0 if not streams else 10
        s.feed_data(frames(start, 2))
        if not streams:
            s.feed_eof()
        streams.append(s)
        return s

    reader = PrmsReader(connect, stall_timeout_s=None, backoff_initial_s=0.001, backoff_max_s=0.002)
    events = []
    async for e in reader:
        events.append(e)
        if isinstance(e, PrmsSample) and e.seq == 11:
            await reader.close()
    kinds = [type(e) for e in events]
    assert kinds == [PrmsSample, PrmsSample, Disconnected, Reconnected, Gap, PrmsSample, PrmsSample]
    assert events[3].attempts == 3
    assert events[4] == Gap(8)  # the counter is followed across the reconnection
    assert reader.stats.connect_failures == 2 and reader.stats.reconnects == 1


async def test_first_connection_failure_is_a_user_error_naming_the_port() -> None:
    reader = open_prms_reader("socket://127.0.0.1:1", stall_timeout_s=None)
    with pytest.raises(UserError, match=r"127\.0\.0\.1:1"):
        await reader.open()


def test_bad_reader_settings_are_named() -> None:
    async def connect() -> asyncio.StreamReader:
        raise AssertionError

    with pytest.raises(ValueError, match="stall_timeout_s"):
        PrmsReader(connect, stall_timeout_s=0)
    with pytest.raises(ValueError, match="backoff"):
        PrmsReader(connect, backoff_initial_s=1.0, backoff_max_s=0.5)


# -- against the simulated device over TCP --------------------------------------------------


async def test_three_seconds_at_2khz_over_tcp_nothing_lost() -> None:
    with PrmsTcpDevice(PrmsFrameSource(2000.0, demo_force_n)) as device:
        reader = open_prms_reader(device.url, stall_timeout_s=None)
        got: list[PrmsSample] = []

        async def consume() -> None:
            async for e in reader:
                assert isinstance(e, PrmsSample), e
                got.append(e)
                if len(got) == 6000:
                    return

        await asyncio.wait_for(consume(), GUARD_S)
        await reader.close()
    seqs = [s.seq for s in got]
    assert seqs == [(seqs[0] + k) % 65536 for k in range(6000)]
    assert got[-1].timestamp_us - got[0].timestamp_us == 5999 * 500  # 3 s of device time
    st = reader.stats
    assert (st.lost, st.crc_errors, st.gaps, st.resyncs, st.skipped_bytes) == (0, 0, 0, 0, 0)
    assert max(s.force_n for s in got) > 100  # demo impacts came through calibrated


async def test_stall_and_disconnect_over_tcp_are_events_and_the_reader_recovers() -> None:
    with PrmsTcpDevice(PrmsFrameSource(2000.0, demo_force_n)) as device:
        reader = open_prms_reader(device.url, stall_timeout_s=0.1, backoff_initial_s=0.02, backoff_max_s=0.1)
        events: list = []
        after_reconnect = 0

        async def consume() -> None:
            nonlocal after_reconnect
            n = 0
            async for e in reader:
                events.append(e)
                if not isinstance(e, PrmsSample):
                    continue
                n += 1
                if n == 200:
                    device.inject_stall(0.6)
                if any(isinstance(x, Stall) for x in events) and n == 600:
                    device.inject_disconnect(0.3)
                if any(isinstance(x, Reconnected) for x in events):
                    after_reconnect += 1
                    if after_reconnect == 200:
                        return

        await asyncio.wait_for(consume(), GUARD_S)
        await reader.close()
    kinds = [type(e).__name__ for e in events if not isinstance(e, PrmsSample)]
    assert kinds == ["Stall", "Gap", "Disconnected", "Reconnected", "Gap"]
    stall_gap, reconnect_gap = (e for e in events if isinstance(e, Gap))
    assert stall_gap.missing >= 0.5 * 2000  # at least the stall's samples, minus timing slack
    assert reconnect_gap.missing >= 0.25 * 2000  # the disconnect's samples (and the back-off's)
    st = reader.stats
    assert st.lost == stall_gap.missing + reconnect_gap.missing
    assert (st.stalls, st.disconnects, st.reconnects, st.crc_errors) == (1, 1, 1, 0)
    assert st.connect_failures >= 1  # the port really was gone for a while


# -- over a pseudo-terminal, read as a serial device ------------------------------------------


@pytest.mark.skipif(not pty_available(), reason="this OS has no pseudo-terminals")
async def test_pty_device_is_read_as_a_serial_port() -> None:
    with PrmsPtyDevice(PrmsFrameSource(2000.0, demo_force_n)) as device:
        reader = open_prms_reader(device.port, baudrate=921_600, stall_timeout_s=None)
        got: list[PrmsSample] = []

        async def consume() -> None:
            async for e in reader:
                if isinstance(e, PrmsSample):
                    got.append(e)
                    if len(got) == 1000:
                        return

        await asyncio.wait_for(consume(), GUARD_S)
        await reader.close()
    # Bytes queued before the port was opened may start mid-frame (a counted resync), and
    # the bridge overruns while nobody reads; once read, the stream is continuous.
    seqs = [s.seq for s in got]
    assert seqs[-500:] == [(seqs[-500] + k) % 65536 for k in range(500)]
    assert reader.stats.crc_errors == 0
