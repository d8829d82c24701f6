"""Cost of CandumpWriter.write per frame, against python-can's CanutilsLogWriter in the
same run (the baseline), plus the tail of single-call latencies while the background
flusher runs. Prints medians over repeats; no pass/fail.

    python scripts/benchmarks/candump.py
"""

from __future__ import annotations

import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import can

from dmadrive.candump import CandumpWriter, format_candump_line

FRAMES = 20_000
REPEATS = 7


def _frames() -> list[can.Message]:
    t0 = time.time()
    return [
        can.Message(
            timestamp=t0 + i * 1e-4, arbitration_id=0x100 + (i % 64), data=bytes([i & 0xFF] * 8), is_extended_id=False
        )
        for i in range(FRAMES)
    ]


def _ours(frames: list[can.Message], path: Path) -> tuple[float, list[int]]:
    per_call: list[int] = []
    with CandumpWriter(path) as log:
        start = time.perf_counter()
        for frame in frames:
            log.write(frame)
        total = time.perf_counter() - start
        # a second pass timing each call, to see the tail while the flusher works
        clock = time.perf_counter_ns
        for frame in frames:
            t = clock()
            log.write(frame)
            per_call.append(clock() - t)
    return total / len(frames) * 1e6, per_call


def _python_can(frames: list[can.Message], path: Path) -> float:
    with can.CanutilsLogWriter(path) as writer:
        start = time.perf_counter()
        for frame in frames:
            writer.on_message_received(frame)
        total = time.perf_counter() - start
    return total / len(frames) * 1e6


def _paced(
    write: Callable[[can.Message], object], seconds: float = 3.0, frames_per_cycle: int = 6, period_s: float = 1e-3
) -> list[int]:
    """Per-call latency of ``write`` at a control cycle's pace (a busy-wait 1 kHz loop
    writing a few frames a cycle), so each background flush carries ~100 ms of lines."""
    frame = can.Message(timestamp=time.time(), arbitration_id=0x181, data=bytes(8), is_extended_id=False)
    clock = time.perf_counter_ns
    per_call: list[int] = []
    next_t = time.perf_counter()
    end = next_t + seconds
    while next_t < end:
        for _ in range(frames_per_cycle):
            t = clock()
            write(frame)
            per_call.append(clock() - t)
        next_t += period_s
        while time.perf_counter() < next_t:
            pass
    return sorted(per_call)


def _tail(label: str, ns: list[int]) -> None:
    n = len(ns)
    print(
        f"{label}: median {ns[n // 2] / 1e3:.2f} us, p99 {ns[int(n * 0.99)] / 1e3:.2f} us, "
        f"p99.9 {ns[int(n * 0.999)] / 1e3:.2f} us, max {ns[-1] / 1e3:.1f} us ({n} calls)"
    )


def main() -> None:
    frames = _frames()
    ours: list[float] = []
    theirs: list[float] = []
    tails: list[int] = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(REPEATS):
            us, per_call = _ours(frames, Path(tmp) / f"ours{i}.log")
            ours.append(us)
            tails.extend(per_call)
            theirs.append(_python_can(frames, Path(tmp) / f"theirs{i}.log"))
    tails.sort()
    ours_us, theirs_us = statistics.median(ours), statistics.median(theirs)
    print(f"CandumpWriter.write:                  {ours_us:6.2f} us/frame (median of {REPEATS} x {FRAMES})")
    print(f"python-can CanutilsLogWriter (base):  {theirs_us:6.2f} us/frame")
    print(f"ratio ours / baseline:                {ours_us / theirs_us:6.2f}")
    _tail("write() back to back (flushes of ~50k lines)", tails)
    # Baseline for the tail: formatting into a list, no file and no thread. On a shared
    # machine its p99/max are the scheduler's, and the writer's should be no worse.
    lines: list[str] = []
    _tail("baseline paced: format_candump_line + append ", _paced(lambda f: lines.append(format_candump_line(f))))
    with tempfile.TemporaryDirectory() as tmp, CandumpWriter(Path(tmp) / "paced.log") as log:
        _tail("write() paced 6 frames/cycle at 1 kHz, 3 s  ", _paced(log.write))


if __name__ == "__main__":
    main()
