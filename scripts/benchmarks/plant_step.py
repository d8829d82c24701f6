"""Cost of one control period of the simulated bench's plant, against a naive Euler loop.

Prints µs per 1 ms control period of ``sim_backend.plant.DmaPlant`` (default config: 10
sub-steps, PRMS sampled at 2 kHz, both axes measured), median and tail over many periods, in
free motion and through a passive collision (contact switching, stick/slip events). The
baseline, measured in the same run, is a plain Python explicit-Euler loop of the same physics
(motor-side two-DOF model, friction, target with separation), with its step chosen as the
largest that gets the collision's peak force within ``--tolerance`` of the exact solution
(the plant itself is exact to rounding, so this baseline is generous to Euler).

    python scripts/benchmarks/plant_step.py [--periods 3000] [--tolerance 1e-5]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

from dmadrive.config import Config
from dmadrive.model import ActuatorParams, LinkParams, TargetParams, gamma_opt, mass_matrix
from dmadrive.model.dynamics import DmaState, simulate_passive_collision
from sim_backend.plant import DmaPlant

PERIOD_S = 1e-3


def plant_costs_us(periods: int, collide: bool) -> tuple[list[float], list[float]]:
    """Wall-clock and thread-CPU µs of each period (the CPU time leaves out preemption by
    other processes, which on a shared machine dominates the wall-clock tail)."""
    cfg = Config()
    plant = DmaPlant(cfg)
    act, l = cfg.actuator.params(), cfg.bench.link_length_m
    if collide:
        # 2 mm before the target at 0.4 m/s, currents zero: the passive collision.
        g, w = gamma_opt(act), 0.4 / l
        theta = cfg.bench.contact_angle_rad - 2e-3 / l
        plant.dynamics.set_state(
            DmaState(
                sun_angle_rad=(1 - g) * theta / act.sun.r,
                ring_angle_rad=g * theta / act.ring.r,
                sun_speed_rad_s=(1 - g) * w / act.sun.r,
                ring_speed_rad_s=g * w / act.ring.r,
            )
        )
    else:
        plant.sun_axis.command_current(0.8)
        plant.ring_axis.command_current(0.4)
    rate = cfg.sim.prms_rate_hz
    costs, cpu = [], []
    for _ in range(periods):
        t = plant.t_s
        k0, k1 = math.floor(t * rate + 1e-9) + 1, math.floor((t + PERIOD_S) * rate + 1e-9)
        times = [k / rate for k in range(k0, k1 + 1)]
        start, start_cpu = time.perf_counter_ns(), time.thread_time_ns()
        plant.step(PERIOD_S, times)
        plant.sun_axis.measure()
        plant.ring_axis.measure()
        cpu.append((time.thread_time_ns() - start_cpu) / 1e3)
        costs.append((time.perf_counter_ns() - start) / 1e3)
    if collide:
        assert plant.first_contact_t_s is not None
    return costs, cpu


def euler_peak(
    dt: float, act: ActuatorParams, link: LinkParams, target: TargetParams, v0: float, gamma0: float, t_end: float
) -> float:
    """Semi-implicit Euler of the motor-side model with the target; naive switching each step."""
    rs, rr, l = act.sun.r, act.ring.r, link.length_m
    minv = _inv2(mass_matrix(act, link.inertia_kgm2 + link.payload_kg * l * l))
    m00, m01, m10, m11 = minv
    vs, vr, cs, cr = act.sun.viscous_nms, act.ring.viscous_nms, act.sun.coulomb_nm, act.ring.coulomb_nm
    kd, cd, kh, mh = target.k_d, target.c_d, target.k_h, target.m_h
    ws, wr = (1 - gamma0) * v0 / l / rs, gamma0 * v0 / l / rr
    ths = thr = xh = vh = layer = 0.0
    contact, peak = True, 0.0
    for _ in range(int(t_end / dt)):
        x = l * (rs * ths + rr * thr)
        v = l * (rs * ws + rr * wr)
        f = kd * (x - xh) + cd * (v - vh) if contact else 0.0
        if contact and f < 0.0:
            contact, f, layer = False, 0.0, x - xh
        elif not contact and x - xh >= layer:
            contact = True
            f = max(kd * (x - xh) + cd * (v - vh), 0.0)
        load = l * f
        ts = -vs * ws - math.copysign(cs, ws) * (ws != 0.0) - rs * load
        tr = -vr * wr - math.copysign(cr, wr) * (wr != 0.0) - rr * load
        ws += dt * (m00 * ts + m01 * tr)
        wr += dt * (m10 * ts + m11 * tr)
        ths += dt * ws
        thr += dt * wr
        vh += dt * (f - kh * xh) / mh
        xh += dt * vh
        if contact:
            layer = x - xh
        elif cd > 0.0:
            layer -= dt * kd / cd * layer
        peak = max(peak, kh * xh)
    return peak


def _inv2(m) -> tuple[float, float, float, float]:
    a, b, c, d = m[0, 0], m[0, 1], m[1, 0], m[1, 1]
    det = a * d - b * c
    return d / det, -b / det, -c / det, a / det


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=3000)
    parser.add_argument("--tolerance", type=float, default=1e-5, help="Euler's relative peak-force error")
    args = parser.parse_args()

    cfg = Config()
    act, link, target = cfg.actuator.params(), cfg.bench.link(), cfg.target.params()
    v0, gamma0 = 0.4, gamma_opt(act)
    exact = simulate_passive_collision(act, link, target, mode="dma", v0_m_s=v0, gamma0=gamma0)
    t_end = exact.time_to_peak_s * 1.3

    dt, chosen = 1e-4, None
    while dt >= 1.25e-7:
        err = abs(euler_peak(dt, act, link, target, v0, gamma0, t_end) / exact.peak_force_n - 1.0)
        print(f"euler dt = {dt:.3g} s: peak-force error {err:.2e}")
        if err <= args.tolerance:
            chosen = dt
            break
        dt /= 2
    if chosen is None:
        raise SystemExit(f"Euler did not reach {args.tolerance:g} down to dt = {2 * dt:g} s")
    n_per_period = round(PERIOD_S / chosen)
    euler_costs = []
    for _ in range(7):
        start = time.perf_counter_ns()
        euler_peak(chosen, act, link, target, v0, gamma0, 20 * PERIOD_S)
        euler_costs.append((time.perf_counter_ns() - start) / 1e3 / 20)
    euler_us = statistics.median(euler_costs)

    print(
        f"\nplant: DmaPlant(Config()), period 1 ms, {cfg.sim.substeps} sub-steps, PRMS at "
        f"{cfg.sim.prms_rate_hz:g} Hz, {args.periods} periods"
    )
    medians = {}
    for name, collide in (("free motion", False), ("collision", True)):
        periods = args.periods if not collide else min(args.periods, 400)
        wall, cpu = (sorted(c) for c in plant_costs_us(periods, collide))
        med = statistics.median(wall)
        medians[name] = med

        def p99(c: list[float]) -> float:
            return c[min(len(c) - 1, int(0.99 * len(c)))]

        print(
            f"  {name:12s} wall: median {med:6.1f} µs  p99 {p99(wall):7.1f}  max {wall[-1]:7.1f}   "
            f"cpu: median {statistics.median(cpu):6.1f} µs  p99 {p99(cpu):6.1f}  max {cpu[-1]:6.1f}"
        )
    print(
        f"baseline: Python Euler at dt = {chosen:.3g} s ({n_per_period} steps per period, peak "
        f"within {args.tolerance:g}): {euler_us:.0f} µs per period"
    )
    for name, med in medians.items():
        print(f"ratio ({name}): Euler / plant = {euler_us / med:.0f}x")
    print("target: plant well under 100 µs per 1 ms period")


if __name__ == "__main__":
    main()
