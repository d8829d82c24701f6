"""The dynamics' per-period shortcuts give exactly what the general code gives.

The bulk advance has a fast test for "no event in these sub-steps" and a graze-only search
for "every function safe at the boundaries"; both must reach the state the general path
reaches, bit for bit. The plant skips the set-up of a step that only moves the clock."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dmadrive.config import load_config
from dmadrive.model import dynamics
from dmadrive.model.dynamics import DmaDynamics, DmaState
from dmadrive.model.params import Mode
from sim_backend.bench import SimBench


def _trajectory(mode: str, over: dict) -> list[tuple[float, bytes, tuple, tuple[float, ...]]]:
    """A plant driven into the target, left to hit, then held with a small torque (a stuck
    motor under a steady torque: graze candidates every period): per period the time, the
    state's bytes, the modes and the force samples."""
    cfg = load_config(None, over)
    plant = SimBench(cfg, Mode(mode)).plant
    dyn = plant.dynamics
    period = cfg.experiment.period_s
    out = []
    for k in range(1, int(1.2 / period)):
        if plant.first_contact_t_s is None and plant.link_angle_rad < -0.01:
            current = 1.6
        elif k * period < 0.9:
            current = 0.0
        else:
            current = -0.15
        for axis in (plant.sun_axis, plant.ring_axis):
            axis.command_current(current)
        t0 = plant.t_s
        samples = [t0 + 0.5 * period, t0 + period]
        forces = plant.step(k * period - t0, samples)
        out.append((dyn.t_s, dyn._w.tobytes(), dyn._key, tuple(forces)))
    assert plant.first_contact_t_s is not None  # the scenario reached the target
    return out


@pytest.mark.parametrize(
    ("mode", "over"),
    [
        ("sda-sun", {}),
        ("dma", {"experiment": {"gamma": 0.2}}),
        ("dma", {"bench": {"tilt_deg": 60.0}}),
        ("sda-ring", {"sim": {"ideal": True}}),
    ],
)
def test_shortcuts_reach_the_general_paths_state(mode: str, over: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    fast = _trajectory(mode, over)
    # a minimum that is never positive sends every bulk advance down the general path
    monkeypatch.setattr(dynamics, "_min_of", lambda a, axis: -math.inf)
    general = _trajectory(mode, over)
    assert len(fast) == len(general)
    for a, b in zip(fast, general, strict=True):
        assert a == b
    # and the plant's skipped set-up of a period's rounding (its cogging means, step itself)
    monkeypatch.setattr(DmaDynamics, "only_moves_clock", lambda self, dt_s: False)
    assert _trajectory(mode, over) == general


def _dyn() -> DmaDynamics:
    cfg = load_config(None, {})
    return DmaDynamics(
        cfg.actuator.params(),
        cfg.bench.link(),
        cfg.target.params(),
        torque_lag_s=1e-4,
        substep_s=1e-4,
        initial_state=DmaState(t_s=0.123, sun_speed_rad_s=40.0, ring_speed_rad_s=-3.0),
    )


def test_advance_clock_is_steps_rounding_case() -> None:
    a, b = _dyn(), _dyn()
    dt = 0.001 * (1 + 2**-52) - 0.001  # a tick's rounding
    assert a.only_moves_clock(dt) and not a.only_moves_clock(1e-6)
    a.step(dt, 0.0, 0.0)
    b.advance_clock(dt)
    assert a.t_s == b.t_s
    assert np.array_equal(a._w, b._w) and a._key == b._key
    with pytest.raises(ValueError, match="rounding of a period"):
        b.advance_clock(1e-6)
    with pytest.raises(ValueError, match="rounding of a period"):
        b.advance_clock(0.0)


def test_shaft_state_is_motor_state() -> None:
    d = _dyn()
    d.step(0.0013, 0.01, -0.02)
    (th_s, w_s, _), (th_r, w_r, _) = d.motor_state(0), d.motor_state(1)
    assert d.shaft_state() == (th_s, th_r, w_s, w_r)
    assert all(type(v) is float for v in (*d.shaft_state(), *d.motor_state(0)))


def test_step_sample_checks_keep_their_errors() -> None:
    d = _dyn()
    t = d.t_s
    with pytest.raises(ValueError, match="outside the step"):
        d.step(0.001, 0.0, 0.0, sample_times_s=[t + 0.0008, t + 0.0005, t + 0.002])  # range first
    with pytest.raises(ValueError, match="ascending"):
        d.step(0.001, 0.0, 0.0, sample_times_s=[t + 0.0008, t + 0.0005])
    with pytest.raises(ValueError, match="outside the step"):
        d.step(0.001, 0.0, 0.0, sample_times_s=[math.nan])


def test_the_bulk_product_has_the_bits_of_stack_at_w() -> None:
    """The bulk advance multiplies into a buffer with np.dot: for every mode's stack the same
    bits as ``stack @ w`` (the BLAS gemv both make), for states of every scale."""
    cfg = load_config(None, {})
    dyn = SimBench(cfg, Mode.DMA).plant.dynamics  # warm_up has built every reachable mode
    rng = np.random.default_rng(7)
    for data in dyn._modes.values():
        for (h, k), views in data.bulk.items():
            stack, flat = views[0], views[1]
            for scale in (1e-9, 1.0, 1e6):
                w = rng.standard_normal(stack.shape[1]) * scale
                dynamics._matvec(stack, w, out=flat)
                assert flat.tobytes() == (stack @ w).tobytes(), (data.key, h, k)
