"""Padding in series with the soft layer (MODEL.md §2)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dmadrive.model import PaddingParams, TargetParams
from dmadrive.model.collision import closed_form_collision, simulate_collision
from dmadrive.model.padding import contact_layer, one_mass_spring_damper, padded_layer, series

TARGET = TargetParams(k_h=50_000.0)


def test_series_of_springs() -> None:
    assert series(2.0, 2.0) == pytest.approx(1.0)
    assert series(3.0, math.inf) == 3.0
    assert series(0.0, 5.0) == 0.0
    np.testing.assert_allclose(series(np.array([2.0, 4.0]), 4.0), [4 / 3, 2.0])


def test_layer_with_and_without_padding() -> None:
    assert contact_layer(TARGET) == (330_000.0, 34.0)
    k_c, c_c = contact_layer(TARGET, PaddingParams(110_000.0))
    assert k_c == pytest.approx(82_500.0)
    assert c_c == 34.0  # no damping of its own
    _, c_c = contact_layer(TARGET, PaddingParams(110_000.0, 34.0))
    assert c_c == pytest.approx(17.0)


def test_closed_form_sees_everything_in_series() -> None:
    k_eff, _ = one_mass_spring_damper(TARGET, PaddingParams(100_000.0))
    assert k_eff == pytest.approx(1.0 / (1 / 330_000 + 1 / 50_000 + 1 / 100_000))


def test_array_layer() -> None:
    k_c, c_c = padded_layer(np.array([330e3, 100e3]), np.array([34.0, 0.0]), PaddingParams(100e3, 10.0))
    np.testing.assert_allclose(k_c, [330e3 * 100e3 / 430e3, 50e3])
    np.testing.assert_allclose(c_c, [340 / 44, 0.0])


@pytest.mark.parametrize("padding", [PaddingParams(0.0), PaddingParams(-1.0), PaddingParams(1e5, 0.0)])
def test_bad_padding_is_named(padding: PaddingParams) -> None:
    with pytest.raises(ValueError, match="padding"):
        contact_layer(TARGET, padding)


def test_soft_padding_lowers_the_peak_in_both_models() -> None:
    pad = PaddingParams(20_000.0)
    for run in (closed_form_collision, simulate_collision):
        bare = run(12.0, TARGET, 0.5, gravity=True)
        padded = run(12.0, TARGET, 0.5, gravity=True, padding=pad)
        assert padded.peak_force_n < 0.9 * bare.peak_force_n
        assert padded.time_to_peak_s > bare.time_to_peak_s
