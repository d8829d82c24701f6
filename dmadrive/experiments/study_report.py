"""The study's figures as PNGs and its table as Markdown, beside MODEL.md §4's values.

The data is :mod:`.study`'s; this module only draws and writes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from .study import Curve, GammaCurve, GridSummary, ModeRow, PaddingCurve, SamplingStudy

if TYPE_CHECKING:
    from matplotlib.figure import Figure


@dataclass
class StudyFigures:
    """Everything :mod:`.study` computed, for :func:`write_figures` and :func:`study_table`."""

    curves: list[Curve]
    grid: GridSummary
    cases: dict[float, dict[str, float]]  # falling mass (kg) → study_case()
    modes: list[ModeRow]
    gamma: GammaCurve
    padding: PaddingCurve
    sampling: SamplingStudy | None


def _plt() -> ModuleType:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_figures(fig: StudyFigures, folder: Path) -> list[Path]:
    """One PNG per figure of the study in ``folder``; returns their paths."""
    plt = _plt()
    folder.mkdir(parents=True, exist_ok=True)
    out: list[Path] = []

    def save(f: Figure, name: str) -> None:
        f.tight_layout()
        path = folder / name
        f.savefig(path, dpi=120)
        plt.close(f)
        out.append(path)

    for c in fig.curves:
        f, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
        a1.plot(c.x, c.peak_n, "o-", ms=3, label="switching simulation")
        a1.plot(c.x, c.closed_peak_n, "s--", ms=3, label="closed form")
        a1.set_xlabel(c.x_label)
        a1.set_ylabel("peak F_s, N")
        a1.legend()
        a2.plot(c.x, np.asarray(c.time_to_peak_s) * 1e3, "o-", ms=3, label="switching simulation")
        a2.plot(c.x, np.asarray(c.closed_time_to_peak_s) * 1e3, "s--", ms=3, label="closed form")
        a2.set_xlabel(c.x_label)
        a2.set_ylabel("time to peak, ms")
        if np.max(c.x) >= 1e4:  # stiffness: 20k rather than 20000 on crowded ticks
            from matplotlib.ticker import EngFormatter

            for a in (a1, a2):
                a.xaxis.set_major_formatter(EngFormatter())
        f.suptitle(f"falling mass: peak force and time to peak against {c.name}")
        save(f, f"falling_mass_{c.name}.png")

    f, ax = plt.subplots(figsize=(6, 4))
    ax.bar([r.name for r in fig.modes], [r.peak_n for r in fig.modes], color=["C0", "C1", "C2"][: len(fig.modes)])
    ax.set_ylabel("peak F_s, N")
    ax.set_title("passive impact on the bench: the two SDAs and the DMA")
    save(f, "sda_vs_dma.png")

    f, ax = plt.subplots(figsize=(6, 4))
    ax.plot(fig.gamma.gamma, fig.gamma.peak_n, "o-", ms=3, label="with friction")
    ax.plot(fig.gamma.gamma, fig.gamma.peak_frictionless_n, "s--", ms=3, label="without friction")
    ax.set_xlabel("initial internal speed ratio γ")
    ax.set_ylabel("peak F_s, N")
    ax.set_title("DMA: peak force against γ")
    ax.legend()
    save(f, "dma_peak_vs_gamma.png")

    p = fig.padding
    f, ax = plt.subplots(figsize=(6, 4))
    ax.semilogx(p.k_r_n_per_m, p.peak_n, "o-", ms=3, label=f"padded, {p.speed_m_s:g} m/s")
    ax.axhline(p.limit_n, color="C3", ls="--", label=f"skull limit {p.limit_n:g} N")
    ax.axhline(p.unpadded_peak_n, color="0.5", ls=":", label=f"no padding {p.unpadded_peak_n:.0f} N")
    ax.set_xlabel("padding stiffness k_r, N/m")
    ax.set_ylabel("peak F_s, N")
    ax.set_title("padding against the skull limit (DMA, γ = 0.2)")
    ax.legend()
    save(f, "padding_vs_skull_limit.png")

    if fig.sampling is not None and fig.sampling.rows:
        f, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
        for mode in dict.fromkeys(r.mode for r in fig.sampling.rows):
            rows = [r for r in fig.sampling.rows if r.mode == mode]
            periods = [r.period_s * 1e3 for r in rows]
            a1.plot(periods, [r.detection_delay_s * 1e3 for r in rows], "o-", label=mode)
            a2.plot(periods, [r.peak_n for r in rows], "o-", label=mode)
        a1.set_xlabel("sampling period T, ms")
        a1.set_ylabel("detection delay, ms")
        a2.set_xlabel("sampling period T, ms")
        a2.set_ylabel("peak F_s, N")
        a1.legend()
        f.suptitle("collision detection against the sampling period (simulated bench)")
        save(f, "sampling_period.png")
    return out


def _n(x: float | None, fmt: str = "{:.0f}") -> str:
    return "—" if x is None or not math.isfinite(x) else fmt.format(x)


def _ms(x: float) -> str:
    return _n(x * 1e3, "{:.1f}") + " ms" if x is not None and math.isfinite(x) else "—"


def study_table(fig: StudyFigures) -> str:
    """The Markdown table: each finding of MODEL.md §4, the study's value, the reproduction."""
    rows: list[tuple[str, str, str]] = []
    study_values = {5.0: ("292 N at 19 ms"), 20.0: ("703 N at 41 ms"), 12.0: ("500 N")}
    for mass, quoted in study_values.items():
        c = fig.cases.get(mass)
        if c is None:
            continue
        rows.append(
            (
                f"falling mass {mass:g} kg (k_h 50 kN/m, 0.5 m/s)",
                quoted,
                f"{_n(c['peak_n'])} N at {_ms(c['time_to_peak_s'])} (closed form {_n(c['closed_peak_n'])} N "
                f"at {_ms(c['closed_time_to_peak_s'])})",
            )
        )
    g = fig.grid
    rows.append(
        (
            "peaks after first contact, over the grid",
            "17–79 ms",
            f"{_ms(g.time_to_peak_range_s[0])} – {_ms(g.time_to_peak_range_s[1])} ({g.cases} cases, "
            f"{g.share_within_study_range * 100:.0f} % within 17–79 ms"
            + ("; the latest is a second impact's, after a separation)" if g.longest_after_separation else ")"),
        )
    )
    rows.append(
        ("heavier, stiffer, faster raise the peak", "yes", "yes" if g.heavier_stiffer_faster_raise_peak else "no")
    )
    rows.append(
        (
            "closed form vs simulation, force",
            "within ≈ 4 %",
            f"median {g.median_force_deviation * 100:.1f} %, at most {g.max_force_deviation * 100:.1f} %",
        )
    )
    rows.append(
        (
            "closed form vs simulation, time to peak",
            "within ≈ 2.5 %",
            f"median {g.median_time_deviation * 100:.1f} %, at most {g.max_time_deviation * 100:.0f} %",
        )
    )
    order = " < ".join(f"{r.name} {r.peak_n:.0f} N" for r in sorted(fig.modes, key=lambda r: r.peak_n))
    rows.append(("bench (0.4 m/s): DMA < SDA-sun < SDA-ring", "DMA < SDA-sun < SDA-ring", order))
    gm = fig.gamma
    rows.append(
        (
            "DMA peak against γ, with friction",
            "shallow minimum at small γ, rising toward γ = 1",
            f"minimum {gm.peak_n.min():.0f} N at γ = {gm.gamma_at_minimum:g}; γ = 0: {gm.peak_n[0]:.0f} N, "
            f"γ = 1: {gm.peak_n[-1]:.0f} N",
        )
    )
    spread = float(np.ptp(gm.peak_frictionless_n))
    rows.append(
        (
            "DMA peak against γ, without friction",
            "the same for every γ",
            f"{gm.peak_frictionless_n.mean():.1f} N, spread {spread:.2g} N",
        )
    )
    p = fig.padding
    k = p.stiffest_within_limit_n_per_m
    rows.append(
        (
            "padding for the skull (130 N)",
            "—",
            f"unpadded {p.unpadded_peak_n:.0f} N; within the limit up to k_r ≈ {_n(k, '{:,.0f}')} N/m".replace(
                ",", " "
            ),
        )
    )
    if fig.sampling is not None:
        for mode in dict.fromkeys(r.mode for r in fig.sampling.rows):
            rs = [r for r in fig.sampling.rows if r.mode == mode]
            rows.append(
                (
                    f"detection delay, {mode}, T = " + "/".join(f"{r.period_s * 1e3:g}" for r in rs) + " ms",
                    "several ms at 1 ms, later at 2, much later at 5",
                    ", ".join(_ms(r.detection_delay_s) for r in rs),
                )
            )
            rows.append(
                (
                    f"peak force, {mode}, T = " + "/".join(f"{r.period_s * 1e3:g}" for r in rs) + " ms",
                    "rises with T (reaction on detection)",
                    ", ".join(f"{_n(r.peak_n)} N" for r in rs)
                    + "; share at detection "
                    + ", ".join(_n(r.share_of_peak_at_detection * 100, "{:.0f} %") for r in rs),
                )
            )
    lines = ["| finding | study (MODEL.md §4) | reproduced |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return "\n".join(lines) + "\n"


def figure_names(paths: Sequence[Path]) -> str:
    return "\n".join(f"- `{p.name}`" for p in paths)
