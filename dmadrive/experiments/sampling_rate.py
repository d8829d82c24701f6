"""Sampling-rate trials: each mode at control periods of 1, 2 and 5 ms.

As the study ran them, the reaction is the detection (``reaction = "on-detection"`` unless
the config says otherwise): the controller tracks the approach through contact and zeroes
the torques from the cycle the collision observer detects the collision, so a longer period
(a later detection) lets the drive push longer and the peak force rises with the period.
With ``reaction = "cutoff"`` the impact is passive and the peak hardly depends on the period.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ..config import Config, Reaction
from ..model.params import Mode
from .common import ExperimentResult, OnFolder, Progress, repeat_specs, run_trials
from .reaction import reaction_for
from .trial import TrialSpec

PERIODS_S = (0.001, 0.002, 0.005)
#: the DMA's γ in these trials: the study's small γ
DMA_GAMMA = 0.2


#: the sampling-rate trials' reaction when the config names none
DEFAULT_REACTION: Reaction = "on-detection"


def sampling_rate_specs(
    periods_s: Sequence[float] = PERIODS_S, dma_gamma: float = DMA_GAMMA, reaction: Reaction = DEFAULT_REACTION
) -> list[TrialSpec]:
    return [
        TrialSpec(mode, dma_gamma if mode is Mode.DMA else None, period, reaction=reaction)
        for mode in (Mode.SDA_SUN, Mode.SDA_RING, Mode.DMA)
        for period in periods_s
    ]


async def run_sampling_rate(
    cfg: Config,
    out_dir: Path,
    *,
    periods_s: Sequence[float] = PERIODS_S,
    dma_gamma: float = DMA_GAMMA,
    repeats: int = 1,
    backend_kind: str | None = None,
    progress: Progress | None = None,
    on_folder: OnFolder | None = None,
) -> ExperimentResult:
    specs = repeat_specs(sampling_rate_specs(periods_s, dma_gamma, reaction_for(cfg, DEFAULT_REACTION)), repeats)
    return await run_trials(
        cfg, "sampling-rate", specs, out_dir, backend_kind=backend_kind, progress=progress, on_folder=on_folder
    )
