"""Fit time of `dmadrive identify` on a 2 kHz trace of 0.3 s, and what the vectorised model buys.

The trace is a 5 kg drop at 0.5 m/s onto k_h = 10 000 N/m (the bench's target, 0.5 N noise,
contact at 43.7 ms), synthesised with the adaptive solve_ivp simulation. The fit runs with
the CLI's defaults; the figures are medians of the repeats (wall clock and this process's
CPU time, since the machine may be shared). Baseline, in the same run: one generation of
differential evolution's population evaluated in one vectorised model call, against the
same members one call each.

    python scripts/benchmarks/identify_fit.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from dmadrive.model import TargetParams
from dmadrive.model.collision import simulate_collision
from dmadrive.model.identify import DropSetup, FitOptions, identify_drop
from dmadrive.model.sweep import sweep_traces


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    target = TargetParams(k_h=10_000.0, m_h=0.46, k_d=330_000.0, c_d=34.0)
    ref = simulate_collision(5.0, target, 0.5, gravity=True, duration_s=0.3, rtol=1e-10)
    assert ref.t_s is not None and ref.force_n is not None
    t = np.arange(0.0, 0.3, 1.0 / 2000.0)
    f = np.interp(t - 0.0437, ref.t_s, ref.force_n, left=0.0) + np.random.default_rng(0).normal(0.0, 0.5, t.size)
    setup = DropSetup(5.0, 0.5, 10_000.0)
    options = FitOptions()
    print(f"trace: {t.size} samples at 2 kHz ({t[-1] - t[0]:.3f} s); options {options}")

    walls, cpus = [], []
    for _ in range(args.repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        fit = identify_drop(t, f, setup, options=options)
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    print(
        f"fit: median {statistics.median(walls):.1f} s wall, {statistics.median(cpus):.1f} s CPU "
        f"({fit.generations} generations, {fit.model_calls} model calls)"
    )
    print(
        f"  k_d {fit.k_d_n_per_m:.0f} ± {fit.k_d_sigma_n_per_m:.0f} N/m (true 330000), "
        f"c_d {fit.c_d_n_s_per_m:.2f} ± {fit.c_d_sigma_n_s_per_m:.2f} N·s/m (34), "
        f"m_h {fit.m_h_kg:.4f} ± {fit.m_h_sigma_kg:.4f} kg (0.46), contact {fit.contact_time_s * 1e3:.3f} ms (43.7)"
    )

    # one generation: popsize x 4 members spread over the default bounds
    rng = np.random.default_rng(1)
    n = options.popsize * 4
    k_d = np.exp(rng.uniform(np.log(2e4), np.log(5e6), n))
    c_d = np.exp(rng.uniform(np.log(0.5), np.log(2000.0), n))
    m_h = rng.uniform(0.05, 5.0, n)
    tau = t[None, :320] - rng.uniform(0.03, 0.044, (n, 1))
    steps = options.global_steps_per_period
    vec, loop = [], []
    for _ in range(args.repeats):
        w0 = time.perf_counter()
        sweep_traces(
            5.0,
            10_000.0,
            0.5,
            tau,
            m_h_kg=m_h,
            k_d_n_per_m=k_d,
            c_d_n_s_per_m=c_d,
            gravity=True,
            steps_per_period=steps,
        )
        vec.append(time.perf_counter() - w0)
        w0 = time.perf_counter()
        for i in range(n):
            sweep_traces(
                5.0,
                10_000.0,
                0.5,
                tau[i],
                m_h_kg=m_h[i],
                k_d_n_per_m=k_d[i],
                c_d_n_s_per_m=c_d[i],
                gravity=True,
                steps_per_period=steps,
            )
        loop.append(time.perf_counter() - w0)
    v, lp = statistics.median(vec), statistics.median(loop)
    print(
        f"one generation ({n} members): vectorised {v * 1e3:.0f} ms, one call each {lp * 1e3:.0f} ms, "
        f"ratio {lp / v:.1f}x"
    )


if __name__ == "__main__":
    main()
