"""Sampling-rate trials: each mode at control periods of 1, 2 and 5 ms.

The collision is passive, so the peak force hardly depends on the period; what does is
the collision observer's detection delay, and with it the share of the peak already
reached when a reaction could start.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ..config import Config
from ..model.params import Mode
from .common import ExperimentResult, OnFolder, Progress, repeat_specs, run_trials
from .trial import TrialSpec

PERIODS_S = (0.001, 0.002, 0.005)
#: the DMA's γ in these trials: the study's small γ
DMA_GAMMA = 0.2


def sampling_rate_specs(periods_s: Sequence[float] = PERIODS_S, dma_gamma: float = DMA_GAMMA) -> list[TrialSpec]:
    return [
        TrialSpec(mode, dma_gamma if mode is Mode.DMA else None, period)
        for mode in (Mode.SDA_SUN, Mode.SDA_RING, Mode.DMA)
        for period in periods_s
    ]


async def run_sampling_rate(
    cfg: Config, out_dir: Path, *, periods_s: Sequence[float] = PERIODS_S, dma_gamma: float = DMA_GAMMA,
    repeats: int = 1, backend_kind: str | None = None, progress: Progress | None = None,
    on_folder: OnFolder | None = None,
) -> ExperimentResult:
    specs = repeat_specs(sampling_rate_specs(periods_s, dma_gamma), repeats)
    return await run_trials(cfg, "sampling-rate", specs, out_dir, backend_kind=backend_kind, progress=progress,
                            on_folder=on_folder)
