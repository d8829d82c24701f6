"""The human side of results: a table a lab pastes into a report, and the plots (matplotlib)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from ..record import load_run
from .trial import TrialResult

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .common import ExperimentResult


def _f(x: float | None, scale: float = 1.0, fmt: str = "{:.1f}") -> str:
    if x is None or not math.isfinite(x):
        return "—"
    return fmt.format(x * scale)


def trials_table(trials: Sequence[TrialResult]) -> str:
    """A fixed-width table: mode, γ, T, reaction, (repeat r, whose seed is ``[sim] seed`` + r),
    contact speed, peak, time to peak, model, detection, and the reaction's delay (first contact →
    first zero-torque COMMAND; negative for the cut-off before contact) with the share of the peak
    on the target by then, and the status."""
    repeated = any(t.repeat for t in trials)
    head = (
        "mode",
        "γ",
        "T ms",
        "reaction",
        *(("r",) if repeated else ()),
        "v_c m/s",
        "peak N",
        "t_peak ms",
        "model N",
        "Δ %",
        "det. ms",
        "F_det N",
        "F_det/peak",
        "react ms",
        "F_react/peak",
        "status",
    )
    rows = []
    for t in trials:
        dev = (
            (t.peak_force_n / t.model_peak_force_n - 1) * 100
            if (math.isfinite(t.model_peak_force_n) and t.model_peak_force_n > 0 and math.isfinite(t.peak_force_n))
            else math.nan
        )
        rows.append(
            (
                t.mode,
                "—" if t.gamma is None else f"{t.gamma:g}",
                f"{t.period_s * 1e3:g}",
                t.reaction,
                *((str(t.repeat),) if repeated else ()),
                _f(t.contact_speed_m_s, fmt="{:.3f}"),
                _f(t.peak_force_n),
                _f(t.time_to_peak_s, 1e3),
                _f(t.model_peak_force_n),
                _f(dev, fmt="{:+.1f}"),
                _f(t.detection_delay_s, 1e3),
                _f(t.force_at_detection_n),
                _f(t.share_of_peak_at_detection, 100, "{:.0f} %"),
                _f(t.reaction_delay_s, 1e3),
                _f(t.share_of_peak_at_reaction, 100, "{:.0f} %"),
                t.status if t.reason is None else f"{t.status}: {t.reason}",
            )
        )
    return _table(head, rows)


def _table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)), "  ".join("-" * w for w in widths)]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(line.rstrip() for line in lines)


def _mean_sd(values: Sequence[float], scale: float = 1.0, fmt: str = "{:.1f}") -> str:
    finite = [v * scale for v in values if v is not None and math.isfinite(v)]
    if not finite:
        return "—"
    mean = float(np.mean(finite))
    sd = float(np.std(finite, ddof=1)) if len(finite) > 1 else math.nan
    return f"{fmt.format(mean)} ± {fmt.format(sd)}" if math.isfinite(sd) else fmt.format(mean)


def repeats_table(trials: Sequence[TrialResult]) -> str:
    """Mean ± sample standard deviation over the repeats of each setting (mode, γ, T),
    from its completed trials only (``n`` of how many ran)."""
    groups: dict[tuple[str, float | None, float, str], list[TrialResult]] = {}
    for t in trials:
        groups.setdefault((t.mode, t.gamma, t.period_s, t.reaction), []).append(t)
    head = ("mode", "γ", "T ms", "reaction", "n", "v_c m/s", "peak N", "t_peak ms", "det. ms", "F_det N")
    rows = []
    for (mode, gamma, period_s, reaction), ts in groups.items():
        ok = [t for t in ts if t.status == "completed"]
        rows.append(
            (
                mode,
                "—" if gamma is None else f"{gamma:g}",
                f"{period_s * 1e3:g}",
                reaction,
                f"{len(ok)} of {len(ts)}",
                _mean_sd([t.contact_speed_m_s for t in ok], fmt="{:.3f}"),
                _mean_sd([t.peak_force_n for t in ok]),
                _mean_sd([t.time_to_peak_s for t in ok], 1e3),
                _mean_sd([t.detection_delay_s for t in ok], 1e3),
                _mean_sd([t.force_at_detection_n for t in ok]),
            )
        )
    return "over repeats (mean ± sd)\n" + _table(head, rows)


def _plt() -> ModuleType:
    """matplotlib.pyplot on the Agg backend (imported late: plotting is optional work)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


LINE_STYLES = ("-", "--", ":", "-.")


def trace_styles(
    trials: Sequence[TrialResult], colours: Sequence[str]
) -> tuple[dict[tuple[str, float | None], str], dict[tuple[float, str], str]]:
    """A colour per (mode, γ) and a line style per (period, reaction), for the force traces:
    one look per setting (the campaign's 16 traces are 7 settings at 1 ms with the cut-off,
    and 3 settings at 1, 2 and 5 ms reacting on detection)."""
    settings = sorted({(t.mode, t.gamma) for t in trials}, key=lambda mg: (mg[0], -1.0 if mg[1] is None else mg[1]))
    colour_of = {mg: colours[i % len(colours)] for i, mg in enumerate(settings)}
    periods = sorted({(t.period_s, t.reaction) for t in trials})
    style_of = {p: LINE_STYLES[i % len(LINE_STYLES)] for i, p in enumerate(periods)}
    return colour_of, style_of


