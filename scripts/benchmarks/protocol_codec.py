"""Cost of the per-cycle CAN codec: dmadrive.protocol against cantools, same run, medians.

    python scripts/benchmarks/protocol_codec.py

Prints µs per call (median of 15 runs of 2000 calls) for the frames of every cycle (the
host encodes one COMMAND and decodes SYNC and two FEEDBACKs; the bench the reverse), the
bus-load bit count, and the same operations through the generic DBC codec (the fast path's
baseline) and through cantools' own encode/decode.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

from dmadrive import protocol as P

CALLS = 2000
RUNS = 15


def per_call_us(fn: Callable[[], object]) -> float:
    return interleaved_us(fn)[0]


def interleaved_us(*fns: Callable[[], object]) -> list[float]:
    """Median µs per call of each function, timed in turn within every run (so that the
    load of a shared machine falls on all of them alike)."""
    samples: list[list[float]] = [[] for _ in fns]
    for _ in range(RUNS):
        for fn, out in zip(fns, samples, strict=True):
            t0 = time.perf_counter()
            for _ in range(CALLS):
                fn()
            out.append((time.perf_counter() - t0) / CALLS * 1e6)
    return [statistics.median(s) for s in samples]


def main() -> None:
    db = P.database()
    command_db = db.get_message_by_name("COMMAND")
    command = P.Command(17, 0.1234, -0.0457)
    feedback = P.encode(P.Feedback(1, 17, -3.14175, 523.6, 2.482, P.FeedbackStatus.ENABLED))
    sync = P.encode(P.Sync(17))
    fb_msg = P.decode(feedback)
    # cantools is typed to take bytes (a can.Message carries a bytearray): convert once, off the clock.
    feedback_bytes, sync_bytes = bytes(feedback.data), bytes(sync.data)
    rows = [
        (
            "encode COMMAND",
            lambda: P.encode(command),
            lambda: P._encode_generic(command),
            lambda: command_db.encode({"Cycle": 17, "TauSun": 0.1234, "TauRing": -0.0457}),
        ),
        (
            "encode FEEDBACK",
            lambda: P.encode(fb_msg),
            lambda: P._encode_generic(fb_msg),
            lambda: db.get_message_by_name("FEEDBACK").encode(db.decode_message(0x030, feedback_bytes)),
        ),
        (
            "decode FEEDBACK",
            lambda: P.decode(feedback),
            lambda: P._decode_generic(feedback),
            lambda: db.decode_message(feedback.arbitration_id & ~0xF, feedback_bytes),
        ),
        (
            "decode SYNC",
            lambda: P.decode(sync),
            lambda: P._decode_generic(sync),
            lambda: db.decode_message(sync.arbitration_id, sync_bytes),
        ),
    ]
    print(f"fast path on: {', '.join(sorted(P.FAST_PATH))}")
    print(
        f"{'operation':<18} {'dmadrive µs':>12} {'generic µs':>11} {'cantools µs':>12} "
        f"{'/generic':>9} {'/cantools':>10}"
    )
    for name, ours, generic, theirs in rows:
        a, g, b = interleaved_us(ours, generic, theirs)
        print(f"{name:<18} {a:12.2f} {g:11.2f} {b:12.2f} {a / g:9.2f} {a / b:10.2f}")
    print(f"{'frame_bits FEEDBACK':<18} {per_call_us(lambda: P.frame_bits(feedback)):12.2f}")
    decoder = P.Decoder()
    cycle_us = per_call_us(
        lambda: (P.encode(command), decoder.decode(sync), decoder.decode(feedback), decoder.decode(feedback))
    )
    print(f"one host cycle (1 encode + 3 decodes): {cycle_us:.2f} µs")


if __name__ == "__main__":
    main()
