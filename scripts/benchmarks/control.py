"""Per-cycle cost of the approach controller and the collision observer.

Prints the median time per call (µs) of ``Controller.update`` and
``CollisionObserver.update`` for each mode, and its ratio to a baseline measured in the same
run: a Python function call that reads the same measurements and does a handful of float
operations (so a noisy, shared machine shifts both alike). Run:

    python scripts/benchmarks/control.py
"""

from __future__ import annotations

import math
import statistics
import time

from dmadrive.config import Config
from dmadrive.control import Controller, MotorMeasurement
from dmadrive.observer import CollisionObserver

CALLS = 2000
REPEATS = 7


def _baseline(t: float, sun: MotorMeasurement, ring: MotorMeasurement) -> tuple[float, float]:
    x = sun.position_rad * 0.003 + ring.position_rad * 0.001
    return math.tanh(x), x * t


def _along_approach(cfg: Config, mode: str, gamma: float | None, period: float) -> list:
    """Measurements that follow the planned approach exactly, up to just before the cut-off."""
    ctl = Controller(cfg, mode, gamma, period)
    traj, (rs, rr), g = ctl.trajectory, (ctl.allocator.r_s, ctl.allocator.r_r), ctl.gamma
    out = []
    n = min(CALLS, int(traj.t_cutoff_s / period) - 2)
    for k in range(n):
        theta, speed, _ = traj.sample(k * period)
        d = theta - traj.start_angle_rad
        out.append(
            (
                k * period,
                MotorMeasurement((1 - g) * d / rs, (1 - g) * speed / rs, 0.9),
                MotorMeasurement(g * d / rr, g * speed / rr, 0.4),
            )
        )
    return out


def _median_us(fn, args_list) -> float:
    runs = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        for args in args_list:
            fn(*args)
        runs.append((time.perf_counter() - t0) / len(args_list) * 1e6)
    return statistics.median(runs)


def main() -> None:
    cfg = Config()
    period = 1e-3
    base = _median_us(_baseline, _along_approach(cfg, "dma", 0.2, period))
    print(f"baseline call: {base:.2f} µs (median of {REPEATS} x {CALLS})")
    print(f"{'mode':<9} {'controller µs':>14} {'x base':>7} {'observer µs':>12} {'x base':>7}")
    for mode, gamma in (("sda-sun", None), ("sda-ring", None), ("dma", 0.2)):
        meas = _along_approach(cfg, mode, gamma, period)
        ctl_runs, obs_runs = [], []
        for _ in range(REPEATS):
            ctl = Controller(cfg, mode, gamma, period)
            obs = CollisionObserver(cfg, mode, period)
            t0 = time.perf_counter()
            for t, s, r in meas:
                ctl.update(t, s, r)
            t1 = time.perf_counter()
            for t, s, r in meas:
                obs.update(t, s, r, 0.05, 0.02)
            t2 = time.perf_counter()
            assert not ctl.cutoff.active  # the full computation ran on every call
            ctl_runs.append((t1 - t0) / len(meas) * 1e6)
            obs_runs.append((t2 - t1) / len(meas) * 1e6)
        c, o = statistics.median(ctl_runs), statistics.median(obs_runs)
        print(f"{mode:<9} {c:>14.2f} {c / base:>7.1f} {o:>12.2f} {o / base:>7.1f}")


if __name__ == "__main__":
    main()