def plot_experiment(trials: Sequence[TrialResult], folder: Path) -> list[Path]:
    """Force against time per trial (detection marked), peak by mode, peak against γ,
    detection delay by period. Returns the PNG paths written."""
    plt = _plt()
    ok = [t for t in trials if math.isfinite(t.peak_force_n)]
    out: list[Path] = []
    if not ok:
        return out

    # Force traces, aligned at first contact: one colour per mode (and γ), one line style
    # per period, so that 13 traces stay tellable apart.
    fig, ax = plt.subplots(figsize=(8, 4.5))
    colour_of, style_of = trace_styles(ok, plt.rcParams["axes.prop_cycle"].by_key()["color"])
    for t in ok:
        run = load_run(t.run_dir)
        force = run.get("force") or {}
        ev = {e["kind"]: e for e in run["events"]}
        if "t_s" not in force or "contact" not in ev:
            continue
        t0 = ev["contact"]["t_s"]
        rel = force["t_s"] - t0
        sel = (rel > -0.01) & (rel < 0.15)
        label = (
            f"{t.mode}{'' if t.gamma is None else f' γ={t.gamma:g}'} T={t.period_s * 1e3:g} ms"
            f"{' (on detection)' if t.reaction == 'on-detection' else ''}"
        )
        colour = colour_of[(t.mode, t.gamma)]
        ax.plot(
            rel[sel] * 1e3,
            force["force_n"][sel],
            lw=1.2,
            color=colour,
            ls=style_of[(t.period_s, t.reaction)],
            label=label,
        )
        if "detection" in ev:
            td = ev["detection"]["t_s"] - t0
            ax.plot([td * 1e3], [np.interp(td, rel, force["force_n"])], "o", color=colour, ms=5)
    ax.set_xlabel("time after first contact (ms)")
    ax.set_ylabel("PRMS force F_s (N)")
    ax.set_title("Collision force (dots: observer detection)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    out.append(_save(fig, folder / "force_traces.png", plt))

    # Mode and γ comparisons are of passive impacts (the cut-off) when there are any; the
    # period plots of the reaction on detection when there are any.
    passive = [t for t in ok if t.reaction == "cutoff"] or ok
    reacting = [t for t in ok if t.reaction == "on-detection"] or ok
    t1 = [t for t in passive if abs(t.period_s - min(x.period_s for x in passive)) < 1e-9]
    # Peak by mode at the shortest period.
    fig, ax = plt.subplots(figsize=(7, 4))
    labels = [t.mode if t.gamma is None else f"{t.mode}\nγ={t.gamma:g}" for t in t1]
    ax.bar(range(len(t1)), [t.peak_force_n for t in t1], color="#4c72b0", label="measured")
    ax.plot(range(len(t1)), [t.model_peak_force_n for t in t1], "k_", ms=30, mew=2, label="model")
    ax.set_xticks(range(len(t1)), labels, fontsize=8)
    ax.set_ylabel("peak force (N)")
    ax.set_title("Peak force by mode")
    ax.legend()
    ax.grid(axis="y", alpha=0.3)
    out.append(_save(fig, folder / "peak_by_mode.png", plt))

    dma = sorted((t for t in t1 if t.gamma is not None), key=lambda t: t.gamma or 0.0)
    if len(dma) >= 2:
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot([t.gamma for t in dma], [t.peak_force_n for t in dma], "o-", label="DMA measured")
        ax.plot([t.gamma for t in dma], [t.model_peak_force_n for t in dma], "k--", label="DMA model")
        for t in t1:
            if t.gamma is None:
                ax.axhline(t.peak_force_n, ls=":", color="gray")
                ax.text(0.5, t.peak_force_n, t.mode, fontsize=8, va="bottom")
        ax.set_xlabel("internal speed ratio γ")
        ax.set_ylabel("peak force (N)")
        ax.set_title("Peak force against γ")
        ax.grid(alpha=0.3)
        ax.legend()
        out.append(_save(fig, folder / "peak_vs_gamma.png", plt))

    periods = sorted({t.period_s for t in reacting})
    if len(periods) >= 2:
        fig, ax = plt.subplots(figsize=(6, 4))
        modes = sorted(
            {
                (t.mode, t.gamma)
                for t in reacting
                if any(x.period_s != t.period_s and (x.mode, x.gamma) == (t.mode, t.gamma) for x in reacting)
            },
            key=str,
        )
        for mode, gamma in modes:
            pts = sorted((t.period_s, t.detection_delay_s) for t in reacting if (t.mode, t.gamma) == (mode, gamma))
            ax.plot(
                [p * 1e3 for p, _ in pts],
                [d * 1e3 for _, d in pts],
                "o-",
                label=f"{mode}{'' if gamma is None else f' γ={gamma:g}'}",
            )
        ax.set_xlabel("sampling period T (ms)")
        ax.set_ylabel("detection delay after contact (ms)")
        ax.set_title("Detection delay by sampling period")
        ax.grid(alpha=0.3)
        ax.legend()
        out.append(_save(fig, folder / "detection_delay_by_period.png", plt))
        fig, ax = plt.subplots(figsize=(6, 4))
        for mode, gamma in modes:
            pts = sorted((t.period_s, t.peak_force_n) for t in reacting if (t.mode, t.gamma) == (mode, gamma))
            ax.plot(
                [p * 1e3 for p, _ in pts],
                [f for _, f in pts],
                "o-",
                label=f"{mode}{'' if gamma is None else f' γ={gamma:g}'}",
            )
        ax.set_xlabel("sampling period T (ms)")
        ax.set_ylabel("peak force (N)")
        ax.set_title(f"Peak force by sampling period (reaction: {reacting[0].reaction})")
        ax.grid(alpha=0.3)
        ax.legend()
        out.append(_save(fig, folder / "peak_by_period.png", plt))
    return out


def _save(fig: Figure, path: Path, plt: ModuleType) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def present(result: ExperimentResult) -> None:
    """Plot an :class:`ExperimentResult` into its folder and print its table and folder."""
    plots = plot_experiment(result.trials, result.run_dir)
    result.plots = plots
    print(trials_table(result.trials))
    print(f"run folder: {result.run_dir}")
