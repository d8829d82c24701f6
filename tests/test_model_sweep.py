"""The vectorised exact sweep against the adaptive simulation (issue 2 §2: within 0.5 %
on peak force), and its plumbing."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from dmadrive.model import PaddingParams, TargetParams
from dmadrive.model.collision import closed_form_collision, simulate_collision
from dmadrive.model.sweep import closed_form_sweep, sweep_collisions

# (m_r, k_h, v0, gravity, c_act, F_c, padding): the study's corners, a bench-like robot
# with friction, a padded one and a stick–slip one
CASES = [
    (5.0, 10e3, 0.2, True, 0.0, 0.0, None),
    (5.0, 150e3, 1.0, True, 0.0, 0.0, None),
    (20.0, 150e3, 0.5, True, 0.0, 0.0, None),
    (12.0, 50e3, 0.5, True, 0.0, 0.0, None),
    (20.0, 10e3, 1.0, False, 0.0, 0.0, None),
    (11.1, 10e3, 0.4, False, 36.6, 15.3, None),
    (39.7, 50e3, 0.5, False, 81.9, 11.7, None),
    (14.9, 150e3, 0.3, False, 57.2, 16.6, PaddingParams(80e3, 60.0)),
    (10.0, 10e3, 0.3, False, 0.0, 40.0, None),
    (5.0, 50e3, 0.05, True, 0.0, 30.0, None),
]


@pytest.fixture(scope="module")
def swept() -> list:
    out = []
    for m, k, v, g, c, f, pad in CASES:
        r = sweep_collisions(m, k, v, gravity=g, c_act_n_s_per_m=c, coulomb_n=f, padding=pad)
        out.append(r)
    return out


@pytest.mark.parametrize("i", range(len(CASES)))
def test_agrees_with_the_adaptive_simulation(swept, i: int) -> None:
    m, k, v, g, c, f, pad = CASES[i]
    ref = simulate_collision(m, TargetParams(k_h=k), v, gravity=g, c_act_n_s_per_m=c, coulomb_n=f, padding=pad)
    r = swept[i]
    assert float(r.peak_force_n) == pytest.approx(ref.peak_force_n, rel=0.005)
    # in practice far closer, and the same peak (not a different bounce)
    assert float(r.peak_force_n) == pytest.approx(ref.peak_force_n, rel=1e-5)
    assert float(r.time_to_peak_s) == pytest.approx(ref.time_to_peak_s, abs=1e-5)
    # a detachment shorter than a step may be seen by one engine and not the other
    assert abs(int(r.contacts) - ref.contacts) <= 1
    assert float(r.duration_s) == pytest.approx(ref.duration_s)


def test_many_cases_at_once_equal_one_at_a_time() -> None:
    m = np.array([5.0, 12.0, 20.0])[:, None, None]
    k = np.array([10e3, 150e3])[None, :, None]
    v = np.array([0.2, 1.0])[None, None, :]
    grid = sweep_collisions(m, k, v, gravity=True)
    assert grid.peak_force_n.shape == (3, 2, 2)
    for idx in [(0, 0, 0), (1, 1, 1), (2, 0, 1)]:
        one = sweep_collisions(m.flat[idx[0]], k.flat[idx[1]], v.flat[idx[2]], gravity=True)
        assert grid.peak_force_n[idx] == pytest.approx(float(one.peak_force_n), rel=1e-12)
        assert grid.time_to_peak_s[idx] == pytest.approx(float(one.time_to_peak_s), rel=1e-12)


def test_chunks_and_progress() -> None:
    m = np.linspace(5, 20, 7)
    seen: list[float] = []
    whole = sweep_collisions(m, 50e3, 0.5, gravity=True)
    chunked = sweep_collisions(m, 50e3, 0.5, gravity=True, chunk_size=3, progress=seen.append)
    np.testing.assert_allclose(chunked.peak_force_n, whole.peak_force_n, rtol=1e-12)
    assert seen[-1] == 1.0 and all(b >= a for a, b in itertools.pairwise(seen))


def test_explicit_window() -> None:
    short = sweep_collisions(12.0, 50e3, 0.5, gravity=True, duration_s=0.01)
    assert float(short.duration_s) == 0.01
    assert float(short.time_to_peak_s) == pytest.approx(0.01)  # still rising at the end
    ref = simulate_collision(12.0, TargetParams(k_h=50e3), 0.5, gravity=True, duration_s=0.01)
    assert float(short.peak_force_n) == pytest.approx(ref.peak_force_n, rel=1e-6)


def test_closed_form_sweep_is_the_closed_form() -> None:
    peaks, times = closed_form_sweep(
        np.array([5.0, 20.0]), 50e3, 0.5, gravity=True, c_extra_n_s_per_m=20.0, coulomb_n=3.0
    )
    for i, m in enumerate((5.0, 20.0)):
        one = closed_form_collision(m, TargetParams(k_h=50e3), 0.5, gravity=True, c_extra_n_s_per_m=20.0, coulomb_n=3.0)
        assert peaks[i] == pytest.approx(one.peak_force_n)
        assert times[i] == pytest.approx(one.time_to_peak_s)


def test_bad_case_is_named() -> None:
    with pytest.raises(ValueError, match="case 1: robot mass m_r: must be > 0"):
        sweep_collisions(np.array([5.0, -1.0]), 50e3, 0.5)
    with pytest.raises(ValueError, match="target k_h: must be > 0"):
        sweep_collisions(5.0, 0.0, 0.5)


def test_a_partial_weight_agrees_too() -> None:
    # the bench link with a payload along gravity: only M_pl g pushes, on m_r = 16.9 kg
    m_r, weight = 16.87, 2.0 * 9.80665
    ref = simulate_collision(m_r, TargetParams(k_h=50e3), 0.5, c_act_n_s_per_m=57.2, coulomb_n=16.6, weight_n=weight)
    r = sweep_collisions(m_r, 50e3, 0.5, c_act_n_s_per_m=57.2, coulomb_n=16.6, weight_n=weight)
    assert float(r.peak_force_n) == pytest.approx(ref.peak_force_n, rel=1e-5)
    assert float(r.duration_s) == pytest.approx(ref.duration_s)
    level = simulate_collision(m_r, TargetParams(k_h=50e3), 0.5, c_act_n_s_per_m=57.2, coulomb_n=16.6)
    assert level.peak_force_n < ref.peak_force_n < level.peak_force_n + 2 * weight
