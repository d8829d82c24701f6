"""sim_backend.prms_device without threads or sockets: PrmsFrameSource's sampling instants,
counter, clock and force; PrmsFaults' corruption, drops, stalls and disconnects, seeded."""

from __future__ import annotations

import math

import pytest

from dmadrive.prms import CrcError, Gap, PrmsParser, PrmsSample, Resync
from firmware_proto.prms_format import FRAME_LEN, RAW_MAX, PrmsStatus
from sim_backend.prms_device import PrmsFaults, PrmsFrameSource, demo_force_n


def parse(data: bytes) -> list:
    return PrmsParser().feed(data)


def samples(events: list) -> list[PrmsSample]:
    return [e for e in events if isinstance(e, PrmsSample)]


def test_frames_until_gives_every_instant_up_to_and_including_t() -> None:
    src = PrmsFrameSource(2000.0, lambda t: 100.0 * t)
    first = samples(parse(src.frames_until(0.0015)))  # instants 0, 0.5, 1.0, 1.5 ms
    assert [s.timestamp_us for s in first] == [0, 500, 1000, 1500]
    assert src.frames_until(0.0015) == b""  # nothing new
    assert src.frames_until(0.00174) == b""  # next instant is 2.0 ms
    rest = samples(parse(src.frames_until(1.0)))
    assert len(first) + len(rest) == 2001  # 0 .. 1 s inclusive at 2 kHz
    assert [s.seq for s in first + rest] == list(range(2001))
    assert rest[-1].force_n == pytest.approx(100.0, abs=0.01)  # force_fn at t = 1 s
    assert src.next_time_s == pytest.approx(1.0005)


def test_counter_and_clock_wrap() -> None:
    src = PrmsFrameSource(2000.0, lambda t: 0.0, start_seq=65534, clock_offset_us=(1 << 32) - 600)
    got = samples(parse(src.frames_until(0.0015)))
    assert [s.seq for s in got] == [65534, 65535, 0, 1]
    assert [s.timestamp_us for s in got] == [(1 << 32) - 600, (1 << 32) - 100, 400, 900]


def test_pushed_force_is_held_and_counts_use_the_device_calibration() -> None:
    src = PrmsFrameSource(1000.0, gain_n_per_count=0.05, offset_n=1.0)
    src.set_force(11.0)
    (a,) = samples(parse(src.frames_until(0.0)))
    assert a.raw == 200  # (11 - 1) / 0.05
    src.set_force(-4.0)
    b = samples(parse(src.frames_until(0.002)))
    assert [s.raw for s in b] == [-100, -100]


def test_overload_clips_and_sets_the_status_bit() -> None:
    src = PrmsFrameSource(2000.0, lambda t: 1e9)
    src.status = PrmsStatus.TARE_DONE
    (s,) = samples(parse(src.frames_until(0.0)))
    assert s.raw == RAW_MAX
    assert s.status == PrmsStatus.OVERLOAD | PrmsStatus.TARE_DONE


def test_demo_force_has_impacts() -> None:
    values = [demo_force_n(k / 2000) for k in range(4000)]
    assert max(values) > 100 and min(values) >= 0


def test_exact_corrupt_byte_is_one_crc_error() -> None:
    faults = PrmsFaults(corrupt_bytes=[3 * FRAME_LEN + 6])
    data = PrmsFrameSource(2000.0, lambda t: 5.0, faults=faults).frames_until(0.005)
    events = parse(data)
    assert [s.seq for s in samples(events)] == [0, 1, 2, 4, 5, 6, 7, 8, 9, 10]
    assert [type(e) for e in events if not isinstance(e, PrmsSample)] == [CrcError, Gap]
    assert faults.frames_corrupted == 1


def test_dropped_frames_are_gaps() -> None:
    faults = PrmsFaults(drop_frames={2, 3, 7})
    events = parse(PrmsFrameSource(2000.0, lambda t: 0.0, faults=faults).frames_until(0.005))
    assert [e for e in events if isinstance(e, Gap)] == [Gap(2), Gap(1)]
    assert faults.frames_dropped == 3


def test_random_faults_are_seeded() -> None:
    def run(seed: int) -> bytes:
        f = PrmsFaults(seed=seed, corrupt_probability=0.05, drop_probability=0.05)
        return PrmsFrameSource(2000.0, demo_force_n, faults=f).frames_until(1.0)

    assert run(3) == run(3)
    assert run(3) != run(4)
    parser = PrmsParser()
    parser.feed(run(3))
    st = parser.stats
    assert 50 < st.crc_errors < 160 and 50 < st.gaps < 250  # about 5 % of 2001 each
    assert st.samples + st.lost + 1 >= 2001 - st.crc_errors  # nothing unaccounted


def test_stall_and_disconnect_windows_withhold_their_samples() -> None:
    faults = PrmsFaults(stalls=[(0.010, 0.005)], disconnects=[(0.030, 0.002)])
    src = PrmsFrameSource(1000.0, lambda t: 0.0, faults=faults)
    events = parse(src.frames_until(0.050))
    assert [e for e in events if isinstance(e, Gap)] == [Gap(5), Gap(2)]
    assert faults.link_down(0.031) and not faults.link_down(0.032)
    faults.add_stall(0.060, 0.001)
    assert [e for e in parse(src.frames_until(0.070)) if isinstance(e, (Gap, Resync))] == [Gap(1)]
    assert faults.frames_withheld == 5 + 2 + 1


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"corrupt_probability": 1.5}, "corrupt_probability"),
        ({"drop_probability": -0.1}, "drop_probability"),
        ({"stalls": [(1.0, 0.0)]}, "stalls"),
        ({"corrupt_xor": 0}, "corrupt_xor"),
    ],
)
def test_bad_fault_settings_are_named(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        PrmsFaults(**kwargs)


def test_bad_source_settings_are_named() -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        PrmsFrameSource(0.0)
    with pytest.raises(ValueError, match="start_seq"):
        PrmsFrameSource(start_seq=70000)


def test_lockstep_rates_other_than_2khz() -> None:
    src = PrmsFrameSource(3000.0, math.sin)
    got = samples(parse(src.frames_until(0.01)))
    assert len(got) == 31
    assert got[-1].timestamp_us == 10_000  # round(30 * 1e6 / 3000)
