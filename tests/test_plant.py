"""The simulated bench's plant (sim_backend.plant): current loop, encoder, noise, gravity,
locked trains, and a passive collision that matches dmadrive.model.dynamics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dmadrive.config import Config, load_config
from dmadrive.model import Mode, gamma_opt, mass_matrix
from dmadrive.model.dynamics import DmaState, simulate_passive_collision
from sim_backend.plant import DmaPlant

FRICTIONLESS = {
    "actuator": {"sun": {"coulomb_nm": 0.0, "viscous_nms": 0.0}, "ring": {"coulomb_nm": 0.0, "viscous_nms": 0.0}}
}


#: these tests check the plant's physics against the model, so they run on the exact bench
#: (the non-ideal bench's own tests are in test_truth.py)
EXACT = {"sim": {"ideal": True}}


def cfg_with(*overrides: dict) -> Config:
    merged: dict = EXACT
    for o in overrides:
        merged = _merge(merged, o)
    return load_config(None, merged)


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


QUIET = {"sim": {"current_noise_a": 0.0, "encoder_counts_per_rev": 0}}


def test_free_motion_under_constant_current_follows_the_mass_matrix() -> None:
    cfg = cfg_with(FRICTIONLESS, QUIET, {"sim": {"current_loop_tau_s": 0.0}, "bench": {"start_angle_rad": -0.9}})
    plant = DmaPlant(cfg)
    i = np.array([0.2, -0.1])
    plant.sun_axis.command_current(i[0])
    plant.ring_axis.command_current(i[1])
    for _ in range(20):
        plant.step(1e-3)
    kt = np.array([cfg.actuator.sun.torque_constant_nm_per_a, cfg.actuator.ring.torque_constant_nm_per_a])
    acc = np.linalg.solve(mass_matrix(cfg.actuator.params(), cfg.bench.link_inertia_kgm2), kt * i)
    speeds = [plant.sun_axis.measure()[1], plant.ring_axis.measure()[1]]
    assert speeds == pytest.approx(acc * 0.02, rel=1e-10)
    assert not plant.in_contact and plant.first_contact_t_s is None


def test_current_loop_is_a_first_order_lag() -> None:
    tau = 2e-4
    cfg = cfg_with(QUIET, {"sim": {"current_loop_tau_s": tau}})
    plant = DmaPlant(cfg, locked="ring")
    plant.ring_axis.command_current(1.5)
    currents = []
    for _ in range(3):
        plant.step(1e-4)
        currents.append(plant.ring_axis.measure()[2])
    t = 1e-4 * np.arange(1, 4)
    assert currents == pytest.approx(1.5 * (1.0 - np.exp(-t / tau)), rel=1e-9)
    assert plant.ring_axis.measure()[:2] == (0.0, 0.0)  # a locked train does not move


def test_current_lag_delays_the_motion() -> None:
    """With the lag the speed follows M⁻¹ k_t i (t − τ (1 − e^(−t/τ)))."""
    tau = 5e-4
    cfg = cfg_with(FRICTIONLESS, QUIET, {"sim": {"current_loop_tau_s": tau}})
    plant = DmaPlant(cfg, locked="ring")
    plant.sun_axis.command_current(0.3)
    plant.step(2e-3)
    a = cfg.actuator.params()
    j = a.sun.inertia_kgm2 + a.sun.r**2 * cfg.bench.link_inertia_kgm2
    t = 2e-3
    want = 0.3 * cfg.actuator.sun.torque_constant_nm_per_a / j * (t - tau * (1 - math.exp(-t / tau)))
    assert plant.sun_axis.measure()[1] == pytest.approx(want, rel=1e-9)


def test_encoder_quantises_the_position() -> None:
    counts = 4096
    cfg = cfg_with(FRICTIONLESS, {"sim": {"encoder_counts_per_rev": counts, "current_noise_a": 0.0}})
    plant = DmaPlant(cfg)
    q = 2 * math.pi / counts
    plant.sun_axis.command_current(0.05)
    seen = set()
    for _ in range(30):
        plant.step(1e-3)
        measured = plant.sun_axis.measure()[0]
        true = plant.truth()["sun_angle_rad"]
        assert abs(measured - true) <= 0.5 * q + 1e-12
        assert measured / q == pytest.approx(round(measured / q), abs=1e-9)
        seen.add(measured)
    assert len(seen) > 5
    ideal = DmaPlant(cfg_with(QUIET))
    assert ideal.sun_axis.measure()[0] == ideal.truth()["sun_angle_rad"]


def test_current_noise_is_gaussian_seeded_and_steady_within_a_period() -> None:
    sigma = 0.02
    cfg = cfg_with({"sim": {"current_noise_a": sigma, "seed": 7}})
    plant = DmaPlant(cfg)
    noise = []
    for _ in range(3000):
        plant.step(1e-3)
        first = plant.sun_axis.measure()[2]
        assert plant.sun_axis.measure()[2] == first  # one draw per period
        noise.append(first)
    noise = np.array(noise)  # the true current is zero
    assert abs(noise.mean()) < 4 * sigma / math.sqrt(len(noise))
    assert noise.std() == pytest.approx(sigma, rel=0.1)


def run_trace(cfg: Config) -> list[float]:
    plant = DmaPlant(cfg)
    out = []
    plant.sun_axis.command_current(2.0)
    plant.ring_axis.command_current(1.2)
    for _k in range(300):
        t = plant.t_s
        out += plant.step(1e-3, [t + 5e-4, t + 1e-3])
        out += list(plant.sun_axis.measure()) + list(plant.ring_axis.measure())
        if plant.in_contact:
            plant.sun_axis.command_current(0.0)
            plant.ring_axis.command_current(0.0)
    assert plant.first_contact_t_s is not None
    return out


def test_same_seed_gives_a_bit_identical_trace() -> None:
    near = {"bench": {"start_angle_rad": -0.1}}
    a = run_trace(cfg_with(near, {"sim": {"seed": 3}}))
    b = run_trace(cfg_with(near, {"sim": {"seed": 3}}))
    c = run_trace(cfg_with(near, {"sim": {"seed": 4}}))
    assert a == b
    assert a != c


def start_near_contact(plant: DmaPlant, cfg: Config, gamma: float, v_m_s: float, gap_m: float = 3e-3) -> None:
    a, l = cfg.actuator.params(), cfg.bench.link_length_m
    theta = cfg.bench.contact_angle_rad - gap_m / l
    w = v_m_s / l
    plant.dynamics.set_state(
        DmaState(
            sun_angle_rad=(1 - gamma) * theta / a.sun.r,
            ring_angle_rad=gamma * theta / a.ring.r,
            sun_speed_rad_s=(1 - gamma) * w / a.sun.r,
            ring_speed_rad_s=gamma * w / a.ring.r,
        )
    )


@pytest.mark.parametrize("mode", [Mode.SDA_SUN, Mode.SDA_RING, Mode.DMA])
def test_passive_collision_through_the_plant_matches_the_model(mode: Mode) -> None:
    cfg = cfg_with({"bench": {"contact_angle_rad": 0.1}})
    locked = {Mode.SDA_SUN: "ring", Mode.SDA_RING: "sun", Mode.DMA: None}[mode]
    gamma = {Mode.SDA_SUN: 0.0, Mode.SDA_RING: 1.0, Mode.DMA: gamma_opt(cfg.actuator.params())}[mode]
    plant = DmaPlant(cfg, locked=locked)
    start_near_contact(plant, cfg, gamma, 0.42)
    forces = []
    rate = cfg.sim.prms_rate_hz
    for _ in range(400):
        t = plant.t_s
        k0, k1 = math.floor(t * rate + 1e-9) + 1, math.floor((t + 1e-3) * rate + 1e-9)
        forces += plant.step(1e-3, [k / rate for k in range(k0, k1 + 1)])
    a = cfg.actuator.params()
    v, g = plant.contact_speed_m_s, plant.contact_gamma
    assert 0.38 < v < 0.42 and plant.truth()["contact_speed_m_s"] == v  # friction slowed the approach
    model = simulate_passive_collision(a, cfg.bench.link(), cfg.target.params(), mode=mode, v0_m_s=v, gamma0=g)
    assert max(forces) == pytest.approx(model.peak_force_n, rel=0.01)
    assert 0.0 < plant.first_contact_t_s < 0.01


def test_gravity_at_a_tilt_accelerates_the_free_link() -> None:
    cfg = cfg_with(FRICTIONLESS, QUIET, {"bench": {"tilt_deg": 30.0, "payload_kg": 1.0}})
    plant = DmaPlant(cfg, locked="ring")
    b, a = cfg.bench, cfg.actuator.params()
    j_out = b.link_inertia_kgm2 + b.payload_kg * b.link_length_m**2 + a.sun.inertia_kgm2 / a.sun.r**2
    moment = b.link_mass_kg * b.link_com_m + b.payload_kg * b.link_length_m
    tau_g = moment * 9.80665 * math.sin(math.radians(30.0)) * math.cos(b.start_angle_rad - b.contact_angle_rad)
    plant.step(1e-3)
    assert plant.link_speed_rad_s == pytest.approx(tau_g / j_out * 1e-3, rel=1e-3)


def test_coulomb_friction_holds_the_tilted_link_and_a_level_bench_has_no_gravity() -> None:
    tilted = DmaPlant(cfg_with(QUIET, {"bench": {"tilt_deg": 90.0}}), locked="ring")
    # 2.26 kg · 0.17 m · g · cos(0.6) ≈ 3.1 N·m at the link is 0.0105 N·m at the sun: below 0.019.
    for _ in range(20):
        tilted.step(1e-3)
    assert tilted.link_speed_rad_s == 0.0
    level = DmaPlant(cfg_with(FRICTIONLESS, QUIET))
    for _ in range(20):
        level.step(1e-3)
    assert level.link_speed_rad_s == 0.0 and level.link_angle_rad == pytest.approx(Config().bench.start_angle_rad)


def test_start_at_rest_at_the_start_angle_split_by_gamma() -> None:
    cfg = cfg_with(QUIET, {"experiment": {"gamma": 0.25}})
    plant = DmaPlant(cfg)
    truth = plant.truth()
    assert plant.link_angle_rad == pytest.approx(cfg.bench.start_angle_rad, rel=1e-12)
    assert truth["ring_angle_rad"] * cfg.actuator.params().ring.r == pytest.approx(0.25 * cfg.bench.start_angle_rad)
    assert truth["in_contact"] is False and truth["prms_force_n"] == 0.0 and plant.tip_speed_m_s == 0.0


def test_bad_input_names_the_problem() -> None:
    with pytest.raises(ValueError, match="locked"):
        DmaPlant(cfg_with(), locked="both")  # type: ignore[arg-type]
    plant = DmaPlant(cfg_with())
    with pytest.raises(ValueError, match="outside the step"):
        plant.step(1e-3, [0.5])
    with pytest.raises(ValueError, match="finite"):
        plant.sun_axis.command_current(float("nan"))
