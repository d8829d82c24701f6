"""Cost of the non-ideal simulated bench's plant against the exact bench, in the same run.

Prints the median and 99th-percentile thread-CPU µs of one control period of
``sim_backend.plant.DmaPlant`` (constant currents, free motion, PRMS sampled at 2 kHz, both
axes measured) for the exact bench (``[sim] ideal = true``, the baseline), the default
non-ideal bench, and the non-ideal bench without cogging and with the true speed instead of
the drive's velocity window (each splits or extends the plant's work); with the ratio to
the baseline.

    python scripts/benchmarks/plant_fidelity.py [--periods 2000]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from typing import Any

from dmadrive.config import load_config
from sim_backend.plant import DmaPlant

CASES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("exact bench (baseline)", {"sim": {"ideal": True}}),
    ("non-ideal (default)", {}),
    ("non-ideal, no cogging", {"sim": {"cogging_torque_nm": 0.0}}),
    ("non-ideal, true speed", {"sim": {"velocity_window_s": 0.0}}),
)


def period_cpu_us(over: dict[str, Any], period_s: float, periods: int) -> list[float]:
    cfg = load_config(None, {**over, "experiment": {"period_ms": period_s * 1e3}})
    plant = DmaPlant(cfg)
    plant.sun_axis.command_current(0.8)
    plant.ring_axis.command_current(0.4)
    rate = cfg.sim.prms_rate_hz
    out = []
    for _ in range(periods):
        t = plant.t_s
        k0, k1 = math.floor(t * rate + 1e-9) + 1, math.floor((t + period_s) * rate + 1e-9)
        times = [k / rate for k in range(k0, k1 + 1)]
        start = time.thread_time_ns()
        plant.step(period_s, times)
        plant.sun_axis.measure()
        plant.ring_axis.measure()
        out.append((time.thread_time_ns() - start) / 1e3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--periods", type=int, default=2000, help="control periods at 1 ms (fewer at 5 ms: same bench time)"
    )
    args = ap.parse_args()
    for period_s in (1e-3, 5e-3):
        n = max(50, int(args.periods * 1e-3 / period_s))
        base = None
        for name, over in CASES:
            cpu = sorted(period_cpu_us(over, period_s, n))
            med, p99 = statistics.median(cpu), cpu[int(0.99 * (len(cpu) - 1))]
            base = med if base is None else base
            print(
                f"T = {period_s * 1e3:g} ms  {name:24s} median {med:8.1f} µs  p99 {p99:8.1f} µs  "
                f"x{med / base:5.2f} of the exact bench  ({med / (period_s * 1e6):.1%} of real time)"
            )


if __name__ == "__main__":
    main()
