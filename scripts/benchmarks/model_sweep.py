"""Cases per second: the vectorised exact sweep against scipy solve_ivp per case.

Both solve the same switching model over the study's grid of falling-mass collisions
(5–20 kg × 10–150 kN/m × 0.2–1.0 m/s, with gravity) and, separately, the horizontal case.
solve_ivp (DOP853, rtol 1e-9, events for every switch) runs on a random subset of the
grid; both are compared with a tighter solve_ivp (rtol 1e-11) on that subset, so the
ratio is at equal (or better) accuracy. The two are interleaved (each repeat: the whole
grid vectorised, then solve_ivp on a share of the subset) and the ratio is the median of
the repeats' ratios, so both are measured under the same load.

    python scripts/benchmarks/model_sweep.py [--subset 24] [--repeats 4]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from dmadrive.model import TargetParams
from dmadrive.model.collision import simulate_collision
from dmadrive.model.sweep import sweep_collisions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subset", type=int, default=24, help="cases timed with solve_ivp")
    parser.add_argument("--repeats", type=int, default=4, help="interleaved runs of the vectorised sweep")
    args = parser.parse_args()

    masses = np.linspace(5.0, 20.0, 16)
    stiffness = np.linspace(10_000.0, 150_000.0, 15)
    speeds = np.linspace(0.2, 1.0, 9)
    m, k, v = np.meshgrid(masses, stiffness, speeds, indexing="ij")
    rng = np.random.default_rng(0)
    pick = rng.choice(m.size, size=min(args.subset, m.size), replace=False)

    print(f"grid: {m.size} cases (16 masses x 15 k_h x 9 speeds); solve_ivp on {pick.size} of them")
    for gravity in (True, False):
        # Interleave the two so that both see the same load on a shared machine: each
        # repeat runs the whole sweep once and solve_ivp on its share of the subset.
        ratios, sweep_rates, ivp_rates, err_ivp, err_sweep = [], [], [], [], []
        for share in np.array_split(pick, args.repeats):
            t0 = time.perf_counter()
            result = sweep_collisions(m, k, v, gravity=gravity)
            sweep_rate = m.size / (time.perf_counter() - t0)
            per_case = []
            for i in share:
                target = TargetParams(k_h=float(k.flat[i]))
                t0 = time.perf_counter()
                ivp = simulate_collision(float(m.flat[i]), target, float(v.flat[i]), gravity=gravity)
                per_case.append(time.perf_counter() - t0)
                ref = simulate_collision(float(m.flat[i]), target, float(v.flat[i]), gravity=gravity, rtol=1e-11)
                err_ivp.append(abs(ivp.peak_force_n / ref.peak_force_n - 1.0))
                err_sweep.append(abs(result.peak_force_n.flat[i] / ref.peak_force_n - 1.0))
            ivp_rate = len(per_case) / sum(per_case)
            sweep_rates.append(sweep_rate)
            ivp_rates.append(ivp_rate)
            ratios.append(sweep_rate / ivp_rate)
        label = "falling mass (gravity)" if gravity else "horizontal (no gravity)"
        print(f"\n{label}")
        print(
            f"  vectorised sweep : {statistics.median(sweep_rates):9.1f} cases/s  "
            f"(median of {args.repeats} runs of the grid)"
        )
        print(f"  solve_ivp a case : {statistics.median(ivp_rates):9.1f} cases/s  ({pick.size} cases)")
        print(
            f"  ratio            : {statistics.median(ratios):9.1f} x  "
            f"(median of the {args.repeats} interleaved ratios: " + ", ".join(f"{r:.0f}" for r in ratios) + ")"
        )
        print(
            f"  max peak error vs solve_ivp rtol 1e-11: sweep {max(err_sweep):.1e}, "
            f"solve_ivp rtol 1e-9 {max(err_ivp):.1e}"
        )


if __name__ == "__main__":
    main()
