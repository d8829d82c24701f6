"""Identifying the target from a drop's force trace (issue 13 §2, §4).

Traces are synthesised with the adaptive simulation (:func:`simulate_collision`, solve_ivp),
not with the vectorised engine the fit uses, sampled at the PRMS rate with a contact
instant the fit is not told, a resting offset and Gaussian noise. The fit's options are
small here (a few seconds a fit); the CLI's defaults are for real use.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dmadrive.model import TargetParams
from dmadrive.model.collision import simulate_collision
from dmadrive.model.identify import (
    DropSetup,
    FitOptions,
    TraceError,
    drop_speed_m_s,
    drop_trace,
    identify_drop,
    trace_features,
)
from dmadrive.model.sweep import sweep_traces

RATE_HZ = 2000.0
QUICK = FitOptions(popsize=6, maxiter=30, seed=1)


def synthesise(
    mass_kg: float,
    speed_m_s: float,
    target: TargetParams,
    *,
    contact_s: float,
    noise_n: float,
    offset_n: float = 0.0,
    length_s: float = 0.3,
    rate_hz: float = RATE_HZ,
    seed: int = 0,
):
    """A PRMS trace of a drop: (t, force) at ``rate_hz``, contact at ``contact_s``."""
    ref = simulate_collision(mass_kg, target, speed_m_s, gravity=True, duration_s=length_s, rtol=1e-10)
    t = np.arange(0.0, length_s, 1.0 / rate_hz)
    f = np.interp(t - contact_s, ref.t_s, ref.force_n, left=0.0)
    rng = np.random.default_rng(seed)
    return t, f + offset_n + rng.normal(0.0, noise_n, t.size)


def test_traces_of_the_vectorised_engine_match_the_adaptive_simulation() -> None:
    target = TargetParams(k_h=10_000.0, m_h=0.42, k_d=250_000.0, c_d=50.0)
    ref = simulate_collision(5.0, target, 0.6, gravity=True, rtol=1e-10)
    t = ref.t_s[ref.t_s < 0.999 * ref.duration_s]
    f = sweep_traces(5.0, 10_000.0, 0.6, t, m_h_kg=0.42, k_d_n_per_m=250_000.0, c_d_n_s_per_m=50.0, gravity=True)
    assert ref.contacts > 1  # separations and re-contacts are in the window
    assert np.max(np.abs(f - ref.force_n[: t.size])) < 1e-4 * ref.peak_force_n
    # several cases, each at its own times, in one call; before contact the plate rests
    times = np.stack([t[:200] - 0.01, t[:200]])
    both = sweep_traces(
        5.0, 10_000.0, 0.6, times, m_h_kg=0.42, k_d_n_per_m=[250_000.0, 250_000.0], c_d_n_s_per_m=50.0, gravity=True
    )
    assert both.shape == (2, 200)
    assert np.all(both[0][times[0] < 0] == 0.0)
    # a shorter window has other step ends: the same trace to the interpolation's error
    np.testing.assert_allclose(both[1], f[:200], atol=1e-4 * ref.peak_force_n)


@pytest.mark.parametrize(
    "mass_kg, speed_m_s, target, contact_s",
    [
        (5.0, 0.5, TargetParams(k_h=10_000.0, m_h=0.42, k_d=250_000.0, c_d=50.0), 0.0437),
        (12.0, drop_speed_m_s(0.02), TargetParams(k_h=50_000.0, m_h=0.55, k_d=420_000.0, c_d=25.0), 0.0712),
    ],
)
def test_recovers_known_parameters_from_a_noisy_trace(mass_kg, speed_m_s, target, contact_s) -> None:
    t, f = synthesise(mass_kg, speed_m_s, target, contact_s=contact_s, noise_n=0.8, offset_n=2.5)
    # each case its own random start of the global stage: the result must not hang on it
    fit = identify_drop(t, f, DropSetup(mass_kg, speed_m_s, target.k_h), options=replace(QUICK, seed=int(mass_kg)))
    assert fit.k_d_n_per_m == pytest.approx(target.k_d, rel=0.10)
    assert fit.m_h_kg == pytest.approx(target.m_h, rel=0.10)
    assert fit.c_d_n_s_per_m == pytest.approx(target.c_d, rel=0.35)
    assert fit.contact_time_s == pytest.approx(contact_s, abs=0.5e-3)  # a sample is 0.5 ms
    assert fit.baseline_n == pytest.approx(2.5, abs=0.3)
    # the residual is the noise, not a misfit, and the uncertainties cover the truth
    assert fit.rms_error_n < 1.3 * 0.8
    assert abs(fit.k_d_n_per_m - target.k_d) < 5 * fit.k_d_sigma_n_per_m + 0.02 * target.k_d
    assert 0 < fit.m_h_sigma_kg < 0.05 * target.m_h
    assert fit.t_s.shape == fit.model_force_n.shape == (fit.samples,)


def test_the_forward_model_is_what_the_fit_reproduces() -> None:
    setup = DropSetup(5.0, 0.5, 10_000.0)
    t = np.arange(0.0, 0.25, 1.0 / RATE_HZ)
    f = drop_trace(t, setup, k_d_n_per_m=300_000.0, c_d_n_s_per_m=40.0, m_h_kg=0.46, contact_time_s=0.05)
    assert np.all(f[t < 0.05] == 0.0) and f.max() > 100.0
    fit = identify_drop(t, f, setup, options=QUICK)
    assert fit.k_d_n_per_m == pytest.approx(300_000.0, rel=0.01)
    assert fit.c_d_n_s_per_m == pytest.approx(40.0, rel=0.02)
    assert fit.rms_error_n < 0.01


def test_refuses_a_trace_without_contact() -> None:
    t = np.arange(0.0, 0.3, 1.0 / RATE_HZ)
    noise = np.random.default_rng(3).normal(0.0, 0.5, t.size) + 1.0
    with pytest.raises(TraceError, match="no contact"):
        identify_drop(t, noise, DropSetup(5.0, 0.5, 10_000.0), options=QUICK)
    with pytest.raises(TraceError, match="no contact"):
        trace_features(t, np.zeros_like(t))


def test_refuses_clipped_short_and_malformed_traces() -> None:
    target = TargetParams(k_h=10_000.0)
    t, f = synthesise(5.0, 0.5, target, contact_s=0.04, noise_n=0.2)
    with pytest.raises(TraceError, match="clipped"):
        trace_features(t, np.minimum(f, 120.0))
    peak = int(np.argmax(f))
    with pytest.raises(TraceError, match="too short: it ends"):
        trace_features(t[: peak + 2], f[: peak + 2])
    rise = int(np.argmax(f > 5.0))
    with pytest.raises(TraceError, match="before contact"):
        trace_features(t[rise - 2 :], f[rise - 2 :])
    t_long, f_long = synthesise(5.0, 0.5, target, contact_s=0.1, noise_n=0.2)
    with pytest.raises(TraceError, match="too coarse"):  # 100 Hz: four samples up to the peak
        trace_features(t_long[::20], f_long[::20])
    with pytest.raises(TraceError, match="times must increase"):
        trace_features(t[::-1], f)
    bad = f.copy()
    bad[7] = np.nan
    with pytest.raises(TraceError, match="sample 7"):
        trace_features(t, bad)


def test_setup_is_checked() -> None:
    with pytest.raises(ValueError, match="speed_m_s"):
        DropSetup(5.0, 0.0, 10_000.0)
    with pytest.raises(ValueError, match="height"):
        drop_speed_m_s(-1.0)
    assert drop_speed_m_s(0.0127) == pytest.approx(0.4992, rel=1e-3)
