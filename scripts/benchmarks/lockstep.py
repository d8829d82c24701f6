"""Lockstep speed of the whole stack: driver + simulated bench, at T = 1 ms.

Runs complete trials (approach, passive impact, recording) on the lockstep bench and prints
simulated seconds per wall second, median of the repeats, next to a baseline measured in the
same run: the bench alone (the same plant and controllers ticked with no driver). Target of
issue 5: at least 5x real time for the whole stack.

    python scripts/benchmarks/lockstep.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import tempfile
import time
from pathlib import Path

from dmadrive.config import Config
from dmadrive.experiments import TrialSpec, run_trial
from dmadrive.model import Mode
from sim_backend.bench import SimBench


def whole_stack(repeats: int, mode: Mode, gamma: float | None, *, period_s: float = 0.001) -> list[float]:
    """Simulated seconds per wall second of complete trials, one figure per repeat."""
    ratios = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            t0 = time.perf_counter()
            res = asyncio.run(run_trial(Config(), TrialSpec(mode, gamma, period_s), Path(tmp)))
            wall = time.perf_counter() - t0
            ratios.append(res.cycles * period_s / wall)
    return ratios


def bench_alone(repeats: int, cycles: int = 1000, *, period_s: float = 0.001, mode: Mode = Mode.DMA) -> list[float]:
    """Simulated seconds per wall second of the bench ticked with no driver, one per repeat."""
    ratios = []
    for _ in range(repeats):
        bench = SimBench(Config(), mode)
        core = bench.core
        t0 = time.perf_counter()
        for k in range(1, cycles + 1):
            core.tick(k * period_s, k * period_s)
        ratios.append(cycles * period_s / (time.perf_counter() - t0))
    return ratios


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    base = bench_alone(args.repeats)
    print(f"bench alone (plant + controllers + PRMS frames): {statistics.median(base):6.1f}x real time")
    for mode, gamma in ((Mode.SDA_SUN, None), (Mode.DMA, 0.2)):
        r = whole_stack(args.repeats, mode, gamma)
        med = statistics.median(r)
        print(
            f"whole stack, {mode.value:8s} trial:              {med:6.1f}x real time "
            f"(min {min(r):.1f}, max {max(r):.1f}; {med / statistics.median(base):.2f} of the bench alone)"
            f"  target >= 5x: {'met' if med >= 5 else 'NOT met'}"
        )


if __name__ == "__main__":
    main()
