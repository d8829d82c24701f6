"""Process CPU time per cycle of whole lockstep trials: every thread (the cycle, the bench
inside it, the recorder's writer), from the trial's start to its status.json.

On a shared machine the wall-clock ratios of ``lockstep.py`` move with the load (another
process takes the core between two cycles); the CPU this process used moves much less, so
this is the figure to compare two versions of the code by (run each in turn, several
times, and compare medians). ``x real time`` here is what the trial would reach with a
core of its own: simulated seconds / CPU seconds. It also prints the time the cyclic
garbage collector took per trial (every collection of this process, in the trial or
between trials, over the series): a lockstep trial's own collections were about a tenth of
its time before the actuator kept the collector off.

    python scripts/benchmarks/trial_cpu.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import statistics
import tempfile
import time
from pathlib import Path

from dmadrive.config import Config
from dmadrive.experiments import TrialSpec, run_trial
from dmadrive.model import Mode


def cpu_per_cycle_s(repeats: int, mode: Mode, gamma: float | None, *, period_s: float = 0.001) -> list[float]:
    """Process CPU seconds per cycle of ``repeats`` complete trials, one figure per trial."""
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(repeats):
            folder = Path(tmp) / str(r)
            folder.mkdir()
            c0 = time.process_time()
            res = asyncio.run(run_trial(Config(), TrialSpec(mode, gamma, period_s), folder))
            cpu = time.process_time() - c0
            if res.status != "completed":
                raise SystemExit(f"error: trial {mode.value} did not complete: {res.reason}")
            out.append(cpu / res.cycles)
    return out


class CollectorClock:
    """Wall time of every garbage collection while installed (``gc.callbacks``), s."""

    def __init__(self) -> None:
        self.total_s = 0.0
        self._t0 = 0.0

    def __call__(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            self.total_s += time.perf_counter() - self._t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    if args.repeats < 1:
        ap.error("--repeats: must be >= 1")
    collector = CollectorClock()
    gc.callbacks.append(collector)
    for mode, gamma in ((Mode.SDA_SUN, None), (Mode.DMA, 0.2)):
        collector.total_s = 0.0
        r = cpu_per_cycle_s(args.repeats, mode, gamma)
        med = statistics.median(r)
        print(
            f"{mode.value:8s} trial: process CPU per cycle median {med * 1e6:6.1f} µs "
            f"(min {min(r) * 1e6:.1f}, max {max(r) * 1e6:.1f} over {len(r)}): "
            f"{0.001 / med:4.1f}x real time on a core of its own; "
            f"garbage collection {collector.total_s / len(r) * 1e3:.1f} ms a trial"
        )


if __name__ == "__main__":
    main()
