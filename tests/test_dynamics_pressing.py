"""A motor pressed into the target by a steady torque, with cogging, at 5 ms: the hybrid
solver must resolve it (it raised "stick/slip and contact modes could not be resolved"
after 1.49 s, found by scripts/benchmarks/plant_fidelity.py), and the result must be
physical: the link rests pressed into the target with a steady force."""

from __future__ import annotations

import math

from dmadrive.config import load_config
from sim_backend.plant import DmaPlant


def test_a_steady_push_into_the_target_with_cogging_at_5_ms_is_resolved() -> None:
    period_s = 0.005
    cfg = load_config(None, {"experiment": {"period_ms": period_s * 1e3}})  # the non-ideal default
    plant = DmaPlant(cfg)
    plant.sun_axis.command_current(0.8)
    plant.ring_axis.command_current(0.4)
    rate = cfg.sim.prms_rate_hz
    forces: list[float] = []
    for _ in range(int(2.5 / period_s)):
        t = plant.t_s
        k0, k1 = math.floor(t * rate + 1e-9) + 1, math.floor((t + period_s) * rate + 1e-9)
        samples = plant.step(period_s, [k / rate for k in range(k0, k1 + 1)])
        forces.extend(samples)
    assert plant.t_s > 2.49
    late = forces[-200:]  # the last 0.1 s
    assert all(math.isfinite(f) and f > 0.0 for f in late)  # still pressed, no NaN
    assert max(late) - min(late) < 0.05 * max(late)  # at rest against the target: steady
