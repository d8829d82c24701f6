"""Soft padding on the robot, in series with the target's soft layer (MODEL.md §2).

The padding (stiffness k_r, damping c_r) and the PRMS soft layer (k_d, c_d) are combined,
as in MODEL.md, into one Kelvin–Voigt element with the series stiffness and the series
damping:

    k_c = (1/k_d + 1/k_r)⁻¹,    c_c = (1/c_d + 1/c_r)⁻¹

A padding without damping of its own (``c_r`` None) leaves c_c = c_d. This is MODEL.md's
lumped form, not the exact series of two Kelvin–Voigt elements (which would carry the
massless node between them as an extra state); it keeps every phase of the collision a
linear system of the same size, padded or not.

The one-mass closed form sees the contact layer in series with the PRMS spring:
k_eff = (1/k_c + 1/k_h)⁻¹ = (1/k_d + 1/k_h + 1/k_r)⁻¹ and c_eff = c_c.
"""

from __future__ import annotations

import math

import numpy as np

from .params import PaddingParams, TargetParams


def series(a, b):
    """(1/a + 1/b)⁻¹ for springs or dampers in series (floats or numpy arrays); a zero
    element gives zero and an infinite one drops out."""
    a_arr, b_arr = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(np.isinf(a_arr), b_arr, np.where(np.isinf(b_arr), a_arr, a_arr * b_arr / (a_arr + b_arr)))
    out = np.where((a_arr == 0.0) | (b_arr == 0.0), 0.0, out)
    return float(out) if out.ndim == 0 else out


def check_padding(padding: PaddingParams | None) -> None:
    """Raise ValueError naming the bad field of a padding."""
    if padding is None:
        return
    if not padding.k_r > 0:
        raise ValueError(f"padding stiffness k_r: must be > 0, got {padding.k_r}")
    if padding.c_r is not None and not padding.c_r > 0:
        raise ValueError(f"padding damping c_r: must be > 0, got {padding.c_r}")


def contact_layer(target: TargetParams, padding: PaddingParams | None = None) -> tuple[float, float]:
    """(k_c N/m, c_c N·s/m): the element between the robot and the PRMS plate."""
    return padded_layer(target.k_d, target.c_d, padding)


def padded_layer(k_d_n_per_m, c_d_n_s_per_m, padding: PaddingParams | None = None):
    """(k_c, c_c) for a soft layer k_d, c_d (floats or arrays) with an optional padding."""
    check_padding(padding)
    if padding is None:
        return series(k_d_n_per_m, math.inf), series(c_d_n_s_per_m, math.inf)
    c_r = math.inf if padding.c_r is None else padding.c_r
    return series(k_d_n_per_m, padding.k_r), series(c_d_n_s_per_m, c_r)


def one_mass_spring_damper(target: TargetParams, padding: PaddingParams | None = None) -> tuple[float, float]:
    """(k_eff N/m, c_eff N·s/m) of the closed form: the contact layer in series with k_h."""
    k_c, c_c = contact_layer(target, padding)
    return series(k_c, target.k_h), c_c
