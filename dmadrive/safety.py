"""ISO/TS 15066 body regions, force limits and permissible speeds (MODEL.md §5).

The body-region table of Annex A (Table A.2): effective stiffness K, effective mass m_H
and the quasi-static force limit. A transient contact may reach twice the quasi-static
force, except at the skull and the face. The permissible speed of a transient contact
(Annex A) is

    v = F_max / √(μ K),    μ = (1/m_H + 1/m_R)⁻¹

with F_max the transient limit: the speed at which the robot's kinetic energy, shared
through the reduced mass μ, compresses a spring K up to F_max. SI units throughout (the
table's N/mm are stored as N/m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import UserError
from .model.collision import simulate_collision
from .model.params import PaddingParams, TargetParams


@dataclass(frozen=True)
class BodyRegion:
    """One body region: ``stiffness_n_per_m`` K, ``effective_mass_kg`` m_H,
    ``quasi_static_limit_n`` F_max for a quasi-static (clamping) contact, and the factor
    that gives the transient limit."""

    name: str
    description: str
    stiffness_n_per_m: float
    effective_mass_kg: float
    quasi_static_limit_n: float
    transient_factor: float = 2.0

    @property
    def transient_limit_n(self) -> float:
        """F_max of a transient contact, N."""
        return self.transient_factor * self.quasi_static_limit_n


def _region(name: str, description: str, k_n_per_mm: float, m_kg: float, f_n: float, factor: float = 2.0) -> BodyRegion:
    return BodyRegion(name, description, k_n_per_mm * 1000.0, m_kg, f_n, factor)


BODY_REGIONS: dict[str, BodyRegion] = {
    r.name: r
    for r in (
        _region("skull", "skull and forehead", 150, 4.4, 130, factor=1.0),
        _region("face", "face", 75, 4.4, 65, factor=1.0),
        _region("neck", "neck", 50, 1.2, 150),
        _region("back", "back and shoulders", 35, 40, 210),
        _region("chest", "chest", 25, 40, 140),
        _region("abdomen", "abdomen", 10, 40, 110),
        _region("pelvis", "pelvis", 25, 40, 180),
        _region("upper-arm", "upper arm and elbow", 30, 3, 150),
        _region("lower-arm", "lower arm and wrist", 40, 2, 160),
        _region("hand", "hand and fingers", 75, 0.6, 140),
        _region("thigh", "thigh and knee", 50, 75, 220),
        _region("lower-leg", "lower leg", 60, 75, 130),
    )
}
"""ISO/TS 15066 Annex A, Table A.2, by the names used on the command line."""


def body_region(name: str) -> BodyRegion:
    """The region called ``name`` (case and ``_``/space for ``-`` do not matter);
    :class:`UserError` listing the valid names otherwise."""
    key = name.strip().lower().replace("_", "-").replace(" ", "-")
    try:
        return BODY_REGIONS[key]
    except KeyError:
        raise UserError(f"unknown body region {name!r}; valid: {', '.join(BODY_REGIONS)}") from None


def reduced_mass_kg(human_mass_kg: float, robot_mass_kg: float) -> float:
    """μ = (1/m_H + 1/m_R)⁻¹, kg."""
    if not (human_mass_kg > 0 and robot_mass_kg > 0):
        raise UserError(f"masses: must be > 0, got m_H {human_mass_kg}, m_R {robot_mass_kg}")
    return 1.0 / (1.0 / human_mass_kg + 1.0 / robot_mass_kg)


def permissible_speed_m_s(region: BodyRegion, robot_mass_kg: float) -> float:
    """ISO/TS 15066 Annex A: v = F_max / √(μ K) with the transient F_max, m/s."""
    mu = reduced_mass_kg(region.effective_mass_kg, robot_mass_kg)
    return region.transient_limit_n / math.sqrt(mu * region.stiffness_n_per_m)


@dataclass(frozen=True)
class LimitCheck:
    """A peak force against a region's limit: ``within_limit`` when peak ≤ limit;
    ``ratio`` = peak / limit."""

    region: str
    limit_n: float
    peak_force_n: float
    transient: bool

    @property
    def within_limit(self) -> bool:
        return self.peak_force_n <= self.limit_n

    @property
    def ratio(self) -> float:
        return self.peak_force_n / self.limit_n


def check_peak(peak_force_n: float, region: BodyRegion, *, transient: bool = True) -> LimitCheck:
    """Check a predicted or measured peak force (N) against the region's transient (or
    quasi-static) limit."""
    if not (math.isfinite(peak_force_n) and peak_force_n >= 0):
        raise UserError(f"peak force: must be a finite value >= 0, got {peak_force_n}")
    limit = region.transient_limit_n if transient else region.quasi_static_limit_n
    return LimitCheck(region.name, limit, peak_force_n, transient)


def region_target(region: BodyRegion, template: TargetParams | None = None) -> TargetParams:
    """The PRMS target set to the region: k_h = K, the template's (default) soft layer
    and plate."""
    t = template or TargetParams()
    return TargetParams(k_h=region.stiffness_n_per_m, m_h=t.m_h, k_d=t.k_d, c_d=t.c_d)


def simulated_permissible_speed_m_s(
    robot_mass_kg: float,
    region: BodyRegion,
    *,
    target: TargetParams | None = None,
    gravity: bool = False,
    c_act_n_s_per_m: float = 0.0,
    coulomb_n: float = 0.0,
    padding: PaddingParams | None = None,
    rel_tol: float = 1e-4,
    max_speed_m_s: float = 50.0,
) -> float | None:
    """The speed at which the switching simulation's peak F_s equals the region's
    transient limit, against the PRMS target with k_h = K (:func:`region_target`), m/s.

    Bracketing and Illinois regula falsi on the speed (the peak rises with speed; without
    gravity and Coulomb friction exactly in proportion, so it converges at once). Returns
    0.0 when even a contact at rest reaches the limit (the weight alone, with gravity),
    and None when no speed up to ``max_speed_m_s`` does.
    """
    tgt = region_target(region, target)
    limit = region.transient_limit_n

    def excess(v: float) -> float:
        r = simulate_collision(
            robot_mass_kg,
            tgt,
            v,
            gravity=gravity,
            c_act_n_s_per_m=c_act_n_s_per_m,
            coulomb_n=coulomb_n,
            padding=padding,
        )
        return r.peak_force_n - limit

    lo, f_lo = 0.0, excess(0.0) if gravity else -limit  # at rest and level nothing pushes
    if f_lo >= 0:
        return 0.0
    hi = min(permissible_speed_m_s(region, robot_mass_kg), max_speed_m_s)
    f_hi = excess(hi)
    while f_hi < 0:
        lo, f_lo = hi, f_hi
        if hi >= max_speed_m_s:
            return None
        hi = min(2.0 * hi, max_speed_m_s)
        f_hi = excess(hi)
    side = 0
    for _ in range(100):
        v = hi - f_hi * (hi - lo) / (f_hi - f_lo)
        if not lo < v < hi:
            v = 0.5 * (lo + hi)
        f = excess(v)
        if f >= 0:
            hi, f_hi = v, f
            if side == 1:
                f_lo *= 0.5
            side = 1
        else:
            lo, f_lo = v, f
            if side == -1:
                f_hi *= 0.5
            side = -1
        if hi - lo <= rel_tol * hi or abs(f) <= 1e-9 * limit:
            break
    return v
