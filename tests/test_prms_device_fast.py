"""The simulated PRMS device's per-period fast path gives the bytes of the general one.

The bench encodes the samples it has just pushed straight from their forces
(PrmsForceSink.push -> PrmsFrameSource.frames_of, frames packed without encode_frame's range
checks); the general path reads each force back through force_fn and packs with
encode_frame. Both must put the same bytes on the wire, faults included."""

from __future__ import annotations

import random

import pytest

from firmware_proto.prms_format import RAW_MAX, RAW_MIN, SEQ_MODULO, TIMESTAMP_MODULO, PrmsStatus, encode_frame
from sim_backend.bench import PrmsForceSink
from sim_backend.prms_device import PrmsFaults, PrmsFrameSource, _pack_frame


def test_packer_matches_encode_frame() -> None:
    rng = random.Random(7)
    assert _pack_frame is not encode_frame  # the fast packer passed its own probes
    for _ in range(2000):
        fields = (
            rng.randrange(SEQ_MODULO),
            rng.randrange(TIMESTAMP_MODULO),
            rng.randint(RAW_MIN, RAW_MAX),
            rng.randrange(256),
        )
        assert _pack_frame(*fields) == encode_frame(*fields)


def _forces(rng: random.Random, n: int) -> list[float]:
    # in range, clipped both ways (OVERLOAD), and exact halves of a count (round to even)
    pool = [0.0, 0.005, -0.005, 0.015, 1e9, -1e9, RAW_MAX * 0.01, RAW_MIN * 0.01]
    return [rng.choice(pool) if rng.random() < 0.2 else rng.uniform(-300.0, 300.0) for _ in range(n)]


def _faults(kind: str) -> PrmsFaults:
    if kind == "none":
        return PrmsFaults()
    return PrmsFaults(seed=3, corrupt_probability=0.05, drop_probability=0.05, stalls=[(0.02, 0.01)])


@pytest.mark.parametrize("faults", ["none", "some"])
@pytest.mark.parametrize("status", [PrmsStatus(0), PrmsStatus.TARE_DONE])
def test_push_fast_path_gives_the_general_bytes(faults: str, status: PrmsStatus) -> None:
    """Pushes as the bench makes them (two samples a period, sometimes none, sometimes a
    long span) give the same byte stream through the fast path as through force_fn."""
    rng = random.Random(11)
    pushes: list[tuple[list[float], list[float]]] = []
    t = 0.0
    probe = PrmsForceSink(PrmsFrameSource(2000.0))
    for _ in range(400):
        dt = rng.choice([0.001, 0.001, 0.0005, 0.0002, 0.005, 0.0])
        times = list(probe.sample_times_in(t, t + dt))
        pushes.append((times, _forces(rng, len(times))))
        t += dt

    def stream(fast: bool) -> tuple[bytes, int]:
        src = PrmsFrameSource(2000.0, gain_n_per_count=0.01, offset_n=0.5, faults=_faults(faults))
        src.status = status
        sink = PrmsForceSink(src)
        out: list[bytes] = []
        sink.on_bytes = out.append
        if not fast:
            sink.source.force_fn = lambda t_s: sink._force_at(t_s)  # not the sink's own: general path
        general_calls: list[float] = []
        frames_until = src.frames_until

        def counted(t_s: float) -> bytes:
            general_calls.append(t_s)
            return frames_until(t_s)

        src.frames_until = counted  # type: ignore[method-assign]
        for times, forces in pushes:
            sink.push(times, forces)
        pushed = sum(1 for times, _ in pushes if times)
        if fast:
            # every push but the first took the fast path (sample 0, at t = 0, is before the
            # first push's span: the general path sends it with the held force)
            assert len(general_calls) == 1
        else:
            assert len(general_calls) == pushed
        return b"".join(out), src.faults._emitted

    fast, general = stream(True), stream(False)
    assert fast == general
    assert len(fast[0]) > 0


def test_frames_of_matches_frames_until_with_a_held_force() -> None:
    a = PrmsFrameSource(2000.0, faults=PrmsFaults(seed=5, corrupt_probability=0.1))
    b = PrmsFrameSource(2000.0, faults=PrmsFaults(seed=5, corrupt_probability=0.1))
    for force in (0.0, 12.5, -7.25, 1e12):
        a.set_force(force)
        n = 37
        assert a.frames_until((a.frames_made + n - 1) / 2000.0) == b.frames_of([force] * n)
    assert a.frames_made == b.frames_made


def test_bad_status_still_raises_a_clear_error() -> None:
    src = PrmsFrameSource(2000.0)
    # not a PrmsStatus: a value encode_frame rejects
    src.status = 0x100  # type: ignore[assignment]
    with pytest.raises(ValueError, match="status must be in"):
        src.frames_of([1.0])


def test_frames_of_is_encode_frame_per_sample() -> None:
    """frames_of's inline packing is the documented frame of each sample: seq and timestamp
    from the index (across both wraps), counts() of the force, the status bits."""
    rng = random.Random(5)
    src = PrmsFrameSource(
        2000.0, gain_n_per_count=0.02, offset_n=-1.0, start_seq=SEQ_MODULO - 40, clock_offset_us=TIMESTAMP_MODULO - 9000
    )
    src.status = PrmsStatus.TARE_DONE | PrmsStatus.SENSOR_FAULT
    src.frames_made = 11
    forces = _forces(rng, 300)
    expected = []
    for i, force in enumerate(forces):
        k = 11 + i
        raw, overload = src.counts(force)
        seq = (src.start_seq + k) % SEQ_MODULO
        ts = (src.clock_offset_us + round(k * 1e6 / 2000.0)) % TIMESTAMP_MODULO
        expected.append(encode_frame(seq, ts, raw, int(src.status) | int(overload)))
    assert src.frames_of(forces) == b"".join(expected)
    assert src.frames_made == 311
