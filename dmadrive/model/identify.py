"""Identifying the PRMS target from a drop: k_d, c_d, m_h and the contact instant (pure).

A mass m_r falls onto the target (along gravity) and arrives at v₀; the target's spring
k_h is known. The force trace F_s(t) that the PRMS measured is fitted with the switching
contact model of :mod:`.collision` (separations and re-contacts included), evaluated
exactly by :func:`.sweep.sweep_traces` for a whole population of candidates at once:

    F_model(t) = b                           t < t_c   (b: the resting level, measured)
    F_model(t) = b + k_h x_h(t − t_c)        t ≥ t_c   (x_h of the model with k_d, c_d, m_h)

The trace starts some time before contact and carries noise, so t_c is a parameter like
the others, bounded by where the force visibly starts to rise. The fit runs in two stages:

1. global: :func:`scipy.optimize.differential_evolution` over physically sensible bounds
   (k_d and c_d on a log scale), every generation one vectorised model call;
2. local: :func:`scipy.optimize.least_squares` from the best member, with a Jacobian of
   forward differences computed in one vectorised call; the parameters' standard errors
   come from that Jacobian, σ² (JᵀJ)⁻¹ with σ² the residual variance.

Only the window that carries the first impact is fitted (from a little before the rise
to a while after the force first falls back): what follows is flight and bounces, which
say more about the drop (a tilted release, a spinning ball) than about the target.

Units: SI (N, m, s, kg, N/m, N·s/m). Force compression-positive, as the PRMS reports it.
Errors are :class:`TraceError` (a ValueError): the trace cannot be fitted, and says why.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.optimize import differential_evolution, least_squares

from .params import STANDARD_GRAVITY_M_S2
from .sweep import sweep_traces

#: fewest samples before the rise: the resting level and the noise come from them
MIN_LEAD_SAMPLES = 5
#: fewest samples from the rise to the peak: fewer cannot shape a pulse
MIN_RISE_SAMPLES = 6
#: fewest samples after the peak: the fall is what tells damping from stiffness
MIN_TAIL_SAMPLES = 4
#: this many samples in a row at the maximum: the sensor (or its ADC) clipped
CLIP_RUN = 3
#: the force must rise this far above the resting level (N), and above 10 σ of the noise
MIN_CONTACT_N = 1.0
#: the rise: the first sample this many σ of the noise, and this share of the peak, above rest
RISE_SIGMAS = 5.0
RISE_SHARE = 0.02
#: the first impact ends where the force falls below this share of the peak after it
PULSE_END_SHARE = 0.05


class TraceError(ValueError):
    """A force trace that cannot be fitted; the message says what is wrong with it."""


@dataclass(frozen=True)
class FitBounds:
    """The search box: physically sensible ranges for a PRMS-like target (MODEL.md §3:
    k_d ≈ 330 000 N/m, c_d ≈ 34 N·s/m, m_h 0.42–0.50 kg), wide enough for other
    soft layers and plates. Each (low, high)."""

    k_d_n_per_m: tuple[float, float] = (2.0e4, 5.0e6)
    c_d_n_s_per_m: tuple[float, float] = (0.5, 2000.0)
    m_h_kg: tuple[float, float] = (0.05, 5.0)

    def __post_init__(self) -> None:
        for name, (lo, hi) in asdict(self).items():
            if not (0.0 < lo < hi and math.isfinite(hi)):
                raise ValueError(f"bounds {name}: need 0 < low < high, got ({lo}, {hi})")


@dataclass(frozen=True)
class FitOptions:
    """How hard the fit works. The defaults are for real use; tests pass smaller ones.

    ``popsize``: differential evolution's population per parameter (4 parameters);
    ``maxiter``: its generations at most; ``tol``: its relative convergence tolerance;
    ``seed``: its random source; ``global_steps_per_period`` and ``steps_per_period``:
    exact model steps per period of the fastest mode in the global and the local stage
    (the global stage only has to find the right basin, and its cost is in proportion);
    ``polish``: run the local stage (needed for the uncertainties)."""

    popsize: int = 12
    maxiter: int = 120
    tol: float = 1e-3
    seed: int = 0
    global_steps_per_period: int = 8
    steps_per_period: int = 16
    polish: bool = True

    def __post_init__(self) -> None:
        if (
            self.popsize < 4
            or self.maxiter < 1
            or not self.tol > 0
            or min(self.steps_per_period, self.global_steps_per_period) < 4
        ):
            raise ValueError(
                f"fit options: need popsize >= 4, maxiter >= 1, tol > 0, steps per period >= 4, got {self}"
            )


@dataclass(frozen=True)
class DropSetup:
    """What is known of the drop: the falling mass (kg), its speed at contact (m/s, > 0)
    and the PRMS spring k_h (N/m)."""

    mass_kg: float
    speed_m_s: float
    k_h_n_per_m: float

    def __post_init__(self) -> None:
        for name in ("mass_kg", "speed_m_s", "k_h_n_per_m"):
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"{name}: must be > 0, got {value}")


def drop_speed_m_s(height_m: float) -> float:
    """Speed at contact of a mass released at rest ``height_m`` above the target, m/s
    (free fall, no drag): v₀ = √(2 g h)."""
    if not (height_m > 0 and math.isfinite(height_m)):
        raise ValueError(f"height: must be > 0, got {height_m}")
    return math.sqrt(2.0 * STANDARD_GRAVITY_M_S2 * height_m)


@dataclass(frozen=True)
class TraceFeatures:
    """What the checks read off a trace before the fit (indices into the trace)."""

    baseline_n: float
    noise_n: float
    rise_index: int
    peak_index: int
    peak_n: float
    start_index: int
    end_index: int


@dataclass(frozen=True)
class Identification:
    """The fitted target and contact instant, with 1-σ standard errors (same units).

    ``rms_error_n`` is the RMS of the residuals over the fitted window
    [``window_start_s``, ``window_end_s``]; ``noise_n`` the RMS noise of the resting
    trace before contact (a good fit has rms_error_n close to it); ``baseline_n`` the
    resting level the model sits on. ``model_force_n`` is the fitted model at ``t_s``
    (the window's sample times), for plots."""

    k_d_n_per_m: float
    c_d_n_s_per_m: float
    m_h_kg: float
    contact_time_s: float
    k_d_sigma_n_per_m: float
    c_d_sigma_n_s_per_m: float
    m_h_sigma_kg: float
    contact_time_sigma_s: float
    rms_error_n: float
    noise_n: float
    baseline_n: float
    peak_force_n: float
    window_start_s: float
    window_end_s: float
    samples: int
    generations: int
    model_calls: int
    mass_kg: float
    speed_m_s: float
    k_h_n_per_m: float
    t_s: np.ndarray = field(repr=False)
    model_force_n: np.ndarray = field(repr=False)

    def as_dict(self) -> dict[str, float | int]:
        """The figures (no arrays), JSON-ready."""
        out = asdict(self)
        out.pop("t_s")
        out.pop("model_force_n")
        return out


# --------------------------------------------------------------------------- checks


def _mad(x: np.ndarray) -> float:
    """The standard deviation of Gaussian noise, estimated from the median absolute deviation."""
    return 1.4826 * float(np.median(np.abs(x - np.median(x))))


def _longest_run(mask: np.ndarray) -> int:
    best = run = 0
    for flag in mask:
        run = run + 1 if flag else 0
        best = max(best, run)
    return best


def trace_features(t_s: np.ndarray, force_n: np.ndarray, *, min_contact_n: float = MIN_CONTACT_N) -> TraceFeatures:
    """Check a trace and find its resting level, noise, rise, peak and first impact.

    Raises :class:`TraceError` for: times not increasing or values not finite, no
    contact (the force never rises clearly above its resting level), a clipped peak,
    a trace that starts after contact or ends before the force falls from its peak, and
    one too coarse to show the rise."""
    t = np.asarray(t_s, dtype=float)
    f = np.asarray(force_n, dtype=float)
    if t.ndim != 1 or t.shape != f.shape:
        raise TraceError(f"trace: time and force must be two columns of one length, got {t.shape} and {f.shape}")
    n = t.size
    if n < MIN_LEAD_SAMPLES + MIN_RISE_SAMPLES + MIN_TAIL_SAMPLES:
        raise TraceError(
            f"trace too short: {n} samples, need at least {MIN_LEAD_SAMPLES + MIN_RISE_SAMPLES + MIN_TAIL_SAMPLES}"
        )
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(f))):
        bad = int(np.flatnonzero(~(np.isfinite(t) & np.isfinite(f)))[0])
        raise TraceError(f"trace: sample {bad} is not a finite number")
    if not np.all(np.diff(t) > 0):
        bad = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise TraceError(f"trace: times must increase, sample {bad} at {t[bad]:.6g} s is not after {t[bad - 1]:.6g} s")
    peak_index = int(np.argmax(f))
    peak = float(f[peak_index])
    # The noise: the smaller of two robust estimates, from sample-to-sample differences
    # (the pulse is a minority of them at a fine rate) and from the start of the trace
    # (at rest, if the trace is any good); a contact stands out of it and of the level
    # of most of the trace.
    head = f[: max(MIN_LEAD_SAMPLES, n // 10)]
    noise_all = min(_mad(np.diff(f)) / math.sqrt(2.0), _mad(head))
    typical = float(np.median(f))
    if not peak - typical > max(10.0 * noise_all, min_contact_n):
        raise TraceError(
            f"no contact in the trace: the force never rises above its resting level "
            f"({typical:.3g} N) by more than {peak - typical:.3g} N (noise {noise_all:.2g} N)"
        )
    at_max = np.abs(f - peak) <= max(1e-9, 1e-9 * abs(peak))
    if _longest_run(at_max) >= CLIP_RUN:
        raise TraceError(
            f"trace clipped: {int(at_max.sum())} samples sit at the maximum {peak:.6g} N "
            "(the sensor saturated; drop a lighter mass or from lower)"
        )
    # The resting level: the median of the first half of what comes before the force is
    # halfway up (robust to the start of the rise being in it), then again before the rise.
    half = int(np.argmax(f > 0.5 * (peak + float(np.median(f[: max(peak_index, 1)])))))
    if half < 2 * MIN_LEAD_SAMPLES:
        raise TraceError(
            f"trace too short before contact: the force is halfway up at sample {half}, need at "
            f"least {MIN_LEAD_SAMPLES} samples at rest before the rise"
        )
    lead = f[: half // 2]
    baseline = float(np.median(lead))
    noise = _mad(lead)
    amplitude = peak - baseline
    rise = int(np.argmax(f - baseline > max(RISE_SIGMAS * noise, RISE_SHARE * amplitude)))
    if rise < MIN_LEAD_SAMPLES:
        raise TraceError(
            f"trace too short before contact: the force rises at sample {rise}, need at "
            f"least {MIN_LEAD_SAMPLES} samples at rest before it"
        )
    pre = f[: max(rise - 2, 1)]  # the resting level again, from all the rest before the rise
    third = max(len(pre) // 3, 1)
    drift = abs(float(np.mean(pre[-third:])) - float(np.mean(pre[:third])))
    if drift > max(4.0 * noise_all, RISE_SHARE * amplitude):
        raise TraceError(
            f"trace too short before contact: the force already drifts by {drift:.3g} N before it "
            "rises (it should start at rest, some time before contact)"
        )
    baseline = float(np.median(pre))
    noise = float(np.std(pre))
    if peak_index - rise < MIN_RISE_SAMPLES:
        raise TraceError(
            f"trace too coarse: {peak_index - rise} samples from the rise to the peak, need at "
            f"least {MIN_RISE_SAMPLES} (sample the PRMS faster)"
        )
    if n - 1 - peak_index < MIN_TAIL_SAMPLES:
        raise TraceError(
            f"trace too short: it ends {n - 1 - peak_index} samples after the peak, need at "
            f"least {MIN_TAIL_SAMPLES} (record longer after contact)"
        )
    below = np.flatnonzero(f[peak_index:] - baseline < PULSE_END_SHARE * amplitude)
    pulse_end = peak_index + int(below[0]) if below.size else n - 1
    # the window: as many samples before the rise as the rise takes (at least 10), and a
    # quarter of the pulse after it ends (the flight that follows is zero force: it
    # shows the separation)
    start = max(0, rise - max(10, peak_index - rise))
    end = min(n - 1, pulse_end + max(MIN_TAIL_SAMPLES, (pulse_end - rise) // 4))
    return TraceFeatures(baseline, noise, rise, peak_index, peak, start, end)


# --------------------------------------------------------------------------- the fit


class _Problem:
    """The fit in unit coordinates u ∈ [0, 1]⁴: (log k_d, log c_d, m_h, t_c), each
    mapped linearly onto its bound (so that differences and steps are of one size)."""

    def __init__(
        self,
        setup: DropSetup,
        t: np.ndarray,
        y: np.ndarray,
        bounds: FitBounds,
        t_c_range: tuple[float, float],
        steps_per_period: int,
    ) -> None:
        self.setup, self.t, self.y = setup, t, y
        self.lo = np.array(
            [math.log(bounds.k_d_n_per_m[0]), math.log(bounds.c_d_n_s_per_m[0]), bounds.m_h_kg[0], t_c_range[0]]
        )
        self.hi = np.array(
            [math.log(bounds.k_d_n_per_m[1]), math.log(bounds.c_d_n_s_per_m[1]), bounds.m_h_kg[1], t_c_range[1]]
        )
        self.steps_per_period = steps_per_period
        self.calls = 0

    def physical(self, u: np.ndarray) -> np.ndarray:
        """(k_d, c_d, m_h, t_c) of unit coordinates u (..., 4)."""
        p = self.lo + np.asarray(u) * (self.hi - self.lo)
        return np.concatenate([np.exp(p[..., :2]), p[..., 2:]], axis=-1)

    def dphysical_du(self, u: np.ndarray) -> np.ndarray:
        p = self.physical(u)
        span = self.hi - self.lo
        return np.array([p[0] * span[0], p[1] * span[1], span[2], span[3]])

    def model(self, u: np.ndarray) -> np.ndarray:
        """Model force above the resting level at the window's times, for u (S, 4): (S, m)."""
        p = self.physical(np.atleast_2d(u))
        self.calls += 1
        tau = self.t[None, :] - p[:, 3:4]
        s = self.setup
        return sweep_traces(
            s.mass_kg,
            s.k_h_n_per_m,
            s.speed_m_s,
            tau,
            k_d_n_per_m=p[:, 0],
            c_d_n_s_per_m=p[:, 1],
            m_h_kg=p[:, 2],
            gravity=True,
            steps_per_period=self.steps_per_period,
        )

    def sse(self, u_columns: np.ndarray) -> np.ndarray:
        """Sum of squared residuals for differential evolution's (4, S) population."""
        r = self.model(np.asarray(u_columns).T) - self.y[None, :]
        return np.einsum("sm,sm->s", r, r)

    def residuals(self, u: np.ndarray) -> np.ndarray:
        return self.model(u)[0] - self.y

    def jacobian(self, u: np.ndarray, step: float = 1e-4) -> np.ndarray:
        """Forward differences in unit coordinates, every column in one model call; a
        step that would leave the box goes backward instead."""
        steps = np.where(u + step <= 1.0, step, -step)
        batch = np.vstack([u, u + np.diag(steps)])
        values = self.model(batch)
        return ((values[1:] - values[0]) / steps[:, None]).T


def identify_drop(
    t_s: np.ndarray,
    force_n: np.ndarray,
    setup: DropSetup,
    *,
    bounds: FitBounds = FitBounds(),
    options: FitOptions = FitOptions(),
    progress: Callable[[int, int], None] | None = None,
) -> Identification:
    """Fit k_d, c_d, m_h and the contact instant to a drop's force trace.

    ``t_s``, ``force_n``: the trace (any rate, increasing times, compression-positive
    force in N); ``setup``: the mass, its speed at contact and k_h. ``progress(generation,
    maxiter)`` is called after each generation of the global stage. Raises
    :class:`TraceError` when the trace cannot be fitted."""
    t_all = np.asarray(t_s, dtype=float)
    f_all = np.asarray(force_n, dtype=float)
    feat = trace_features(t_all, f_all)
    window = slice(feat.start_index, feat.end_index + 1)
    t, y = t_all[window], f_all[window] - feat.baseline_n
    # Contact is before the force is visibly up, and not earlier than that by as long as
    # the rise to the peak took: the plate starts from rest, so F_s grows at first like τ²
    # and the first samples after contact hide in the noise (for longer, the noisier).
    t_rise = float(t_all[feat.rise_index])
    rise_time = float(t_all[feat.peak_index]) - t_rise
    t_c_range = (max(float(t[0]), t_rise - rise_time), t_rise)
    problem = _Problem(setup, t, y, bounds, t_c_range, options.global_steps_per_period)

    generation = 0

    def callback(intermediate_result: object) -> None:
        nonlocal generation
        generation += 1
        if progress is not None:
            progress(generation, options.maxiter)

    found = differential_evolution(
        problem.sse,
        [(0.0, 1.0)] * 4,
        popsize=options.popsize,
        maxiter=options.maxiter,
        tol=options.tol,
        seed=options.seed,
        vectorized=True,
        updating="deferred",
        polish=False,
        init="sobol",
        callback=callback,
    )
    u = np.clip(found.x, 0.0, 1.0)
    sigma_u = np.full(4, math.nan)
    problem.steps_per_period = options.steps_per_period
    if options.polish:
        local = least_squares(
            problem.residuals,
            u,
            jac=problem.jacobian,
            bounds=(0.0, 1.0),
            x_scale=1.0,
            xtol=1e-10,
            ftol=1e-10,
            max_nfev=50,
        )
        u = local.x
        jac = problem.jacobian(u)
        dof = max(t.size - 4, 1)
        variance = float(np.sum(problem.residuals(u) ** 2)) / dof
        try:
            cov = variance * np.linalg.inv(jac.T @ jac)
            sigma_u = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        except np.linalg.LinAlgError:
            pass  # a singular Jacobian: some parameter is not determined by the trace (σ stays NaN)
    p = problem.physical(u)
    sigma = np.abs(problem.dphysical_du(u)) * sigma_u
    fitted = problem.model(u)[0]
    rms = float(np.sqrt(np.mean((fitted - y) ** 2)))
    return Identification(
        k_d_n_per_m=float(p[0]),
        c_d_n_s_per_m=float(p[1]),
        m_h_kg=float(p[2]),
        contact_time_s=float(p[3]),
        k_d_sigma_n_per_m=float(sigma[0]),
        c_d_sigma_n_s_per_m=float(sigma[1]),
        m_h_sigma_kg=float(sigma[2]),
        contact_time_sigma_s=float(sigma[3]),
        rms_error_n=rms,
        noise_n=feat.noise_n,
        baseline_n=feat.baseline_n,
        peak_force_n=feat.peak_n - feat.baseline_n,
        window_start_s=float(t[0]),
        window_end_s=float(t[-1]),
        samples=int(t.size),
        generations=int(found.nit),
        model_calls=problem.calls,
        mass_kg=setup.mass_kg,
        speed_m_s=setup.speed_m_s,
        k_h_n_per_m=setup.k_h_n_per_m,
        t_s=t,
        model_force_n=fitted + feat.baseline_n,
    )


def drop_trace(
    t_s: np.ndarray,
    setup: DropSetup,
    *,
    k_d_n_per_m: float,
    c_d_n_s_per_m: float,
    m_h_kg: float,
    contact_time_s: float,
    steps_per_period: int = 16,
) -> np.ndarray:
    """The model's F_s (N) at times ``t_s`` of a drop with contact at ``contact_time_s``:
    0 before it. The forward model of :func:`identify_drop`, for plots and simulated
    benches."""
    tau = np.asarray(t_s, dtype=float) - contact_time_s
    return sweep_traces(
        setup.mass_kg,
        setup.k_h_n_per_m,
        setup.speed_m_s,
        tau,
        k_d_n_per_m=k_d_n_per_m,
        c_d_n_s_per_m=c_d_n_s_per_m,
        m_h_kg=m_h_kg,
        gravity=True,
        steps_per_period=steps_per_period,
    )
