"""Many collisions at once: the exact piecewise-linear solution, vectorised over cases.

Every phase of the switching model (:class:`~.collision.LinearContactModel`) is linear
with a constant input, so over a step h its solution is exactly z(t + h) = e^(Ā h) z(t).
All cases advance together, each with its own h (a fixed fraction of its fastest period)
and its own phase. Where an event fires over a step (its function is ≥ 0 at the step's
end), the step is re-done from its start with the Taylor polynomial of e^(Ā τ) z (on a
scaled state, where 16 terms reach rounding error within a step); a scan and a few
Illinois iterations find the event time, the phase switches, and the rest of the step
follows in the new phase. Turning points of the plate (ẋ_h = 0 going back) that may be a
new peak are located the same way, so peaks and their times are exact, not sampled.
Each case keeps its own step count, so that the cases where an event fired can wait a few
rounds and be resolved together; cases run in chunks to bound memory.

:func:`sweep_traces` runs the same engine and keeps the plate's state at every step end:
the force traces themselves, for fitting a model to a measured trace (:mod:`.identify`).

It computes what :func:`~.collision.simulate_collision` computes (same phases, same
switching rules, same default window, an event seen when its function has changed sign
at the end of a step); the two agree to about 1e-9 in peak force over the study's grid.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import numpy as np

from .collision import (
    CONTACT_EVENT,
    FRICTION_EVENT,
    LinearContactModel,
    check_case,
    default_window_s,
    gravity_m_s2,
    one_mass_peak,
    robot_acceleration_m_s2,
)
from .padding import padded_layer, series
from .params import PaddingParams, TargetParams

TAYLOR_TERMS = 16
ROOT_ITERATIONS = 4
SCAN_POINTS = 16
_SCAN = np.linspace(0.0, 1.0, SCAN_POINTS + 1)
MAX_EVENTS_PER_STEP = 32
RESOLVE_EVERY = 8


@dataclass(frozen=True, eq=False)
class SweepResult:
    """Arrays of the broadcast shape of the inputs: ``peak_force_n`` (peak of F_s, N),
    ``time_to_peak_s`` (from first contact), ``contacts`` (contact phases),
    ``duration_s`` (the simulated window)."""

    peak_force_n: np.ndarray
    time_to_peak_s: np.ndarray
    contacts: np.ndarray
    duration_s: np.ndarray


@dataclass(frozen=True, eq=False)
class _Grid:
    shape: tuple[int, ...]
    m_r: np.ndarray
    k_h: np.ndarray
    v0: np.ndarray
    m_h: np.ndarray
    k_d: np.ndarray
    c_d: np.ndarray
    c_act: np.ndarray
    coulomb: np.ndarray


def _grid(m_r_kg, k_h_n_per_m, v0_m_s, m_h_kg, k_d_n_per_m, c_d_n_s_per_m, c_act_n_s_per_m, coulomb_n) -> _Grid:
    arrays = np.broadcast_arrays(
        *(
            np.asarray(v, dtype=float)
            for v in (m_r_kg, k_h_n_per_m, v0_m_s, m_h_kg, k_d_n_per_m, c_d_n_s_per_m, c_act_n_s_per_m, coulomb_n)
        )
    )
    flat = [a.ravel() for a in arrays]
    g = _Grid(arrays[0].shape, *flat)
    for i in range(g.m_r.size):  # every case must be valid; name the first bad one
        target = TargetParams(g.k_h[i], g.m_h[i], g.k_d[i], g.c_d[i])
        try:
            check_case(g.m_r[i], target, g.v0[i], c_act_n_s_per_m=g.c_act[i], coulomb_n=g.coulomb[i])
        except ValueError as exc:
            raise ValueError(f"case {i}: {exc}") from None
    return g


def _broadcast(values, g: _Grid) -> np.ndarray:
    out = np.broadcast_to(np.asarray(values, dtype=float), g.shape).ravel()
    if not np.all(np.isfinite(out)):
        raise ValueError("weight along the contact: must be finite")
    return out


def _accel(g: _Grid, gravity: bool, weight_n) -> np.ndarray:
    """The robot's acceleration from gravity per case (see robot_acceleration_m_s2)."""
    return robot_acceleration_m_s2(g.m_r, gravity, None if weight_n is None else _broadcast(weight_n, g))


