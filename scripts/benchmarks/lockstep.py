"""Lockstep speed of the whole stack: driver + simulated bench, at T = 1 ms.

Runs complete trials (approach, passive impact, recording) on the lockstep bench and prints
simulated seconds per wall second, median of the repeats, next to a baseline measured in the
same run: the bench alone (the same plant and controllers ticked with no driver). Target of
issue 9: at least 5x real time for the whole stack.

Two figures per trial: the headline counts the trial's own cycles (approach to end of record,
what ``TrialResult.cycles`` says) against the trial's whole wall time, set-up and analysis
included; "bench clock" counts every simulated second the bench ran (the controllers' start-up
and the envelope's arming lead as well) against the same wall time. Trials run on the event
loop the CLI uses (:func:`dmadrive.rt.run`).

    python scripts/benchmarks/lockstep.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from dmadrive import rt
from dmadrive.backend import Backend, SimBackend
from dmadrive.config import Config
from dmadrive.experiments import TrialSpec, run_trial
from dmadrive.model import Mode
from sim_backend.bench import SimBench


def whole_stack(repeats: int, mode: Mode, gamma: float | None, *, period_s: float = 0.001) -> list[float]:
    """Simulated seconds per wall second of complete trials (the trial's own cycles), one
    figure per repeat."""
    return [trial for trial, _bench in whole_stack_both(repeats, mode, gamma, period_s=period_s)]


def whole_stack_both(
    repeats: int, mode: Mode, gamma: float | None, *, period_s: float = 0.001
) -> list[tuple[float, float]]:
    """Per repeat: (the trial's own cycles, the bench's whole simulated time) in simulated
    seconds per wall second of the trial."""
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            made: list[SimBackend] = []

            def factory(cfg: Config, m: Mode, made: list[SimBackend] = made) -> Backend:
                made.append(SimBackend(cfg, m))
                return made[-1]

            t0 = time.perf_counter()
            res = rt.run(run_trial(Config(), TrialSpec(mode, gamma, period_s), Path(tmp), backend_factory=factory))
            wall = time.perf_counter() - t0
            if res.status != "completed":
                raise SystemExit(f"the {mode.value} trial ended {res.status}: {res.reason}")
            bench_s = made[0].clock.now() if made and made[0].clock is not None else float("nan")
            out.append((res.cycles * period_s / wall, bench_s / wall))
    return out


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
        both = whole_stack_both(args.repeats, mode, gamma)
        r = [trial for trial, _ in both]
        med = statistics.median(r)
        bench_med = statistics.median(b for _, b in both)
        print(
            f"whole stack, {mode.value:8s} trial:              {med:6.1f}x real time "
            f"(min {min(r):.1f}, max {max(r):.1f}; {med / statistics.median(base):.2f} of the bench alone)"
            f"  target >= 5x: {'met' if med >= 5 else 'NOT met'}"
        )
        print(f"{'by the bench clock:':>37s}        {bench_med:6.1f}x real time (start-up and arming included)")


if __name__ == "__main__":
    main()
