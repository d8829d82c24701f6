"""How fast PrmsParser turns bytes into samples, against the 2 kHz real-time rate.

Feeds 100 s of stream (200 000 frames) in chunks of one frame, of 256 bytes and of 4096
bytes, clean and with 1 % of frames corrupted, and prints parsed samples per second (the
median of several runs) as a multiple of 2000 samples/s. Baseline in the same run: the
bare work of one struct.unpack_from + one crc_hqx per frame, which no parser can beat.
Times are CPU time of this process (time.process_time), so that other work on a shared
machine inflates them less. Target: >= 100x real time.

    python scripts/benchmarks/prms_parser.py [--frames N] [--repeats R]
"""

from __future__ import annotations

import argparse
import binascii
import statistics
import time

from dmadrive.prms import PrmsParser
from firmware_proto.prms_format import CRC_INIT, FRAME_LEN, FRAME_STRUCT
from sim_backend.prms_device import PrmsFaults, PrmsFrameSource, demo_force_n

REAL_TIME_HZ = 2000.0


def stream(frames: int, corrupt_probability: float) -> bytes:
    faults = PrmsFaults(seed=1, corrupt_probability=corrupt_probability)
    return PrmsFrameSource(REAL_TIME_HZ, demo_force_n, faults=faults).frames_until((frames - 1) / REAL_TIME_HZ)


def parse_rate(data: bytes, chunk: int) -> float:
    parser = PrmsParser()
    chunks = [data[i : i + chunk] for i in range(0, len(data), chunk)]
    t0 = time.process_time()
    for c in chunks:
        parser.feed(c)
    return parser.stats.samples / (time.process_time() - t0)


def baseline_rate(data: bytes) -> float:
    unpack_from, crc = FRAME_STRUCT.unpack_from, binascii.crc_hqx
    t0 = time.process_time()
    n = 0
    for pos in range(0, len(data) - FRAME_LEN + 1, FRAME_LEN):
        fields = unpack_from(data, pos)
        n += crc(data[pos : pos + FRAME_LEN - 2], CRC_INIT) == fields[-1]
    return n / (time.process_time() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200_000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    clean = stream(args.frames, 0.0)
    noisy = stream(args.frames, 0.01)
    # The runs are interleaved so that machine noise hits every case alike.
    cases = [
        ("clean, 1 frame/chunk", clean, FRAME_LEN),
        ("clean, 256 B chunks", clean, 256),
        ("clean, 4096 B chunks", clean, 4096),
        ("1% corrupt, 4096 B", noisy, 4096),
    ]
    results: dict[str, list[float]] = {name: [] for name, _, _ in cases}
    base: list[float] = []
    for _ in range(args.repeats):
        base.append(baseline_rate(clean))
        for name, data, chunk in cases:
            results[name].append(parse_rate(data, chunk))

    b = statistics.median(base)
    print(f"{args.frames} frames ({args.frames / REAL_TIME_HZ:.0f} s at 2 kHz), median of {args.repeats} runs")
    print(f"{'case':24s} {'samples/s':>12s} {'x real time':>12s} {'x baseline':>11s}")
    print(f"{'baseline unpack+crc':24s} {b:12,.0f} {b / REAL_TIME_HZ:12.0f} {1.0:11.2f}")
    for name, rates in results.items():
        r = statistics.median(rates)
        print(f"{name:24s} {r:12,.0f} {r / REAL_TIME_HZ:12.0f} {r / b:11.2f}")
    worst = min(statistics.median(r) for r in results.values()) / REAL_TIME_HZ
    print(f"worst case {worst:.0f}x real time (target >= 100x): {'OK' if worst >= 100 else 'BELOW TARGET'}")


if __name__ == "__main__":
    main()