def sweep_collisions(
    m_r_kg,
    k_h_n_per_m,
    v0_m_s,
    *,
    m_h_kg=0.46,
    k_d_n_per_m=330_000.0,
    c_d_n_s_per_m=34.0,
    gravity: bool = False,
    c_act_n_s_per_m=0.0,
    coulomb_n=0.0,
    padding: PaddingParams | None = None,
    weight_n=None,
    duration_s=None,
    steps_per_period: int = 16,
    chunk_size: int = 4096,
    progress: Callable[[float], None] | None = None,
) -> SweepResult:
    """The switching simulation for every combination of the (broadcast) inputs at once.

    Arguments are floats or numpy arrays that broadcast together (use ``np.meshgrid`` or
    ``[:, None, None]`` indexing for a full grid). Units as in
    :func:`~.collision.simulate_collision`. ``duration_s`` None: the same default window
    per case. ``steps_per_period`` is the number of exact steps per period of the fastest
    mode; it only limits how short a micro-detachment can be and still be seen. Cases run
    in equal chunks of at most ``chunk_size`` (memory: about 40 kB a case with Coulomb
    friction, 13 kB without); ``progress(fraction)`` is called as the work advances, with
    the fraction done in [0, 1].
    """
    g = _grid(m_r_kg, k_h_n_per_m, v0_m_s, m_h_kg, k_d_n_per_m, c_d_n_s_per_m, c_act_n_s_per_m, coulomb_n)
    k_c, c_c = padded_layer(g.k_d, g.c_d, padding)
    accel = _accel(g, gravity, weight_n)
    model = LinearContactModel(g.m_r, g.k_h, g.m_h, k_c, c_c, g.c_act, accel, g.coulomb)
    if duration_s is None:
        duration = default_window_s(g.m_r + g.m_h, series(k_c, g.k_h), g.v0, accel_m_s2=accel)
    else:
        duration = np.broadcast_to(np.asarray(duration_s, dtype=float), g.shape).ravel().copy()
        if not np.all(duration > 0):
            raise ValueError(f"duration: must be > 0, got {duration.min()}")
    n = g.m_r.size
    peak, t_peak, contacts = np.empty(n), np.empty(n), np.empty(n, dtype=np.int64)
    bounds = np.linspace(0, n, -(-n // chunk_size) + 1).astype(int)  # equal chunks
    for start, stop in itertools.pairwise(bounds):
        part = slice(start, stop)
        report = None
        if progress is not None:
            report = lambda fraction, start=start, stop=stop: progress((start + fraction * (stop - start)) / n)  # noqa: E731
        engine = _Engine(_take(model, part), duration[part], steps_per_period)
        peak[part], t_peak[part], contacts[part] = engine.run(g.v0[part], report)
    return SweepResult(
        peak.reshape(g.shape), t_peak.reshape(g.shape), contacts.reshape(g.shape), duration.reshape(g.shape)
    )


def closed_form_sweep(
    m_r_kg,
    k_h_n_per_m,
    v0_m_s,
    *,
    m_h_kg=0.46,
    k_d_n_per_m=330_000.0,
    c_d_n_s_per_m=34.0,
    gravity: bool = False,
    c_extra_n_s_per_m=0.0,
    coulomb_n=0.0,
    padding: PaddingParams | None = None,
    weight_n=None,
) -> tuple[np.ndarray, np.ndarray]:
    """The closed form (:func:`~.collision.closed_form_collision`) over broadcast inputs:
    (peak force N, time to peak s) arrays."""
    g = _grid(m_r_kg, k_h_n_per_m, v0_m_s, m_h_kg, k_d_n_per_m, c_d_n_s_per_m, c_extra_n_s_per_m, coulomb_n)
    k_c, c_c = padded_layer(g.k_d, g.c_d, padding)
    k_eff = np.atleast_1d(series(k_c, g.k_h))
    c_eff = np.atleast_1d(c_c) + g.c_act
    m_eff = g.m_r + g.m_h
    push = m_eff * gravity_m_s2(gravity) if weight_n is None else _broadcast(weight_n, g)
    x_g = (push - g.coulomb) / k_eff
    out = np.array([one_mass_peak(m, k, c, v, x) for m, k, c, v, x in zip(m_eff, k_eff, c_eff, g.v0, x_g, strict=True)])
    return (k_eff * out[:, 0]).reshape(g.shape), out[:, 1].reshape(g.shape)


def sweep_traces(
    m_r_kg,
    k_h_n_per_m,
    v0_m_s,
    t_s,
    *,
    m_h_kg=0.46,
    k_d_n_per_m=330_000.0,
    c_d_n_s_per_m=34.0,
    gravity: bool = False,
    c_act_n_s_per_m=0.0,
    coulomb_n=0.0,
    padding: PaddingParams | None = None,
    weight_n=None,
    steps_per_period: int = 16,
    chunk_size: int = 4096,
) -> np.ndarray:
    """F_s = k_h x_h (N) of every case at the times ``t_s`` after first contact (s).

    The parameters are those of :func:`sweep_collisions` and broadcast to a shape S of
    cases; ``t_s`` has shape (m,) (the same times for every case) or S + (m,) (each case
    its own). Returns shape S + (m,). Before contact (t < 0) the plate rests: 0 N. Each
    case is simulated exactly over [0, its last time]; between the exact step ends the
    trace is the cubic Hermite interpolant of x_h and ẋ_h (ẋ_h is continuous through every
    switch, so the interpolant's error is O(h⁴)): at 16 steps per fastest period it stays
    within 1e-4 of the peak force of the adaptive simulation in the tests.
    """
    g = _grid(m_r_kg, k_h_n_per_m, v0_m_s, m_h_kg, k_d_n_per_m, c_d_n_s_per_m, c_act_n_s_per_m, coulomb_n)
    times = np.asarray(t_s, dtype=float)
    if times.ndim == 0 or not np.all(np.isfinite(times)):
        raise ValueError("t_s: must be an array of finite times")
    m = times.shape[-1]
    times = np.broadcast_to(times, (*g.shape, m)).reshape(-1, m)
    k_c, c_c = padded_layer(g.k_d, g.c_d, padding)
    accel = _accel(g, gravity, weight_n)
    model = LinearContactModel(g.m_r, g.k_h, g.m_h, k_c, c_c, g.c_act, accel, g.coulomb)
    # a window a hair longer than the last time, so that it falls inside the last step
    duration = np.maximum(times.max(axis=-1), 0.0) * (1.0 + 1e-9) + 1e-9
    n = g.m_r.size
    out = np.empty((n, m))
    bounds = np.linspace(0, n, -(-n // chunk_size) + 1).astype(int)
    for start, stop in itertools.pairwise(bounds):
        part = slice(start, stop)
        engine = _Engine(_take(model, part), duration[part], steps_per_period, record=True)
        engine.run(g.v0[part])
        plate, h = engine.plate_trace()
        out[part] = g.k_h[part, None] * _hermite(plate, h, times[part])
    return out.reshape((*g.shape, m))


def _hermite(plate: np.ndarray, h: np.ndarray, t: np.ndarray) -> np.ndarray:
    """x_h at times t (n, m) from (x_h, ẋ_h) at the step ends k·h (plate: (n, K, 2));
    0 before t = 0."""
    last = np.sum(np.isfinite(plate[:, :, 0]), axis=1) - 1  # each case's own step count
    u = np.clip(t, 0.0, None) / h[:, None]
    k = np.clip(np.floor(u).astype(np.int64), 0, np.maximum(last - 1, 0)[:, None])
    u = u - k
    x0 = np.take_along_axis(plate[:, :, 0], k, axis=1)
    v0 = np.take_along_axis(plate[:, :, 1], k, axis=1) * h[:, None]
    x1 = np.take_along_axis(plate[:, :, 0], k + 1, axis=1)
    v1 = np.take_along_axis(plate[:, :, 1], k + 1, axis=1) * h[:, None]
    u2, u3 = u * u, u * u * u
    x = (2 * u3 - 3 * u2 + 1) * x0 + (u3 - 2 * u2 + u) * v0 + (-2 * u3 + 3 * u2) * x1 + (u3 - u2) * v1
    return np.where(t < 0.0, 0.0, x)


# --------------------------------------------------------------------------- the engine

# Rows of the functionals: z ↦ (F_env as if touching, δ, ẋ_r, x_h, ẋ_h). The state is
# recovered from them as z = [δ + x_h, ẋ_r, x_h, ẋ_h, 1].
FORCE, DELTA, ROBOT_SPEED, PLATE_POSITION, PLATE_SPEED = range(5)


def _take(model: LinearContactModel, idx) -> LinearContactModel:
    """The cases ``idx`` of a model (the arrays are already valid: skip __init__)."""
    out = object.__new__(LinearContactModel)
    for name in ("m_r", "k_h", "m_h", "k_c", "c_c", "c_act", "g", "coulomb", "has_coulomb"):
        setattr(out, name, getattr(model, name)[idx])
    out.n = out.m_r.shape[0]
    return out


def _expm(a: np.ndarray) -> np.ndarray:
    """e^a for a stack of small matrices (..., 5, 5): Taylor series after scaling by 2^-s,
    then s squarings. (scipy's expm loops over a stack in Python; this is one batched
    matmul per term.)"""
    norm = float(np.max(np.abs(a).sum(axis=-2))) if a.size else 0.0
    squarings = max(0, int(np.ceil(np.log2(norm / 0.25)))) if norm > 0.25 else 0
    a = a / 2.0**squarings
    out = np.broadcast_to(np.eye(a.shape[-1]), a.shape).copy()
    term = out.copy()
    for k in range(1, TAYLOR_TERMS):
        term = term @ a / k
        out += term
    for _ in range(squarings):
        out = out @ out
    return out


def _at(coefficients: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Σ_k c_k τ^k for coefficients (n, K, f) at τ of shape (n,) or (n, m): (n, [m,] f)."""
    t = tau if tau.ndim == 2 else tau[:, None]
    powers = np.empty((*t.shape, coefficients.shape[1]))
    powers[..., 0] = 1.0
    for k in range(1, coefficients.shape[1]):
        np.multiply(powers[..., k - 1], t, out=powers[..., k])
    out = powers @ coefficients  # (n, m, K) @ (n, K, f)
    return out if tau.ndim == 2 else out[:, 0]


def _state_from(values: np.ndarray) -> np.ndarray:
    """z = [x_r, ẋ_r, x_h, ẋ_h, 1] from the functionals' values (n, 5)."""
    z = np.empty(values.shape)
    z[:, 0] = values[:, DELTA] + values[:, PLATE_POSITION]
    z[:, 1] = values[:, ROBOT_SPEED]
    z[:, 2] = values[:, PLATE_POSITION]
    z[:, 3] = values[:, PLATE_SPEED]
    z[:, 4] = 1.0
    return z


def _first_rise(fun, tau_end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The first τ in (0, τ_end] where a function rises through 0, for several functions
    of each case at once: ``tau_end`` has shape (n, J), ``fun`` maps τ of shape (n, J, m)
    to the J functions' values there.

    A scan on a uniform grid brackets the earliest crossing, Illinois (regula falsi that
    halves the stale end's value) refines it. Returns (τ, found): τ is the end of the
    bracket where the function is ≥ 0, so that the event has surely happened there;
    ``found`` is False where the function stays negative (τ is then τ_end).
    """
    grid = tau_end[..., None] * _SCAN
    values = fun(grid)
    risen = values >= 0.0
    risen[..., 0] = False  # at τ = 0 a function may sit on zero after the switch it caused
    found = risen.any(axis=-1)
    risen[..., -1] = True
    j = np.maximum(np.argmax(risen, axis=-1), 1)[..., None]
    lo, hi = np.take_along_axis(grid, j - 1, -1)[..., 0], np.take_along_axis(grid, j, -1)[..., 0]
    f_lo, f_hi = np.take_along_axis(values, j - 1, -1)[..., 0], np.take_along_axis(values, j, -1)[..., 0]
    side = np.zeros(tau_end.shape, dtype=np.int8)
    with np.errstate(all="ignore"):
        for _ in range(ROOT_ITERATIONS):
            x = hi - f_hi * (hi - lo) / (f_hi - f_lo)
            x = np.where((x > lo) & (x < hi), x, 0.5 * (lo + hi))
            fx = fun(x[..., None])[..., 0]
            up = fx >= 0.0
            f_lo = np.where(up & (side == 1), 0.5 * f_lo, f_lo)
            f_hi = np.where(~up & (side == -1), 0.5 * f_hi, f_hi)
            hi, f_hi = np.where(up, x, hi), np.where(up, fx, f_hi)
            lo, f_lo = np.where(up, lo, x), np.where(up, f_lo, fx)
            side = np.where(up, 1, -1).astype(np.int8)
    return hi, found


class _Engine:
    """One chunk of cases, sorted longest-first, and their running state."""

    def __init__(
        self, model: LinearContactModel, duration: np.ndarray, steps_per_period: int, *, record: bool = False
    ) -> None:
        n = model.n
        omega = model.fastest_omega_rad_s()
        n_steps = np.maximum(np.ceil(duration * omega / (2.0 * np.pi) * steps_per_period), 1).astype(np.int64)
        self.order = np.argsort(-n_steps, kind="stable")
        self.model = _take(model, self.order)
        self.n_steps, self.duration = n_steps[self.order], duration[self.order]
        self.h = self.duration / self.n_steps
        omega = omega[self.order]
        # Scaled state s = D z, D = diag(ω, 1, ω, 1, 1): position and velocity entries of
        # one size, so that ‖Ã h‖ is about ω h and the Taylor series converges fast.
        self.scale = np.stack([omega, np.ones(n), omega, np.ones(n), np.ones(n)], axis=-1)
        # Without a Coulomb force only the two sliding-forward phases ever occur.
        phases = np.arange(6) if self.model.has_coulomb.any() else np.array([0, 3])
        self.slot_of = np.full(6, -1)
        self.slot_of[phases] = np.arange(phases.size)
        a = self.model.matrices()[:, phases]
        a_scaled = a * self.scale[:, None, :, None] / self.scale[:, None, None, :]
        self.phi = _expm(a_scaled * self.h[:, None, None, None])
        # poly_ops[..., k, :, :] maps a scaled state to the k-th Taylor coefficient of the
        # functionals: F_k(s) = C D⁻¹ Ã^k s / k!
        functionals = np.zeros((n, 5, 5))
        functionals[:, FORCE] = self.model.layer_force_vector()
        functionals[:, DELTA] = self.model.compression_vector()
        functionals[:, ROBOT_SPEED, 1] = functionals[:, PLATE_POSITION, 2] = functionals[:, PLATE_SPEED, 3] = 1.0
        functionals = functionals / self.scale[:, None, :]
        ops = np.empty((n, phases.size, TAYLOR_TERMS, 5, 5))
        term = np.broadcast_to(np.eye(5), a_scaled.shape).copy()
        for k in range(TAYLOR_TERMS):
            if k:
                term = term @ a_scaled / k
            ops[:, :, k] = functionals[:, None] @ term
        self.poly_ops = ops
        self._hit = np.zeros(n, dtype=bool)
        # record: x_h and ẋ_h at the end of every step (column k = time k·h), for traces
        self.plate: np.ndarray | None = np.full((n, int(self.n_steps.max()) + 1, 2), np.nan) if record else None
        self.peak = np.zeros(n)
        self.t_peak = np.zeros(n)
        self.contacts = np.ones(n, dtype=np.int64)

    def run(self, v0: np.ndarray, progress: Callable[[float], None] | None = None):
        """Peak F_s, its time and the contact count of every case, in the input order.

        Each case keeps its own step count. A case whose step fires an event waits, and the
        waiting cases are resolved together every RESOLVE_EVERY rounds: handling events
        costs about the same per call whatever the number of cases, so batching them
        matters more than the few rounds a case waits."""
        model, h, scale = self.model, self.h, self.scale
        self.touching, self.fric, z = model.initial_state(v0[self.order])
        self.s = z * scale
        steps = np.zeros(model.n, dtype=np.int64)
        self._record(np.arange(model.n), steps)
        waiting = np.zeros(model.n, dtype=bool)
        total = float(self.n_steps.sum())
        for round_ in itertools.count():
            if progress is not None and round_ % 64 == 0:
                progress(float(steps.sum()) / total)
            running = steps < self.n_steps
            i = np.flatnonzero(running & ~waiting)
            if i.size:
                self._step(i, steps)
            due = waiting if i.size == 0 or round_ % RESOLVE_EVERY == RESOLVE_EVERY - 1 else None
            if due is not None and due.any():
                j = np.flatnonzero(due)
                self.resolve_events(j, steps[j] * h[j], h[j])
                steps[j] += 1
                self._record(j, steps)
                waiting[j] = False
            elif i.size == 0:
                break
            waiting |= self._hit
            self._hit[:] = False
        z_end = self.s / scale
        self.offer_peak(np.arange(model.n), model.k_h * z_end[:, 2], self.duration)
        if progress is not None:
            progress(1.0)
        inverse = np.argsort(self.order)
        return self.peak[inverse], self.t_peak[inverse], self.contacts[inverse]

    def _step(self, i: np.ndarray, steps: np.ndarray) -> None:
        """One exact step of cases i; those where an event fires are marked in _hit and
        keep their state (their step is redone by resolve_events)."""
        h, scale = self.h[i], self.scale[i]
        touching, fric = self.touching[i], self.fric[i]
        s0 = self.s[i]
        slot = self.slot_of[3 * touching + fric]
        s1 = (self.phi[i, slot] @ s0[:, :, None])[:, :, 0]
        z0, z1 = s0 / scale, s1 / scale
        hit = np.any(_take(self.model, i).event_values(touching, fric, z1) >= 0.0, axis=-1)
        turning = ~hit & self.may_peak(i, z0, z1, h)
        if np.any(turning):
            j = np.flatnonzero(turning)
            poly = self.poly(i[j], slot[j], s0[j])
            speed = poly[:, :, PLATE_SPEED : PLATE_SPEED + 1]
            tau, _ = _first_rise(lambda x: -_at(speed, x[:, 0])[:, None, :, 0], h[j][:, None])
            x_h = _at(poly[:, :, PLATE_POSITION : PLATE_POSITION + 1], tau[:, 0])[:, 0]
            self.offer_peak(i[j], self.model.k_h[i[j]] * x_h, steps[i[j]] * h[j] + tau[:, 0])
        moved = i[~hit]
        self.s[moved] = s1[~hit]
        steps[moved] += 1
        self._record(moved, steps)
        self._hit[i[hit]] = True

    def _record(self, idx: np.ndarray, steps: np.ndarray) -> None:
        if self.plate is not None:
            z = self.s[idx] / self.scale[idx]
            self.plate[idx, steps[idx]] = z[:, 2:4]

    def plate_trace(self) -> tuple[np.ndarray, np.ndarray]:
        """(x_h, ẋ_h) at every step end, shape (n, max steps + 1, 2), and the step h of
        each case, in the input order (after :meth:`run` with ``record``)."""
        assert self.plate is not None, "built without record"
        inverse = np.argsort(self.order)
        return self.plate[inverse], self.h[inverse]

    def poly(self, idx: np.ndarray, slot: np.ndarray, s0: np.ndarray) -> np.ndarray:
        """Taylor coefficients of the functionals from scaled states s0: (n, K, 5)."""
        return (self.poly_ops[idx, slot] @ s0[:, None, :, None])[..., 0]

    def may_peak(self, idx, z0: np.ndarray, z1: np.ndarray, dt: np.ndarray) -> np.ndarray:
        """Cases whose plate turns back between states z0 and z1 and whose F_s there may
        beat the peak so far. The estimate (ẋ_h linear over the interval) is off by far
        less than the 2 % margin, so no new peak is skipped, while the many turning points
        of the plate's oscillation after the peak are not located exactly for nothing."""
        v0, v1 = z0[:, 3], z1[:, 3]
        turns = (v0 > 0.0) & (v1 <= 0.0)
        with np.errstate(all="ignore"):
            rise = 0.5 * v0 * v0 / (v0 - v1) * dt
        estimate = self.model.k_h[idx] * (np.maximum(z0[:, 2], z1[:, 2]) + np.abs(rise))
        return turns & (estimate * 1.02 >= self.peak[idx])

    def offer_peak(self, idx: np.ndarray, force: np.ndarray, t: np.ndarray) -> None:
        better = force > self.peak[idx]
        self.peak[idx[better]] = force[better]
        self.t_peak[idx[better]] = t[better]

    def resolve_events(self, idx: np.ndarray, t0: np.ndarray, h: np.ndarray) -> None:
        """Re-do one step of cases ``idx`` from its start, event by event."""
        elapsed = np.zeros_like(h)
        for first in [True] + [False] * (MAX_EVENTS_PER_STEP - 1):
            touching, fric = self.touching[idx], self.fric[idx]
            slot = self.slot_of[3 * touching + fric]
            poly = self.poly(idx, slot, self.s[idx])
            rest = h - elapsed
            z0 = self.s[idx] / self.scale[idx]
            sub = _take(self.model, idx)
            if not first:
                # the rest of the step is quiet when nothing fires at its end and the
                # plate does not turn into a possible peak: the test of a whole step
                z_rest = _state_from(_at(poly, rest))
                quiet = ~(sub.event_values(touching, fric, z_rest) >= 0.0).any(axis=-1)
                quiet &= ~self.may_peak(idx, z0, z_rest, rest)
                if np.any(quiet):
                    self.s[idx[quiet]] = z_rest[quiet] * self.scale[idx[quiet]]
                    keep = ~quiet
                    idx, t0, h, elapsed, rest = idx[keep], t0[keep], h[keep], elapsed[keep], rest[keep]
                    touching, fric, poly, z0 = touching[keep], fric[keep], poly[keep], z0[keep]
                    if idx.size == 0:
                        return
                    sub = _take(self.model, idx)
            roots, found = _first_rise(
                # _first_rise calls it before the loop moves on, so the loop variables are the current ones.
                lambda x: _event_columns(sub, touching, fric, poly, x),  # noqa: B023
                np.repeat(rest[:, None], 3, axis=1),
            )
            kinds = [CONTACT_EVENT, FRICTION_EVENT]  # the first two columns, in this order
            hit = found[:, kinds]
            # numpy types a reduction over one axis as "scalar or array"; hit is 2-D, so an array.
            any_hit = cast(np.ndarray, hit.any(axis=-1))
            events = np.where(hit, roots[:, kinds], np.inf)
            tau = np.where(any_hit, events.min(axis=-1), rest)
            which = events.argmin(axis=-1)
            # the plate turning back before the event (or the end of the step)
            turning = (z0[:, 3] > 0.0) & found[:, 2] & (roots[:, 2] <= tau)
            if np.any(turning):
                j = np.flatnonzero(turning)
                x_h = _at(poly[j][:, :, PLATE_POSITION : PLATE_POSITION + 1], roots[j, 2])[:, 0]
                self.offer_peak(idx[j], sub.k_h[j] * x_h, t0[j] + elapsed[j] + roots[j, 2])
            z_tau = _state_from(_at(poly, tau))
            new_t, new_f, z_new = sub.switch(touching, fric, z_tau, which)
            new_t = np.where(any_hit, new_t, touching)
            new_f = np.where(any_hit, new_f, fric)
            z_new = np.where(any_hit[:, None], z_new, z_tau)
            self.contacts[idx] += (any_hit & (new_t == 1) & (touching == 0)).astype(np.int64)
            self.touching[idx], self.fric[idx] = new_t, new_f
            self.s[idx] = z_new * self.scale[idx]
            elapsed = elapsed + tau
            more = any_hit & (elapsed < h)
            idx, t0, h, elapsed = idx[more], t0[more], h[more], elapsed[more]
            if idx.size == 0:
                return
        raise RuntimeError(f"more than {MAX_EVENTS_PER_STEP} switching events in one step (cases {idx[:5]})")


def _event_columns(sub: LinearContactModel, touching, fric, poly: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The contact event, the friction event and −ẋ_h (the plate turning back) of each
    case, column j at the times x[:, j, :] (x of shape (n, 3, m)): shape (n, 3, m)."""
    n, cols, m = x.shape
    v = _at(poly, x.reshape(n, cols * m)).reshape(n, cols, m, 5)
    return np.stack(
        [
            sub.contact_event(touching, v[:, 0, :, FORCE], v[:, 0, :, DELTA]),
            sub.friction_event(touching, fric, v[:, 1, :, FORCE], v[:, 1, :, ROBOT_SPEED]),
            -v[:, 2, :, PLATE_SPEED],
        ],
        axis=1,
    )
