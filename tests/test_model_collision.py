"""The collision models (MODEL.md §2) against the study's figures (MODEL.md §4) and
against their own definitions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from dmadrive.model import STANDARD_GRAVITY_M_S2, TargetParams
from dmadrive.model.collision import closed_form_collision, collision_energy_j, one_mass_peak, simulate_collision

STUDY = TargetParams(k_h=50_000.0, m_h=0.46, k_d=330_000.0, c_d=34.0)

# MODEL.md §4: falling mass at 50 kN/m, 0.5 m/s, along gravity: peak F_s and its time
STUDY_FIGURES = [(5.0, 292.0, 0.019), (12.0, 500.0, None), (20.0, 703.0, 0.041)]


@pytest.fixture(scope="module")
def study_runs() -> dict[float, object]:
    return {m: simulate_collision(m, STUDY, 0.5, gravity=True) for m, _, _ in STUDY_FIGURES}


@pytest.mark.parametrize(("mass", "peak", "time"), STUDY_FIGURES)
def test_simulation_reproduces_the_study(study_runs, mass: float, peak: float, time: float | None) -> None:
    r = study_runs[mass]
    assert r.peak_force_n == pytest.approx(peak, rel=0.05)
    if time is not None:
        assert abs(r.time_to_peak_s - time) <= 0.003


@pytest.mark.parametrize(
    ("mass", "k_h", "speed"),
    [
        (5, 50e3, 0.5),
        (12, 50e3, 0.5),
        (20, 50e3, 0.5),
        (12, 10e3, 0.5),
        (12, 150e3, 0.5),
        (12, 50e3, 0.2),
        (12, 50e3, 1.0),
    ],
)
def test_closed_form_within_5_percent_of_the_simulation(mass: float, k_h: float, speed: float) -> None:
    target = TargetParams(k_h=k_h)
    sim = simulate_collision(mass, target, speed, gravity=True)
    cf = closed_form_collision(mass, target, speed, gravity=True)
    assert cf.peak_force_n == pytest.approx(sim.peak_force_n, rel=0.05)


def _one_mass_numeric(m: float, k: float, c: float, v0: float, x_g: float) -> tuple[float, float]:
    """First maximum of m ẍ + c ẋ + k (x − x_g) = 0 by plain numerical integration."""
    period = 2 * math.pi * math.sqrt(m / k)

    def turning(_t: float, y: np.ndarray) -> float:
        return y[1]

    turning.terminal, turning.direction = True, -1.0
    sol = solve_ivp(lambda t, y: [y[1], -(c * y[1] + k * (y[0] - x_g)) / m], (0, 20 * period), [0.0, v0],
                    events=turning, rtol=1e-12, atol=1e-15)  # fmt: skip
    if not sol.t_events[0].size:
        return sol.y[0, -1], math.inf
    return sol.y_events[0][0][0], sol.t_events[0][0]


@pytest.mark.parametrize("zeta", [0.0, 0.035, 0.5, 0.999, 1.0, 1.5, 4.0])
@pytest.mark.parametrize("x_g", [0.0, 0.004])
def test_one_mass_peak_is_the_first_maximum(zeta: float, x_g: float) -> None:
    m, k, v0 = 12.46, 43_421.0, 0.5
    c = 2 * zeta * math.sqrt(k * m)
    x_max, t_max = one_mass_peak(m, k, c, v0, x_g)
    x_ref, t_ref = _one_mass_numeric(m, k, c, v0, x_g)
    assert not math.isnan(x_max) and not math.isnan(t_max)
    assert x_max == pytest.approx(x_ref, rel=1e-5)
    if math.isfinite(t_max):
        assert t_max == pytest.approx(t_ref, rel=1e-6)
    else:  # no overshoot: x creeps up to x_g (a numerical "turning point" there is noise)
        assert x_max == pytest.approx(x_g)


def test_overdamped_without_overshoot_creeps_to_the_static_force() -> None:
    # a mass set down at rest on a heavily damped spring never overshoots its weight
    m, k = 10.0, 40_000.0
    c = 2 * 5.0 * math.sqrt(k * m)
    x_g = m * STANDARD_GRAVITY_M_S2 / k
    x_max, t_max = one_mass_peak(m, k, c, 0.0, x_g)
    assert x_max == pytest.approx(x_g)
    assert t_max == math.inf


def test_closed_form_is_continuous_through_critical_damping() -> None:
    m, k, v0, x_g = 12.46, 43_421.0, 0.5, 0.003
    c_crit = 2 * math.sqrt(k * m)
    peaks = [one_mass_peak(m, k, c_crit * f, v0, x_g)[0] for f in (1 - 1e-6, 1.0, 1 + 1e-6)]
    assert max(peaks) - min(peaks) < 1e-5 * peaks[1]  # the slope, not a jump between branches


def test_closed_form_with_actuator_damping_never_nan() -> None:
    r = closed_form_collision(14.9, STUDY, 0.5, c_extra_n_s_per_m=50_000.0, coulomb_n=17.0)
    assert math.isfinite(r.peak_force_n) and r.peak_force_n > 0
    assert not math.isnan(r.time_to_peak_s)


def test_closed_form_coulomb_acts_like_a_smaller_weight() -> None:
    m, f_c = 12.0, 30.0
    with_friction = closed_form_collision(m, STUDY, 0.5, gravity=True, coulomb_n=f_c)
    assert with_friction.peak_force_n < closed_form_collision(m, STUDY, 0.5, gravity=True).peak_force_n


def test_trace_is_consistent_with_the_peak(study_runs) -> None:
    r = study_runs[12.0]
    np.testing.assert_allclose(r.force_n, STUDY.k_h * r.plate_position_m)
    i = int(np.argmax(r.force_n))
    assert r.peak_force_n >= r.force_n[i]  # exact turning point, not a sample
    assert r.peak_force_n == pytest.approx(r.force_n[i], rel=1e-3)
    assert r.time_to_peak_s == pytest.approx(r.t_s[i], abs=5e-4)
    assert r.t_s[0] == 0.0 and r.t_s[-1] == pytest.approx(r.duration_s)


def test_contact_force_is_never_negative_and_only_while_compressed(study_runs) -> None:
    for r in study_runs.values():
        delta = r.robot_position_m - r.plate_position_m
        assert np.all(r.contact_force_n >= 0.0)
        assert np.all(delta[r.contact_force_n > 0] > -1e-12)  # δ = 0 at the touch itself


def test_separation_is_when_the_force_would_turn_negative_not_at_zero_length(study_runs) -> None:
    # with damping the layer lets go while still compressed: F_env = k δ + c δ̇ = 0, δ > 0
    r = study_runs[5.0]
    assert r.contacts >= 3  # micro-detachments before the main peak
    touching = r.contact_force_n > 0
    ends = np.flatnonzero(touching[:-1] & ~touching[1:])
    delta = r.robot_position_m - r.plate_position_m
    assert np.any(delta[ends + 1] > 1e-7)


def test_a_falling_mass_bounces_and_lands_again(study_runs) -> None:
    r = study_runs[5.0]
    lifted = np.flatnonzero(r.robot_position_m < -1e-3)
    assert lifted.size  # it rebounds above the first-contact point ...
    assert np.any(r.contact_force_n[lifted[0] :] > 0)  # ... and lands again in the window


def test_coulomb_friction_sticks_without_chattering() -> None:
    # horizontal, a strong Coulomb force: friction stops the robot for good, pressing the
    # target with less than the Coulomb force
    r = simulate_collision(10.0, TargetParams(k_h=10_000.0), 0.3, coulomb_n=40.0, duration_s=0.5)
    v = r.robot_velocity_m_s
    moving = np.flatnonzero(v != 0.0)
    assert r.t_s[moving[-1]] < 0.25  # at rest, exactly, well before the end
    assert v[-1] == 0.0 and 0.0 < r.contact_force_n[-1] <= 40.0
    stops = np.count_nonzero((v[:-1] != 0.0) & (v[1:] == 0.0))
    assert 1 <= stops <= 6  # a few sticks, no chattering
    assert r.t_s.size < 20_000  # and no tiny steps around ẋ = 0


def test_stick_then_slip_under_gravity() -> None:
    # friction above the weight: at rest the mass sticks; friction below: it slides on
    heavy_friction = simulate_collision(5.0, STUDY, 0.05, gravity=True, coulomb_n=200.0, duration_s=0.1)
    assert heavy_friction.robot_velocity_m_s[-1] == 0.0
    light = simulate_collision(5.0, STUDY, 0.05, gravity=True, coulomb_n=10.0, duration_s=0.1)
    assert light.peak_force_n > heavy_friction.peak_force_n


def test_energy_is_needed_from_a_trace() -> None:
    with pytest.raises(ValueError, match="trace"):
        collision_energy_j(5.0, STUDY, closed_form_collision(5.0, STUDY, 0.5))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"m_r_kg": -1.0}, "robot mass m_r: must be > 0, got -1.0"),
        ({"target": TargetParams(k_h=0.0)}, "target k_h: must be > 0, got 0.0"),
        ({"v0_m_s": -0.1}, "speed v0: must be >= 0"),
        ({"target": TargetParams(c_d=-1.0)}, "target c_d: must be >= 0"),
    ],
)
def test_bad_input_names_the_value(kwargs: dict, message: str) -> None:
    args = {"m_r_kg": 5.0, "target": STUDY, "v0_m_s": 0.5} | kwargs
    for run in (closed_form_collision, simulate_collision):
        with pytest.raises(ValueError, match=message.replace("(", r"\(")):
            run(**args)
    with pytest.raises(ValueError, match="duration: must be > 0"):
        simulate_collision(5.0, STUDY, 0.5, duration_s=0.0)
