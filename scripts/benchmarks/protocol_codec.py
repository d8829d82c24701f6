"""Cost of the per-cycle CAN codec: dmadrive.protocol against cantools, same run, medians.

    python scripts/benchmarks/protocol_codec.py

Prints µs per call (median of 15 runs of 2000 calls) for the frames the host handles every
cycle (encode one COMMAND, decode SYNC and two FEEDBACKs), the bus-load bit count, and the
same operations done with cantools' own encode/decode as the baseline.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

from dmadrive import protocol as P

CALLS = 2000
RUNS = 15


def per_call_us(fn: Callable[[], object]) -> float:
    samples = []
    for _ in range(RUNS):
        t0 = time.perf_counter()
        for _ in range(CALLS):
            fn()
        samples.append((time.perf_counter() - t0) / CALLS * 1e6)
    return statistics.median(samples)


def main() -> None:
    db = P.database()
    command_db = db.get_message_by_name("COMMAND")
    command = P.Command(17, 0.1234, -0.0457)
    feedback = P.encode(P.Feedback(1, 17, -3.14175, 523.6, 2.482, P.FeedbackStatus.ENABLED))
    sync = P.encode(P.Sync(17))
    rows = [
        ("encode COMMAND", lambda: P.encode(command),
         lambda: command_db.encode({"Cycle": 17, "TauSun": 0.1234, "TauRing": -0.0457})),
        ("decode FEEDBACK", lambda: P.decode(feedback), lambda: db.decode_message(feedback.arbitration_id & ~0xF, feedback.data)),
        ("decode SYNC", lambda: P.decode(sync), lambda: db.decode_message(sync.arbitration_id, sync.data)),
    ]
    print(f"{'operation':<18} {'dmadrive µs':>12} {'cantools µs':>12} {'ratio':>7}")
    for name, ours, theirs in rows:
        a, b = per_call_us(ours), per_call_us(theirs)
        print(f"{name:<18} {a:12.2f} {b:12.2f} {a / b:7.2f}")
    print(f"{'frame_bits FEEDBACK':<18} {per_call_us(lambda: P.frame_bits(feedback)):12.2f}")
    decoder = P.Decoder()
    cycle_us = per_call_us(lambda: (P.encode(command), decoder.decode(sync), decoder.decode(feedback), decoder.decode(feedback)))
    print(f"one host cycle (1 encode + 3 decodes): {cycle_us:.2f} µs")


if __name__ == "__main__":
    main()
