"""The study's figures recomputed (issue 13 §3): the library behind scripts/reproduce_study.py.

The sampling-rate trials are the sampling-rate experiment's own (tested with it); here the
model-side figures against MODEL.md §4, and the table and PNGs from a small set of them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dmadrive.config import load_config
from dmadrive.experiments import study
from dmadrive.experiments.study_report import StudyFigures, study_table, write_figures


def test_falling_mass_cases_are_the_studys() -> None:
    # MODEL.md §4: 5 kg about 292 N at about 19 ms, 20 kg about 703 N at 41 ms, 12 kg about 500 N
    for mass, peak, t_peak in ((5.0, 292.0, 0.019), (20.0, 703.0, 0.041), (12.0, 500.0, None)):
        case = study.study_case(mass)
        assert case["peak_n"] == pytest.approx(peak, rel=0.03)
        assert case["closed_peak_n"] == pytest.approx(case["peak_n"], rel=0.04)
        if t_peak is not None:
            assert case["time_to_peak_s"] == pytest.approx(t_peak, rel=0.05)


def test_bench_modes_and_gamma_show_what_the_study_found() -> None:
    cfg = load_config(None)
    peaks = {r.name: r.peak_n for r in study.bench_modes(cfg)}
    assert peaks["dma γ=0.2"] < peaks["sda-sun"] < peaks["sda-ring"]
    g = study.gamma_curve(cfg, gammas=np.array([0.0, 0.2, 0.5, 1.0]))
    assert g.gamma_at_minimum == 0.2 and g.peak_n[-1] > g.peak_n[0]  # shallow minimum, rising to γ = 1
    np.testing.assert_allclose(g.peak_frictionless_n, g.peak_frictionless_n[0], rtol=1e-9)  # γ only via friction


def test_padding_curve_finds_where_the_skull_limit_is_reached() -> None:
    p = study.padding_curve(load_config(None), k_r_n_per_m=np.array([3e3, 1e4, 3e4, 1e5]))
    assert np.all(np.diff(p.peak_n) > 0) and p.unpadded_peak_n > p.peak_n[-1]
    k = p.stiffest_within_limit_n_per_m
    assert k is not None and 1e4 < k < 3e4 and p.limit_n == 130.0


def test_table_and_figures(tmp_path: Path) -> None:
    cfg = load_config(None)
    curve = study._curve("mass", "m", np.array([5.0, 20.0]), np.array([5.0, 20.0]), 50e3, 0.5, study.STUDY_TARGET)
    grid = study.GridSummary(2, (0.019, 0.040), 0.02, 0.01, 0.05, 0.03, True, 1.0, False)
    g = study.gamma_curve(cfg, gammas=np.array([0.0, 1.0]))
    p = study.padding_curve(cfg, k_r_n_per_m=np.array([1e4, 1e5]))
    rows = [study.SamplingRow("dma γ=0.2", T, 100.0 + T * 1e3, T * 5, 0.3, "completed") for T in (0.001, 0.005)]
    fig = StudyFigures(
        [curve], grid, {5.0: study.study_case(5.0)}, study.bench_modes(cfg), g, p, study.SamplingStudy(rows, "")
    )
    table = study_table(fig)
    assert table.startswith("| finding | study (MODEL.md §4) | reproduced |")
    assert "292 N at 19 ms" in table and "5.0 ms, 25.0 ms" in table
    pngs = write_figures(fig, tmp_path)
    assert {p.name for p in pngs} >= {
        "falling_mass_mass.png",
        "sda_vs_dma.png",
        "dma_peak_vs_gamma.png",
        "padding_vs_skull_limit.png",
        "sampling_period.png",
    }
