"""Motor-side DMA dynamics (MODEL.md eq. 2) coupled to the PRMS target, integrated exactly.

State and sign conventions (SI units):

- q = [θ_S, θ_R], motor shaft angles (rad) and speeds q̇ (rad/s); the link angle is
  θ_L = R_S θ_S + R_R θ_R (rad), positive toward the target.
- The tip penetrates the target along the contact normal by x_mr = l (θ_L − θ_contact) (m),
  linearised along the tangent at contact; positive = into the target.
- The target: plate at x_h (m, positive = pushed in) of mass m_h on the PRMS spring k_h,
  behind a massless Kelvin–Voigt soft layer k_d, c_d. The contact force is
  F_env = k_d δ + c_d δ̇ with δ = x_mr − x_h, only while F_env > 0. F_s = k_h x_h is what the
  PRMS measures.
- Contact is lost when F_env would become negative (the layer may still be compressed then).
  Out of contact the layer's own compression δ_layer relaxes with δ̇_layer = −(k_d/c_d) δ_layer
  (no force), and contact is regained when the tip catches the layer's surface again
  (δ reaches δ_layer from below). At that instant F_env = c_d (δ̇ − δ̇_layer) ≥ 0, so the
  regained contact is consistent with the force law.
- Motor torques T_S, T_R (N·m at the motor shafts) drive positively. Friction at each shaft:
  viscous v ω and Coulomb T_c sign(ω); a motor at rest sticks while the friction torque needed
  to hold it stays within ±T_c. A locked drive train is a motor held at rest with no limit.
- The load torque on the output is T_L = l F_env − τ_g (N·m), where τ_g is the gravity torque
  on the link and payload, positive when it drives the link toward the target.

Integration: between switching events the system is affine (Coulomb friction is a constant
input for a given slip direction, gravity is frozen over a sub-step), so each piece is solved
with the matrix exponential of the augmented system w = [x; u] (u: commanded torques, gravity
torque, 1). Matrices for the fixed sub-step are precomputed per mode (contact/free × each
motor slipping forward/backward, stuck or locked); partial steps are computed on demand. The
switching instants (contact lost/regained, a motor speed reaching zero, a stuck motor breaking
away) are located by safeguarded Newton iteration on the exact solution, so switching is
resolved rather than smeared and Coulomb friction never chatters.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.linalg import matrix_balance

from .inertia import gamma_opt, mass_matrix, output_inertia_kgm2, reflected_inertia_kgm2
from .padding import series
from .params import ActuatorParams, LinkParams, Mode, TargetParams

# Layout of the augmented vector w = [x; u].
_TH = (0, 1)  # θ_S, θ_R
_W = (2, 3)  # ω_S, ω_R
_XH, _VH, _DL = 4, 5, 6  # plate position, plate speed, layer compression
_TQ = (7, 8)  # actual motor torques (the lagged current loop's output)
_U = (9, 10)  # commanded torques
_UG = 11  # gravity torque on the output
_ONE = 12
_UX = (13, 14)  # position-dependent torques on each motor shaft (cogging), not through the current loop
_NW = 15

# Motor modes.
SLIP_FORWARD, SLIP_BACKWARD, STUCK, LOCKED = 1, -1, 0, 2
_MODE_NAMES = {SLIP_FORWARD: "slip+", SLIP_BACKWARD: "slip-", STUCK: "stuck", LOCKED: "locked"}

# Event kinds.
_SEPARATE, _TOUCH, _STOP, _BREAK = "separate", "touch", "stop", "break"

# Roughly the smallest meaningful values of each event function; a function is "armed" once it
# has been clearly on its safe side since its mode was entered, so an event that just fired
# (value ≈ 0) cannot fire again at once.
_TOL = {_SEPARATE: 1e-9, _TOUCH: 1e-15, _STOP: 1e-9, _BREAK: 1e-12}

# An unarmed event function counts as crossed once it is this many tolerances below zero.
_UNARMED_FACTOR = 1e3

# Consecutive events at one instant beyond this mean the modes cannot be resolved.
_MAX_EVENTS_AT_ONCE = 20

# Switching instants are located to within this (s).
_ROOT_TOL_S = 1e-14

# Samples closer than this to a sub-step boundary are taken at the boundary (s).
_TIME_EPS_S = 1e-12

# A step's part below this many sub-steps is rounding of its length, not motion.
_ROUNDING_SUBSTEPS = 1e-9


@dataclass(frozen=True)
class DmaState:
    """A snapshot of the continuous state (SI units; see the module docstring for signs).

    ``layer_compression_m`` is δ_layer, the soft layer's own compression; in contact it equals
    the penetration minus the plate position. ``sun_torque_nm`` / ``ring_torque_nm`` are the
    actual motor torques (equal to the commanded ones when there is no current-loop lag).
    """

    t_s: float = 0.0
    sun_angle_rad: float = 0.0
    ring_angle_rad: float = 0.0
    sun_speed_rad_s: float = 0.0
    ring_speed_rad_s: float = 0.0
    plate_position_m: float = 0.0
    plate_speed_m_s: float = 0.0
    layer_compression_m: float = 0.0
    sun_torque_nm: float = 0.0
    ring_torque_nm: float = 0.0


@dataclass
class _ModeData:
    """Everything precomputed for one mode: the generator, its event functions, caches."""

    key: tuple[bool, int, int]
    a: np.ndarray  # (13, 13) generator of the augmented system
    g: np.ndarray  # (ne, 13) event functions, safe while > 0
    ga: np.ndarray  # (ne, 13) their time derivatives
    kinds: list[tuple]  # per event: (kind, motor index or None, direction of a breakaway or 0)
    tol: np.ndarray
    stacks: dict[float, tuple[int, np.ndarray]] = field(default_factory=dict)
    #: per (h, k): the stack's slice, an output buffer for its product with w and views of it
    bulk: dict[tuple[float, int], tuple[np.ndarray, ...]] = field(default_factory=dict)
    xh_rows: dict[float, np.ndarray] = field(default_factory=dict)
    _scale: np.ndarray | None = None
    _balanced: np.ndarray | None = None
    _norm: float = 0.0
    _series: tuple[np.ndarray, np.ndarray] | None = None
    _xh_series: np.ndarray | None = None

    def expm(self, tau_s: float) -> np.ndarray:
        """E(τ) = exp(A τ). The state mixes radians of motor shafts with metres of the plate
        (θ_S is ~900 times x_mr), so A is balanced first by a diagonal power-of-two similarity
        (exact); that keeps the norm near the spectral radius, for speed and accuracy."""
        balanced, scale = self._balancing()
        e = _expm_taylor(balanced, self._norm, tau_s)
        return scale[:, None] * e / scale[None, :]

    def _balancing(self) -> tuple[np.ndarray, np.ndarray]:
        """The balanced generator and its diagonal scale (computed once, with _norm)."""
        if self._scale is None or self._balanced is None:
            balanced, (scale, _) = matrix_balance(self.a, permute=False, separate=True)
            self._balanced, self._scale = balanced, scale
            self._norm = float(np.abs(balanced).sum(axis=0).max())
            return balanced, scale
        return self._balanced, self._scale

    def xh_series(self) -> np.ndarray:
        """The plate-position rows of the stacked powers of B, (order + 1, 13)."""
        if self._xh_series is None:
            self._xh_series = self.series()[0][_XH::_NW].copy()
        return self._xh_series

    def series(self) -> tuple[np.ndarray, np.ndarray]:
        """Stacked powers [B⁰; B¹; …] of the balanced generator, and the event functions
        (in balanced coordinates) times them, for _Flow."""
        if self._series is None:
            b, scale = self._balancing()
            g_bal = self.g * scale
            powers, pk = [], np.eye(_NW)
            for _ in range(_SERIES_ORDER + 1):
                powers.append(pk)
                pk = b @ pk
            self._series = (np.vstack(powers), np.vstack([g_bal @ p for p in powers]))
        return self._series


# Degree-12 Taylor series in Paterson–Stockmeyer form: exp(X) ≈ B0 + X⁴(B1 + X⁴(B2 + X⁴/12!))
# with Bj = Σ_{i<4} X^i / (4j + i)!; the rows of _PS_COEF weigh X, X², X³ in B0, B1, B2.
_PS_COEF = np.array([[1.0 / math.factorial(4 * j + i) for i in (1, 2, 3)] for j in range(3)])
_PS_DIAG = np.array([1.0 / math.factorial(4 * j) for j in range(3)])
_PS_LAST = 1.0 / math.factorial(12)
_DIAG = np.arange(_NW)
# The ufuncs themselves, for the per-period checks (ndarray.min goes through a Python wrapper).
_min_of, _max_of = np.minimum.reduce, np.maximum.reduce
_minimum, _negative = np.minimum, np.negative
#: the product of a bulk advance: np.dot of a C-contiguous matrix and vector into a buffer is the
#: same BLAS gemv call as ``stack @ w`` (the same bits; tests/test_dynamics_fast.py checks it), with
#: a third less overhead than the np.matmul gufunc's
_matvec = np.dot


def _expm_taylor(b: np.ndarray, b_norm: float, tau: float) -> np.ndarray:
    """exp(b τ) by scaling and squaring with a degree-12 Taylor polynomial (five products).
    With ‖bτ/2^s‖₁ ≤ 1/4 the truncation error is below 1e-17 relative. Plain numpy products:
    scipy's expm goes through a LAPACK whose threads, on a loaded two-core machine, made one
    13×13 exponential cost ~0.7 ms instead of ~20 µs."""
    nrm = b_norm * tau
    s = max(0, math.ceil(math.log2(nrm / 0.25))) if nrm > 0.25 else 0
    x = b * (tau / 2.0**s)
    x2 = x @ x
    powers = np.stack((x, x2, x2 @ x)).reshape(3, _NW * _NW)
    blocks = (_PS_COEF @ powers).reshape(3, _NW, _NW)
    blocks[:, _DIAG, _DIAG] += _PS_DIAG[:, None]
    x4 = x2 @ x2
    e = blocks[0] + x4 @ (blocks[1] + x4 @ (blocks[2] + _PS_LAST * x4))
    for _ in range(s):
        e = e @ e
    return e


class DmaDynamics:
    """The DMA (or one of its SDA modes) on its link against the PRMS target, stepped exactly.

    ``locked``: None (DMA, both motors free), ``"ring"`` (SDA-sun: the ring drive train is held
    at rest) or ``"sun"`` (SDA-ring). ``contact_angle_rad`` is the link angle of first touch.
    ``gravity_torque_fn`` gives τ_g(θ_L) in N·m (positive toward the target), evaluated at the
    start of each sub-step; a float is a constant torque. ``torque_lag_s`` is the time constant
    of a first-order lag between commanded and actual motor torque (the current loop), 0 = none.
    ``shaft_torque_inputs`` adds two inputs, extra torques (τ_S, τ_R) in N·m acting on the
    motor shafts directly (not through the lag), e.g. cogging; :meth:`step` holds the values
    it is given (``shaft_torques_nm``) over the step.
    ``substep_s`` is the fixed sub-step (s): the granularity of event detection (events are
    located exactly inside it) and of the gravity update; a step is cut into whole sub-steps,
    whose matrices are precomputed, plus a remainder computed on demand.

    After construction or :meth:`set_state`: ``t_s``, ``state`` (a :class:`DmaState`),
    ``in_contact``, ``sun_mode`` / ``ring_mode`` ("slip+", "slip-", "stuck", "locked"),
    ``contact_force_n`` (F_env), ``prms_force_n`` (F_s), ``contact_phases``,
    ``first_contact_t_s`` and ``first_contact_state`` (the exact instant of the first touch),
    and with ``record_events`` a list ``events`` of (t_s, "touch" | "separate" | "sun stuck" ...).
    """

    def __init__(
        self,
        act: ActuatorParams,
        link: LinkParams,
        target: TargetParams,
        *,
        locked: Literal["sun", "ring"] | None = None,
        contact_angle_rad: float = 0.0,
        gravity_torque_fn: Callable[[float], float] | float | None = None,
        torque_lag_s: float = 0.0,
        shaft_torque_inputs: bool = False,
        substep_s: float = 1e-4,
        initial_state: DmaState | None = None,
        record_events: bool = False,
    ) -> None:
        _check_params(act, link, target)
        if locked not in (None, "sun", "ring"):
            raise ValueError(f"locked must be None, 'sun' or 'ring', got {locked!r}")
        if not (torque_lag_s >= 0.0 and math.isfinite(torque_lag_s)):
            raise ValueError(f"torque_lag_s must be >= 0, got {torque_lag_s}")
        if not (substep_s > 0.0 and math.isfinite(substep_s)):
            raise ValueError(f"substep_s must be > 0, got {substep_s}")
        if not math.isfinite(contact_angle_rad):
            raise ValueError(f"contact_angle_rad must be finite, got {contact_angle_rad}")
        self.act, self.link, self.target = act, link, target
        self.locked = locked
        self.contact_angle_rad = float(contact_angle_rad)
        self.torque_lag_s = float(torque_lag_s)
        self.substep_s = float(substep_s)
        if gravity_torque_fn is None or callable(gravity_torque_fn):
            self._gravity_fn = gravity_torque_fn
            self._gravity_const = 0.0
        else:
            self._gravity_fn = None
            self._gravity_const = float(gravity_torque_fn)
        self.shaft_torque_inputs = bool(shaft_torque_inputs)
        # where each motor's actual torque lives in w: the lag's state, or the command itself
        self._torque_idx = _TQ if self.torque_lag_s > 0.0 else _U
        # Held inputs that change with the state: re-evaluated at every sub-step boundary.
        self._varying_inputs = self._gravity_fn is not None

        self._r = np.array([act.sun.r, act.ring.r])
        self._tc = np.array([act.sun.coulomb_nm, act.ring.coulomb_nm])
        self._visc = np.array([act.sun.viscous_nms, act.ring.viscous_nms])
        j_o = output_inertia_kgm2(act, link) + link.payload_kg * link.length_m**2
        self.j_o_kgm2 = j_o
        self._m = mass_matrix(act, j_o)
        self._build_functionals()
        self._modes: dict[tuple[bool, int, int], _ModeData] = {}

        self.events: list[tuple[float, str]] | None = [] if record_events else None
        self._recorder: list[tuple[float, np.ndarray, tuple[bool, int, int]]] | None = None
        self.set_state(initial_state or DmaState())

    # ------------------------------------------------------------------ linear functionals
    def _build_functionals(self) -> None:
        """Rows over w for the quantities the modes are built from."""
        l, t = self.link.length_m, self.target
        rs, rr = self._r
        pen = np.zeros(_NW)  # x_mr, tip penetration
        pen[_TH[0]], pen[_TH[1]], pen[_ONE] = l * rs, l * rr, -l * self.contact_angle_rad
        pen_rate = np.zeros(_NW)
        pen_rate[_W[0]], pen_rate[_W[1]] = l * rs, l * rr
        delta = pen.copy()
        delta[_XH] -= 1.0
        delta_rate = pen_rate.copy()
        delta_rate[_VH] -= 1.0
        self._pen_row, self._pen_rate_row = pen, pen_rate
        self._delta_row, self._delta_rate_row = delta, delta_rate
        self._fenv_row = t.k_d * delta + t.c_d * delta_rate

    def _torque_row(self, i: int) -> np.ndarray:
        row = np.zeros(_NW)
        row[_TQ[i] if self.torque_lag_s > 0.0 else _U[i]] = 1.0
        return row

    def warm_up(self, substeps: int) -> None:
        """Build every reachable mode's matrices for steps of ``substeps`` sub-steps now, so
        the first collision of a real-time run does not pay for them (~1 ms per new mode)."""
        options = [
            [LOCKED] if self.locked == name else [SLIP_FORWARD, SLIP_BACKWARD, STUCK] for name in ("sun", "ring")
        ]
        for contact in (False, True):
            for ms in options[0]:
                for mr in options[1]:
                    data = self._mode((contact, ms, mr))
                    self._bulk_views(data, self.substep_s, substeps)  # builds the stack too
                    data.xh_series()

    def _mode(self, key: tuple[bool, int, int]) -> _ModeData:
        data = self._modes.get(key)
        if data is None:
            data = self._build_mode(key)
            self._modes[key] = data
        return data

    def _build_mode(self, key: tuple[bool, int, int]) -> _ModeData:
        contact, *motor = key
        t, l = self.target, self.link.length_m
        a = np.zeros((_NW, _NW))
        a[_TH[0], _W[0]] = a[_TH[1], _W[1]] = 1.0
        fenv = self._fenv_row if contact else np.zeros(_NW)
        load = l * fenv  # T_L = l F_env − τ_g
        load[_UG] -= 1.0
        free = [i for i in (0, 1) if motor[i] in (SLIP_FORWARD, SLIP_BACKWARD)]
        # Net torque on each motor apart from inertia: T_i − v_i ω_i − s_i T_c,i − R_i T_L.
        rhs = []
        for i in (0, 1):
            row = self._torque_row(i) - self._r[i] * load
            if self.shaft_torque_inputs:
                row[_UX[i]] += 1.0
            if i in free:
                row[_W[i]] -= self._visc[i]
                row[_ONE] -= motor[i] * self._tc[i]
            rhs.append(row)
        acc = {i: np.zeros(_NW) for i in (0, 1)}
        if free:
            m_ff = self._m[np.ix_(free, free)]
            sol = np.linalg.solve(m_ff, np.array([rhs[i] for i in free]))
            for k, i in enumerate(free):
                acc[i] = sol[k]
                a[_W[i]] = sol[k]
        # Plate and layer.
        a[_XH, _VH] = 1.0
        a[_VH] = (fenv - _unit(_XH) * t.k_h) / t.m_h
        if contact:
            a[_DL] = self._delta_rate_row
        elif t.c_d > 0.0:
            a[_DL, _DL] = -t.k_d / t.c_d
        if self.torque_lag_s > 0.0:
            for i in (0, 1):
                a[_TQ[i], _U[i]] = 1.0 / self.torque_lag_s
                a[_TQ[i], _TQ[i]] = -1.0 / self.torque_lag_s

        rows: list[np.ndarray] = []
        kinds: list[tuple[str, int | None, int]] = []
        if contact:
            rows.append(fenv)
            kinds.append((_SEPARATE, None, 0))
        else:
            rows.append(_unit(_DL) - self._delta_row)
            kinds.append((_TOUCH, None, 0))
        for i in (0, 1):
            if motor[i] in (SLIP_FORWARD, SLIP_BACKWARD):
                rows.append(motor[i] * _unit(_W[i]))
                kinds.append((_STOP, i, 0))
            elif motor[i] == STUCK:
                hold = self._hold_row(i, rhs, acc, free)
                for sign in (1, -1):  # T_c ∓ hold > 0; crossing it, the motor slips that way
                    row = -sign * hold
                    row[_ONE] += self._tc[i]
                    rows.append(row)
                    kinds.append((_BREAK, i, sign))
        g = np.array(rows)
        ga = g @ a
        tol = np.array([_TOL[k[0]] for k in kinds])
        return _ModeData(key, a, g, ga, kinds, tol)

    def _hold_row(self, i: int, rhs: list[np.ndarray], acc: dict, free: list[int]) -> np.ndarray:
        """Friction torque (N·m, positive = resisting forward motion) that keeps motor i at rest."""
        row = rhs[i].copy()
        for j in free:
            row -= self._m[i, j] * acc[j]
        return row

    # ------------------------------------------------------------------ state
    def set_state(self, state: DmaState) -> None:
        """Replace the continuous state; the contact and stick/slip modes are resolved from it."""
        w = np.zeros(_NW)
        w[_TH[0]], w[_TH[1]] = state.sun_angle_rad, state.ring_angle_rad
        w[_W[0]], w[_W[1]] = state.sun_speed_rad_s, state.ring_speed_rad_s
        w[_XH], w[_VH], w[_DL] = state.plate_position_m, state.plate_speed_m_s, state.layer_compression_m
        w[_TQ[0]], w[_TQ[1]] = state.sun_torque_nm, state.ring_torque_nm
        w[_U[0]], w[_U[1]] = state.sun_torque_nm, state.ring_torque_nm
        w[_ONE] = 1.0
        if not np.all(np.isfinite(w)):
            raise ValueError(f"state must be finite, got {state}")
        if self.locked is not None:
            i = 0 if self.locked == "sun" else 1
            w[_W[i]] = 0.0
        self.t_s = float(state.t_s)
        self._w = w
        self._set_gravity()
        contact = self._initial_contact(w)
        self._key = self._resolve(w, contact)
        self._arm()
        # A new trajectory: counters restart; one that starts touching counts as a contact.
        self.contact_phases = 1 if contact else 0
        self.first_contact_t_s = self.t_s if contact else None
        self.first_contact_state: DmaState | None = self.state if contact else None

    @property
    def state(self) -> DmaState:
        w = self._w
        return DmaState(
            self.t_s,
            w[0],
            w[1],
            w[2],
            w[3],
            w[_XH],
            w[_VH],
            w[_DL],
            *((w[_TQ[0]], w[_TQ[1]]) if self.torque_lag_s > 0.0 else (w[_U[0]], w[_U[1]])),
        )

    def _initial_contact(self, w: np.ndarray) -> bool:
        t = self.target
        gap = float(self._delta_row @ w - w[_DL])
        if gap < -_TOL[_TOUCH]:
            return False
        f = float(self._fenv_row @ w)
        if f > 0.0:
            return True
        if f < 0.0:
            return False
        # F_env = 0 exactly (touching at rest, or c_d = 0 at first touch): contact if it grows.
        rate = t.k_d * float(self._delta_rate_row @ w)
        return rate > 0.0 or (rate == 0.0 and gap > 0.0)

    def _resolve(self, w: np.ndarray, contact: bool, forced: tuple[int, int] | None = None) -> tuple[bool, int, int]:
        """Stick/slip modes consistent with the state: a moving motor slips its way; a motor
        at rest sticks if the friction needed to hold it is within ±T_c, else slips the way
        it accelerates. ``forced`` = (motor, mode) sets one motor (a breakaway's direction)."""
        fixed: list[int | None] = []
        for i in (0, 1):
            if (self.locked == "sun" and i == 0) or (self.locked == "ring" and i == 1):
                fixed.append(LOCKED)
            elif forced is not None and forced[0] == i:
                fixed.append(forced[1])
            elif w[_W[i]] > 0.0:
                fixed.append(SLIP_FORWARD)
            elif w[_W[i]] < 0.0:
                fixed.append(SLIP_BACKWARD)
            else:
                fixed.append(None)
        options = [[m] if m is not None else [STUCK, SLIP_FORWARD, SLIP_BACKWARD] for m in fixed]
        for ms in options[0]:
            for mr in options[1]:
                key = (contact, ms, mr)
                if self._consistent(key, w, fixed):
                    return key
        # No combination passes (a tie within rounding): decide each motor at rest by the
        # friction needed to hold it with every such motor held.
        held = (contact, *(STUCK if m is None else m for m in fixed))
        data = self._mode(held)  # type: ignore[arg-type]
        out = list(held[1:])
        for k, (kind, i, sign) in enumerate(data.kinds):
            if kind == _BREAK and fixed[i] is None and float(data.g[k] @ w) < 0.0:
                out[i] = sign
        return (contact, out[0], out[1])

    def _consistent(self, key: tuple[bool, int, int], w: np.ndarray, fixed: list[int | None]) -> bool:
        data = self._mode(key)
        for i in (0, 1):
            if fixed[i] is not None:
                continue
            m = key[1 + i]
            if m == STUCK:
                for k, (kind, j, _sign) in enumerate(data.kinds):
                    if (
                        kind == _BREAK
                        and j == i
                        and not _heads_positive(data.g[k], data.a, w, data.tol[k], strict=False)
                    ):
                        return False
            elif not _heads_positive(m * _unit(_W[i]), data.a, w, 0.0, strict=True):
                return False
        return True

    def _arm(self) -> None:
        data = self._mode(self._key)
        self._set_armed((data.g @ self._w) > data.tol)

    def _set_armed(self, armed: np.ndarray) -> None:
        self._armed = armed
        self._all_armed = bool(armed.all())

    def _set_gravity(self) -> None:
        if self._gravity_fn is not None:
            self._w[_UG] = float(self._gravity_fn(self.link_angle_rad))
        else:
            self._w[_UG] = self._gravity_const

    # ------------------------------------------------------------------ observables
    @property
    def in_contact(self) -> bool:
        return self._key[0]

    @property
    def sun_mode(self) -> str:
        return _MODE_NAMES[self._key[1]]

    @property
    def ring_mode(self) -> str:
        return _MODE_NAMES[self._key[2]]

    @property
    def link_angle_rad(self) -> float:
        return float(self._r[0] * self._w[0] + self._r[1] * self._w[1])

    @property
    def link_speed_rad_s(self) -> float:
        return float(self._r[0] * self._w[2] + self._r[1] * self._w[3])

    @property
    def tip_speed_m_s(self) -> float:
        return self.link_speed_rad_s * self.link.length_m

    @property
    def penetration_m(self) -> float:
        return float(self._pen_row @ self._w)

    @property
    def contact_force_n(self) -> float:
        """F_env (N), 0 out of contact."""
        return max(float(self._fenv_row @ self._w), 0.0) if self._key[0] else 0.0

    @property
    def prms_force_n(self) -> float:
        """F_s = k_h x_h (N)."""
        return self.target.k_h * float(self._w[_XH])

    @property
    def gamma(self) -> float:
        """γ = R_R θ̇_R / θ̇_L; NaN with the output at rest."""
        out = self.link_speed_rad_s
        return float(self._r[1] * self._w[3] / out) if out != 0.0 else math.nan

    def motor_state(self, i: int) -> tuple[float, float, float]:
        """(angle rad, speed rad/s, actual torque N·m) of motor ``i`` (0 = sun, 1 = ring)."""
        # item() gives the same Python float as float(w[k]) without a numpy scalar in between
        # (the simulated bench reads this for each motor several times per period).
        item = self._w.item
        return item(_TH[i]), item(_W[i]), item(self._torque_idx[i])

    def shaft_state(self) -> tuple[float, float, float, float]:
        """(θ_S, θ_R, θ̇_S, θ̇_R) in rad and rad/s, in one read."""
        item = self._w.item  # four item() calls: the same floats as tolist() of a slice, without the view
        return item(0), item(1), item(2), item(3)

    @property
    def torques_nm(self) -> tuple[float, float]:
        """Actual motor torques (sun, ring), N·m."""
        idx = _TQ if self.torque_lag_s > 0.0 else _U
        return float(self._w[idx[0]]), float(self._w[idx[1]])

    def energy_j(self) -> float:
        """Kinetic energy of motors, link and plate plus the springs' energy (J); gravity excluded."""
        w, t = self._w, self.target
        qd = w[2:4]
        # The layer's spring keeps its energy while it relaxes out of contact (its damper
        # dissipates it), so it counts through δ_layer, which equals δ in contact.
        e = 0.5 * qd @ self._m @ qd + 0.5 * t.m_h * w[_VH] ** 2 + 0.5 * t.k_h * w[_XH] ** 2
        return float(e + 0.5 * t.k_d * w[_DL] ** 2)

    # ------------------------------------------------------------------ stepping
    def step(
        self,
        dt_s: float,
        tau_sun_nm: float,
        tau_ring_nm: float,
        *,
        substeps: int | None = None,
        sample_times_s: Sequence[float] = (),
        shaft_torques_nm: tuple[float, float] | None = None,
    ) -> list[float]:
        """Advance by ``dt_s`` with the commanded torques held (N·m at the motor shafts).

        By default the step is cut into whole sub-steps of ``substep_s`` and a remainder;
        ``substeps`` instead cuts it into that many equal sub-steps. Returns F_s (N) at each
        absolute time of ``sample_times_s`` (ascending, inside (t, t + dt]), evaluated on the
        exact solution.
        """
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        if not (math.isfinite(tau_sun_nm) and math.isfinite(tau_ring_nm)):
            raise ValueError(f"torques must be finite, got {tau_sun_nm}, {tau_ring_nm}")
        if substeps is not None:
            if substeps < 1:
                raise ValueError(f"substeps must be >= 1, got {substeps}")
            n, h, rem = int(substeps), dt_s / substeps, 0.0
        else:
            h = self.substep_s
            n = math.floor(dt_s / h + _ROUNDING_SUBSTEPS)
            # A remainder below 1e-9 sub-steps is rounding of dt (e.g. 1e-3 / 1e-4): dropping it
            # moves the state by less than 1e-13 s of motion, and the clock still advances by dt.
            rem = dt_s - n * h if n > 0 else dt_s
            if rem <= _ROUNDING_SUBSTEPS * h:
                rem = 0.0
        t0, t_end = self.t_s, self.t_s + dt_s
        samples = list(map(float, sample_times_s))  # [float(s) for s in ...], without its frame
        if samples:
            # one pass for both checks (the bench asks for two samples every period); a sample
            # outside the step is reported before an order error, as two passes would
            lo, hi = t0 - _TIME_EPS_S, t_end + _TIME_EPS_S
            prev, ascending = -math.inf, True
            for s in samples:
                if not (lo < s <= hi):
                    raise ValueError(f"sample time {s} is outside the step ({t0}, {t_end}]")
                if s < prev:
                    ascending = False
                prev = s
            if not ascending:
                raise ValueError("sample_times_s must be ascending")
        w = self._w
        w[_U[0]] = tau_sun_nm
        w[_U[1]] = tau_ring_nm
        if shaft_torques_nm is not None:
            if not self.shaft_torque_inputs:
                raise ValueError("shaft_torques_nm needs DmaDynamics(shaft_torque_inputs=True)")
            if not (math.isfinite(shaft_torques_nm[0]) and math.isfinite(shaft_torques_nm[1])):
                raise ValueError(f"shaft torques must be finite, got {shaft_torques_nm}")
            w[_UX[0]], w[_UX[1]] = shaft_torques_nm
        self._out: list[float] = []
        self._samples, self._si = samples, 0
        j = 0
        while j < n:
            tb = t0 + j * h
            self.t_s = tb
            if self._varying_inputs:
                self._set_gravity()
                m = self._bulk(1, h, tb)
                if m == 1:
                    # No event in this sub-step: the next one starts with its inputs re-evaluated
                    # (not through _interval, which would hold these inputs over it too).
                    j += 1
                    continue
            else:
                m = self._bulk(n - j, h, tb)
            j += m
            if j < n:
                self.t_s = t0 + j * h
                self._interval(h, exact_substep=h)
                j += 1
        if rem > 0.0:
            self.t_s = t0 + n * h
            if self._varying_inputs:
                self._set_gravity()
            self._interval(rem)
        self.t_s = t_end
        if self._si < len(samples):  # (the usual step has taken every sample by now)
            self._flush_samples(t_end)
        return self._out

    def only_moves_clock(self, dt_s: float) -> bool:
        """Whether :meth:`step` by ``dt_s`` (default sub-steps) is rounding of a period that
        advances the clock and leaves the state as it is (below 1e-9 sub-steps), so a caller
        need not prepare inputs for it."""
        return dt_s <= _ROUNDING_SUBSTEPS * self.substep_s

    def advance_clock(self, dt_s: float) -> None:
        """Move the clock by ``dt_s`` and nothing else: what :meth:`step` does over a span
        :meth:`only_moves_clock` calls rounding with no sample inside it (the same t_s),
        without its set-up. Raises ValueError for any other span."""
        if not (dt_s > 0.0 and dt_s <= _ROUNDING_SUBSTEPS * self.substep_s):  # only_moves_clock's rule
            raise ValueError(f"advance_clock is for rounding of a period only, got dt_s = {dt_s}")
        self.t_s = self.t_s + dt_s

    def _stack(self, data: _ModeData, h: float, k: int) -> np.ndarray:
        """Rows [Φ_j; G Φ_j; G A Φ_j] for Φ_j = E(h)^j, j = 0..k, as one matrix, so that one
        product with w gives every sub-step boundary state and event value of a bulk advance."""
        built = data.stacks.get(h)
        if built is None or built[0] < k:
            k_max = max(k, built[0] if built else 0)
            e = data.expm(h)
            blocks, phi = [], np.eye(_NW)
            for _ in range(k_max + 1):
                blocks += [phi, data.g @ phi, data.ga @ phi]
                phi = e @ phi
            if len(data.stacks) > 32:
                data.stacks.clear()
            built = (k_max, np.vstack(blocks))
            data.stacks[h] = built
            data.bulk.clear()  # its views are of the stacks replaced here
        return built[1][: (k + 1) * (_NW + 2 * len(data.kinds))]

    def _bulk_views(self, data: _ModeData, h: float, k: int) -> tuple[np.ndarray, ...]:
        """The stack of ``k`` sub-steps, a buffer for its product with w, and the views of
        that buffer _bulk reads, made once per (h, k): no array is built per period. A
        product into a buffer gives the bits of ``stack @ w`` (the same BLAS call)."""
        stack = self._stack(data, h, k)
        ne = len(data.kinds)
        flat = np.empty(stack.shape[0])
        r = flat.reshape(k + 1, _NW + 2 * ne)
        g, d = r[:, _NW : _NW + ne], r[:, _NW + ne :]
        views = (stack, flat, r, g, d, d[1:], d[:-1], np.empty((k, ne)), r[:, :_NW], r[k, :_NW])
        if len(data.bulk) > 64:
            data.bulk.clear()
        data.bulk[(h, k)] = views
        return views

    def _bulk(self, k: int, h: float, tb: float) -> int:
        """Advance over up to k whole sub-steps in the current mode; stop before one that holds
        an event. Returns the number of sub-steps completed."""
        key = self._key
        data = self._modes.get(key) or self._mode(key)  # _mode, without its call once built
        views = data.bulk.get((h, k)) or self._bulk_views(data, h, k)
        stack, flat, r, g, d, d_next, d_prev, low, states, final = views
        _matvec(stack, self._w, out=flat)  # r (and g, d, states) now hold this advance's rows
        if self._all_armed and _min_of(g, None) > 0.0:
            _negative(d_prev, out=low)
            _minimum(d_next, low, out=low)
            if _max_of(low, None) <= 0.0:
                # The common case, one product and five numpy calls: every event function
                # stays safe at every boundary and none has an interior minimum that could dip
                # below zero (no d[j] < 0 < d[j + 1]: then min(d[j + 1], -d[j]) <= 0
                # everywhere). Never looser than the general path below, which a NaN or a tie
                # falls through to and which then finds no event either: the same state.
                if self._samples:
                    self._take_samples(data, states, tb, h)
                if self._recorder is not None:
                    for j in range(1, k + 1):
                        self._recorder.append((tb + j * h, states[j].copy(), self._key))
                self._w = final.copy()
                return k
            # Every function armed and safe at every boundary, only interior minima to check
            # (a stuck motor under a steady torque has derivatives at rounding level around zero,
            # so this is every period of a hold): the general path below reduced to its graze
            # search, with the same result.
            cand = (d_prev < 0.0) & (d_next > 0.0)
            first = k
            for j in np.nonzero(cand.any(axis=1))[0].tolist():
                if self._grazes(data, r[j, :_NW], g[j], d[j], g[j + 1], d[j + 1], cand[j], h):
                    first = int(j)
                    break
            if first > 0:
                states = states[: first + 1]
                self._take_samples(data, states, tb, h)
                if self._recorder is not None:
                    for j in range(1, first + 1):
                        self._recorder.append((tb + j * h, states[j].copy(), self._key))
                self._w = states[first].copy()
            return first
        armed = np.logical_or.accumulate(np.vstack([self._armed, g > data.tol]), axis=0)[1:]
        # An unarmed function (≈ 0 when its mode began) that goes clearly negative is an event
        # too: e.g. a motor that stuck right at its Coulomb limit while the load keeps rising.
        hit = (armed[:-1] & (g[1:] <= 0.0)) | (g[1:] < -_UNARMED_FACTOR * data.tol)
        graze = armed[:-1] & (g[:-1] > 0.0) & (d[:-1] < 0.0) & (d[1:] > 0.0)
        first = k
        if hit.any():
            first = int(np.argmax(hit.any(axis=1)))
        if graze[:first].any():
            for j in np.nonzero(graze[:first].any(axis=1))[0].tolist():
                if self._grazes(data, r[j, :_NW], g[j], d[j], g[j + 1], d[j + 1], graze[j], h):
                    first = int(j)
                    break
        if armed[0].any() and (armed[0] & (g[0] <= 0.0)).any():
            first = 0  # an event is due right now (e.g. a torque step breaks a stuck motor away)
        if first > 0:
            states = r[: first + 1, :_NW]
            self._take_samples(data, states, tb, h)
            if self._recorder is not None:
                for j in range(1, first + 1):
                    self._recorder.append((tb + j * h, states[j].copy(), self._key))
            self._w = states[first].copy()
            self._set_armed(armed[first])
        return first

    def _grazes(self, data: _ModeData, w0, g0, d0, g1, d1, mask, length: float) -> bool:
        """Whether an event function dips below zero inside an interval with both ends safe."""
        flow = _Flow(data, w0, length)
        for k in np.nonzero(mask)[0].tolist():
            s = _hermite_min(g0[k], d0[k], g1[k], d1[k], length)
            if s is not None and flow.event(k, s)[0] <= 0.0:
                return True
        return False

    def _interval(self, length: float, exact_substep: float | None = None) -> None:
        """Advance exactly by ``length`` (s), handling every event inside."""
        remaining = length
        at_once = 0
        while remaining > 0.0:
            data = self._mode(self._key)
            w0 = self._w
            flow = _Flow(data, w0, remaining)
            if exact_substep == remaining:
                w1 = self._substep_expm(data, remaining) @ w0
            else:
                w1 = flow.state(remaining)
            g0, g1 = data.g @ w0, data.g @ w1
            d0, d1 = data.ga @ w0, data.ga @ w1
            roots = []
            for k in range(len(data.kinds)):
                if not self._armed[k] and not g1[k] < -_UNARMED_FACTOR * data.tol[k]:
                    continue  # not yet clearly safe since the mode began (it may arm at the end)
                if g0[k] <= 0.0:
                    if not self._armed[k] and d0[k] > 0.0:
                        # The mode has just begun on this event's boundary (a motor at rest
                        # that slips) and the flow leaves it: the event is the later return,
                        # not now. Taken now, the switch resolved to the same mode at the
                        # same state, again and again (seen: a motor pressed into the
                        # target by a steady torque and cogging, at 5 ms).
                        later = _return_root(flow, k, remaining)
                        roots.append((0.0 if later is None else later, k))
                        continue
                    roots.append((0.0, k))
                elif g1[k] <= 0.0:
                    roots.append((_root(flow, k, remaining, g0[k], d0[k], g1[k], d1[k]), k))
                elif d0[k] < 0.0 < d1[k]:
                    s = _hermite_min(g0[k], d0[k], g1[k], d1[k], remaining)
                    if s is not None:
                        gs = flow.event(k, s)[0]
                        if gs <= 0.0:
                            roots.append((_root(flow, k, s, g0[k], d0[k], gs, None), k))
            if not roots:
                self._take_samples(data, np.vstack([w0, w1]), self.t_s, remaining, flow)
                self.t_s += remaining
                self._w = w1
                self._set_armed(self._armed | (g1 > data.tol))
                if self._recorder is not None:
                    self._recorder.append((self.t_s, w1.copy(), self._key))
                return
            tau, k = min(roots)
            at_once = at_once + 1 if tau == 0.0 else 0
            if at_once > _MAX_EVENTS_AT_ONCE:
                raise RuntimeError(
                    f"stick/slip and contact modes could not be resolved at t = {self.t_s} s "
                    f"(mode {self._key}, event {data.kinds[k]})"
                )
            w_e = flow.state(tau) if tau > 0.0 else w0.copy()
            if tau > 0.0:
                self._take_samples(data, np.vstack([w0, w_e]), self.t_s, tau, flow)
            self.t_s += tau
            remaining -= tau
            if self._recorder is not None:
                self._recorder.append((self.t_s, w_e.copy(), self._key))
            self._w = w_e
            self._switch(data.kinds[k])
            if self._recorder is not None:
                self._recorder.append((self.t_s, self._w.copy(), self._key))
            if remaining <= _TIME_EPS_S * 1e-3:
                self._flush_samples(self.t_s)
                return

    def _substep_expm(self, data: _ModeData, h: float) -> np.ndarray:
        big = self._stack(data, h, 1)
        ne = len(data.kinds)
        return big[_NW + 2 * ne : 2 * _NW + 2 * ne]

    def _switch(self, kind: tuple) -> None:
        """Apply the transition of an event that has just occurred at self.t_s."""
        what, i, sign = kind
        contact = self._key[0]
        forced = None
        if what == _SEPARATE:
            contact = False
            self._w[_DL] = float(self._delta_row @ self._w)
            self._log("separate")
        elif what == _TOUCH:
            contact = True
            self._w[_DL] = float(self._delta_row @ self._w)
            self.contact_phases += 1
            if self.first_contact_t_s is None:
                self.first_contact_t_s = self.t_s
                self.first_contact_state = self.state
            self._log("touch")
        elif what == _STOP:
            self._w[_W[i]] = 0.0
        elif what == _BREAK:
            forced = (i, sign)
        self._key = self._resolve(self._w, contact, forced)
        if what in (_STOP, _BREAK):
            self._log(f"{('sun', 'ring')[i]} {_MODE_NAMES[self._key[1 + i]]}")
        self._arm()

    def _log(self, text: str) -> None:
        if self.events is not None:
            self.events.append((self.t_s, text))

    # ------------------------------------------------------------------ samples
    def _take_samples(
        self, data: _ModeData, states: np.ndarray, tb: float, h: float, flow: _Flow | None = None
    ) -> None:
        """F_s at requested times inside (tb, tb + (len(states)-1) h], from the interval states
        (whole sub-steps: cached rows of E(offset); a single partial interval: its flow)."""
        samples, si = self._samples, self._si
        end = len(samples)
        n = len(states) - 1
        t_lim = tb + n * h + _TIME_EPS_S
        if si >= end or samples[si] > t_lim:
            return
        out, k_h, h_lim = self._out, self.target.k_h, h - _TIME_EPS_S
        while True:
            ts = samples[si]
            j = 0
            if n > 0:
                j = int((ts - tb) / h)
                if j > n - 1:
                    j = n - 1
            off = ts - (tb + j * h)
            if off > h_lim:
                j, off = j + 1, 0.0
            if off <= _TIME_EPS_S:
                x = states.item(j, _XH)  # the same float as float(states[j][_XH])
            elif flow is not None:
                x = float(flow.state(off)[_XH])
            else:
                x = self._xh_at(data, states[j], off)
            out.append(k_h * x)
            si += 1
            if si >= end or samples[si] > t_lim:
                break
        self._si = si

    def _flush_samples(self, t: float) -> None:
        while self._si < len(self._samples) and self._samples[self._si] <= t + _TIME_EPS_S:
            self._out.append(self.prms_force_n)
            self._si += 1

    def _xh_at(self, data: _ModeData, w0: np.ndarray, off: float) -> float:
        """x_h at ``off`` after w0: the series' plate row (sample instants move with the wall
        clock in real time, so exponentials per offset would rarely be reused), else a cached
        row of E(off)."""
        if data._scale is not None and data._norm * off <= _SERIES_REACH:
            rows = data.xh_series()
            return float((off**_SERIES_K * _SERIES_INV_FACT) @ (rows @ (w0 / data._scale))) * data._scale[_XH]
        key = round(off, 13)
        row = data.xh_rows.get(key)
        if row is None:
            row = data.expm(off)[_XH].copy()
            if len(data.xh_rows) > 256:
                data.xh_rows.clear()
            data.xh_rows[key] = row
        return float(row @ w0)


# Order of the vector Taylor series of _Flow, valid while ‖B τ‖₁ ≤ _SERIES_REACH (the
# truncation error is then below 1.2^27 / 27! ≈ 1e-26 of the state). The reach covers a
# 0.1 ms sub-step even with a 0.1 ms current loop (‖B‖₁ ≈ 1/τ_lag).
_SERIES_ORDER = 26
_SERIES_REACH = 1.2
_SERIES_K = np.arange(_SERIES_ORDER + 1)
_SERIES_INV_FACT = np.array([1.0 / math.factorial(k) for k in range(_SERIES_ORDER + 1)])


class _Flow:
    """The exact solution w(τ) = exp(A τ) w0 of one mode, evaluated anywhere in [0, span].

    Locating a switching instant needs the solution at several τ; instead of an exponential
    per trial τ, the Krylov vectors B^k y0 (balanced coordinates; one product with the mode's
    stacked powers of B) make w(τ) and every event function polynomials in τ. Spans too long
    for the series fall back to the matrix exponential."""

    def __init__(self, data: _ModeData, w0: np.ndarray, span: float) -> None:
        self.data, self.w0 = data, w0
        _, event_powers = data.series()
        self.series = data._norm * span <= _SERIES_REACH
        self._v: np.ndarray | None = None
        if self.series:
            self._y0 = w0 / data._scale
            self.gv = (event_powers @ self._y0).reshape(_SERIES_ORDER + 1, -1)  # event functions

    @property
    def v(self) -> np.ndarray:
        """The state's Krylov vectors, made on first use: a graze check reads only the event
        functions' (a product of 27 x 15 rows less; the same values whenever made)."""
        if self._v is None:
            self._v = (self.data.series()[0] @ self._y0).reshape(_SERIES_ORDER + 1, _NW)
        return self._v

    def state(self, tau: float) -> np.ndarray:
        if self.series:
            return ((tau**_SERIES_K * _SERIES_INV_FACT) @ self.v) * self.data._scale
        return self.data.expm(tau) @ self.w0

    def event(self, k: int, tau: float) -> tuple[float, float]:
        """(g_k, dg_k/dτ) at τ."""
        if self.series:
            c = tau**_SERIES_K * _SERIES_INV_FACT
            col = self.gv[:, k]
            return float(c @ col), float(c[:-1] @ col[1:])
        z = self.state(tau)
        return float(self.data.g[k] @ z), float(self.data.ga[k] @ z)


def _root(flow: _Flow, k: int, b: float, ga: float, da: float, gb: float, db: float | None) -> float:
    """The τ in (0, b] where event function k crosses zero (g(0) > 0 ≥ g(b)) on the exact
    solution, to within _ROOT_TOL_S; returns the bracket's far end, where it has happened.
    Newton from the cubic Hermite guess, kept inside the bracket."""
    a = 0.0
    tau = b if gb == 0.0 else b * ga / (ga - gb)
    if da < 0.0 and db is not None:
        s = _hermite_root(ga, da, gb, db, b)
        if s is not None:
            tau = s
    for _ in range(80):
        if not (a < tau <= b):
            tau = 0.5 * (a + b)
        gt, dt = flow.event(k, tau)
        if gt > 0.0:
            a = tau
        else:
            b = tau
        if b - a <= _ROOT_TOL_S:
            break
        nxt = tau - gt / dt if dt != 0.0 else 0.5 * (a + b)
        if abs(nxt - tau) < 0.5 * _ROOT_TOL_S:
            # Newton has converged from one side: step just past the root to close the bracket.
            nxt = tau + (0.5 * _ROOT_TOL_S if gt > 0.0 else -0.5 * _ROOT_TOL_S)
        if not (a < nxt < b):
            nxt = 0.5 * (a + b)
        tau = nxt
    return b


def _return_root(flow: _Flow, k: int, b: float) -> float | None:
    """For an event function that starts on zero heading positive (g(0) <= 0 < g'(0)) and
    ends negative (g(b) < 0): the τ in (0, b] where it comes back to zero, to within
    _ROOT_TOL_S, by bisection from a point where it is positive; None if none is found
    (it never rose above zero on the exact solution)."""
    a = b
    for _ in range(60):
        a *= 0.5
        if flow.event(k, a)[0] > 0.0:
            break
    else:
        return None
    for _ in range(100):
        if b - a <= _ROOT_TOL_S:
            break
        m = 0.5 * (a + b)
        if flow.event(k, m)[0] > 0.0:
            a = m
        else:
            b = m
    return b


def _heads_positive(row: np.ndarray, a: np.ndarray, w: np.ndarray, tol: float, *, strict: bool) -> bool:
    """Whether row·w(t) is, or is about to become, positive at this instant: the first of its
    value and time derivatives that is clearly non-zero decides (lexicographic sign). A
    derivative counts as zero when it is within rounding of the terms that cancel in it (at a
    breakaway the net torque equals the friction limit, so the acceleration is zero up to
    rounding and the next derivative decides). With ``strict`` False a function that stays
    at zero also passes (a motor held with exactly the Coulomb limit)."""
    v = float(row @ w)
    if v > tol:
        return True
    if v < -tol:
        return False
    r = row
    for _ in range(3):
        r = r @ a
        terms = r * w
        d = float(terms.sum())
        if abs(d) > 1e-9 * float(np.abs(terms).sum()):
            return d > 0.0
    return not strict


def _unit(i: int) -> np.ndarray:
    v = np.zeros(_NW)
    v[i] = 1.0
    return v


def _hermite_cubic(g0: float, d0: float, g1: float, d1: float, length: float) -> tuple[float, float, float, float]:
    """p(u) = g0 + c1 u + c2 u² + c3 u³ on u = s / length ∈ [0, 1], matching the values and
    rates (per second) of an event function at both ends of an interval."""
    dg = g1 - g0
    c1, e1 = d0 * length, d1 * length
    return g0, c1, 3.0 * dg - 2.0 * c1 - e1, c1 + e1 - 2.0 * dg


def _hermite_min(g0: float, d0: float, g1: float, d1: float, length: float) -> float | None:
    """Location (s) of the cubic Hermite interpolant's interior minimum, if any. Scalar
    arithmetic: this runs whenever an event function has a local minimum in a sub-step."""
    _, c1, c2, c3 = _hermite_cubic(g0, d0, g1, d1, length)
    # p'(u) = c1 + 2 c2 u + 3 c3 u², a minimum where p' = 0 and p'' = 2 c2 + 6 c3 u > 0.
    if c3 == 0.0:
        candidates = [-c1 / (2.0 * c2)] if c2 > 0.0 else []
    else:
        disc = c2 * c2 - 3.0 * c3 * c1
        if disc < 0.0:
            return None
        q = -(c2 + math.copysign(math.sqrt(disc), c2))
        candidates = [q / (3.0 * c3)] + ([c1 / q] if q != 0.0 else [])
    for u in candidates:
        if 0.0 < u < 1.0 and 2.0 * c2 + 6.0 * c3 * u > 0.0:
            return u * length
    return None


def _hermite_root(g0: float, d0: float, g1: float, d1: float, length: float) -> float | None:
    """A root in (0, length] of the cubic Hermite interpolant (g0 > 0 ≥ g1), as a starting
    guess: bracketed Newton on the cubic, scalar arithmetic."""
    c0, c1, c2, c3 = _hermite_cubic(g0, d0, g1, d1, length)
    lo, hi = 0.0, 1.0
    u = g0 / (g0 - g1) if g0 != g1 else 0.5
    for _ in range(30):
        p = c0 + u * (c1 + u * (c2 + u * c3))
        if p > 0.0:
            lo = u
        else:
            hi = u
        dp = c1 + u * (2.0 * c2 + 3.0 * u * c3)
        nxt = u - p / dp if dp != 0.0 else 0.5 * (lo + hi)
        if not lo < nxt < hi:
            nxt = 0.5 * (lo + hi)
        if abs(nxt - u) < 1e-12:
            return nxt * length
        u = nxt
    return u * length


def _check_params(act: ActuatorParams, link: LinkParams, target: TargetParams) -> None:
    checks = {
        "sun.inertia_kgm2": act.sun.inertia_kgm2,
        "ring.inertia_kgm2": act.ring.inertia_kgm2,
        "sun.reduction": act.sun.reduction,
        "ring.reduction": act.ring.reduction,
        "link.length_m": link.length_m,
        "target.k_h": target.k_h,
        "target.m_h": target.m_h,
        "target.k_d": target.k_d,
    }
    for name, v in checks.items():
        if not (v > 0.0 and math.isfinite(v)):
            raise ValueError(f"{name} must be > 0, got {v}")
    non_neg = {
        "sun.coulomb_nm": act.sun.coulomb_nm,
        "ring.coulomb_nm": act.ring.coulomb_nm,
        "sun.viscous_nms": act.sun.viscous_nms,
        "ring.viscous_nms": act.ring.viscous_nms,
        "carrier_inertia_kgm2": act.carrier_inertia_kgm2,
        "link.inertia_kgm2": link.inertia_kgm2,
        "link.payload_kg": link.payload_kg,
        "target.c_d": target.c_d,
    }
    for name, v in non_neg.items():
        if not (v >= 0.0 and math.isfinite(v)):
            raise ValueError(f"{name} must be >= 0, got {v}")


# ---------------------------------------------------------------------- passive collision
@dataclass(frozen=True)
class PassiveCollision:
    """A passive (zero motor torque) collision from first contact (t = 0).

    ``peak_force_n`` is max F_s (N), located on the exact solution; ``time_to_peak_s`` from
    first contact. Traces (numpy arrays, one entry per sub-step boundary and per event):
    ``t_s``, ``force_n`` (F_s), ``contact_force_n`` (F_env), ``gamma_s`` (γ, NaN with the
    output at rest), ``tip_speed_m_s``, ``sun_speed_rad_s``, ``ring_speed_rad_s``.
    ``contacts`` counts contact phases (1 = contact never lost and regained).
    ``robot_mass_kg`` is m_r of the mode (impulsive effective mass at the tip).
    """

    mode: Mode
    v0_m_s: float
    gamma0: float
    robot_mass_kg: float
    peak_force_n: float
    time_to_peak_s: float
    t_s: np.ndarray
    force_n: np.ndarray
    contact_force_n: np.ndarray
    gamma_s: np.ndarray
    tip_speed_m_s: np.ndarray
    sun_speed_rad_s: np.ndarray
    ring_speed_rad_s: np.ndarray
    contacts: int
    events: tuple[tuple[float, str], ...]


def simulate_passive_collision(
    act: ActuatorParams,
    link: LinkParams,
    target: TargetParams,
    *,
    mode: Mode | str,
    v0_m_s: float,
    gamma0: float | None = None,
    gravity: bool = False,
    duration_s: float | None = None,
    substep_s: float = 1e-4,
) -> PassiveCollision:
    """The passive collision of the motor-side model (2) against the target, from first contact.

    At t = 0 the tip touches the target (x_mr = x_h = 0) moving at ``v0_m_s`` (m/s, > 0) with
    internal ratio ``gamma0`` (None = γ_opt; forced to 0 for sda-sun and 1 for sda-ring, whose
    other drive train is locked). Motor torques are zero; both motors' viscous and Coulomb
    friction act. ``gravity`` adds the payload's weight in line with the collision, a constant
    torque M_pl g l driving the link into the target. ``duration_s`` defaults to one natural
    period 2π √(m_eff / k_eff) of the one-mass reduction (compression, rebound and separation).
    """
    from .params import STANDARD_GRAVITY_M_S2

    mode = Mode(mode)
    if not (v0_m_s > 0.0 and math.isfinite(v0_m_s)):
        raise ValueError(f"v0_m_s must be > 0, got {v0_m_s}")
    locked: Literal["sun", "ring"] | None
    if mode is Mode.SDA_SUN:
        gamma0, locked = 0.0, "ring"
    elif mode is Mode.SDA_RING:
        gamma0, locked = 1.0, "sun"
    else:
        locked = None
        gamma0 = gamma_opt(act) if gamma0 is None else float(gamma0)
        if not (0.0 <= gamma0 <= 1.0):
            raise ValueError(f"gamma0 must lie in [0, 1], got {gamma0}")
    _check_params(act, link, target)
    l = link.length_m
    m_r = link.payload_kg + (link.inertia_kgm2 + reflected_inertia_kgm2(act, mode)) / l**2
    if duration_s is None:
        k_eff = series(target.k_d, target.k_h)
        duration_s = 2.0 * math.pi * math.sqrt((m_r + target.m_h) / k_eff)
    if not (duration_s > 0.0 and math.isfinite(duration_s)):
        raise ValueError(f"duration_s must be > 0, got {duration_s}")
    link_speed = v0_m_s / l
    sun_speed = 0.0 if locked == "sun" else (1.0 - gamma0) * link_speed / act.sun.r
    ring_speed = 0.0 if locked == "ring" else gamma0 * link_speed / act.ring.r
    tau_g = link.payload_kg * STANDARD_GRAVITY_M_S2 * l if gravity else None
    dyn = DmaDynamics(
        act,
        link,
        target,
        locked=locked,
        contact_angle_rad=0.0,
        gravity_torque_fn=tau_g,
        substep_s=substep_s,
        record_events=True,
        initial_state=DmaState(sun_speed_rad_s=sun_speed, ring_speed_rad_s=ring_speed),
    )
    if not dyn.in_contact:  # only if c_d = 0 and v0 = 0, excluded above
        raise ValueError("the initial state is not in contact")
    record: list[tuple[float, np.ndarray, tuple[bool, int, int]]] = [(0.0, dyn._w.copy(), dyn._key)]
    dyn._recorder = record
    n = max(1, math.ceil(duration_s / substep_s - 1e-9))
    h = duration_s / n
    chunk = 200
    done = 0
    while done < n:
        k = min(chunk, n - done)
        dyn.step(k * h, 0.0, 0.0, substeps=k)
        done += k
    dyn._recorder = None
    peak, t_peak = _exact_peak(dyn, record)

    t = np.array([r[0] for r in record])
    w = np.array([r[1] for r in record])
    contact = np.array([r[2][0] for r in record])
    f_env = np.where(contact, np.maximum(w @ dyn._fenv_row, 0.0), 0.0)
    out_speed = w[:, 2] * act.sun.r + w[:, 3] * act.ring.r
    with np.errstate(invalid="ignore", divide="ignore"):
        gamma = np.where(out_speed != 0.0, act.ring.r * w[:, 3] / out_speed, np.nan)
    return PassiveCollision(
        mode=mode,
        v0_m_s=float(v0_m_s),
        gamma0=float(gamma0),
        robot_mass_kg=m_r,
        peak_force_n=peak,
        time_to_peak_s=t_peak,
        t_s=t,
        force_n=target.k_h * w[:, _XH],
        contact_force_n=f_env,
        gamma_s=gamma,
        tip_speed_m_s=out_speed * l,
        sun_speed_rad_s=w[:, 2].copy(),
        ring_speed_rad_s=w[:, 3].copy(),
        contacts=dyn.contact_phases,
        events=tuple(dyn.events or ()),
    )


def _exact_peak(dyn: DmaDynamics, record: list) -> tuple[float, float]:
    """Max of x_h over the recorded piecewise-exact trajectory: where v_h crosses zero downward."""
    xh = np.array([r[1][_XH] for r in record])
    k_best = int(np.argmax(xh))
    best_x, best_t = float(xh[k_best]), record[k_best][0]
    vh_row = _unit(_VH)
    for i in (k_best - 1, k_best):
        if i < 0 or i + 1 >= len(record):
            continue
        (ta, wa, key), (tb, wb, _) = record[i], record[i + 1]
        if tb <= ta or not (wa[_VH] > 0.0 >= wb[_VH]):
            continue
        a_mat = dyn._mode(key).a
        probe = _ModeData(key, a_mat, vh_row[None, :], (vh_row @ a_mat)[None, :], [(_STOP, None, 0)], np.zeros(1))
        flow = _Flow(probe, wa, tb - ta)
        tau = _root(flow, 0, tb - ta, wa[_VH], float(probe.ga[0] @ wa), wb[_VH], float(probe.ga[0] @ wb))
        x = float(flow.state(tau)[_XH])
        if x > best_x:
            best_x, best_t = x, ta + tau
    return dyn.target.k_h * best_x, best_t
