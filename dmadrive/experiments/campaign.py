"""The campaign of the study: every mode at 1 ms, the DMA over γ, and the sampling-rate trials.

SDA-sun, SDA-ring and DMA at γ = 0, 0.2, 0.5, 0.8, 1.0 at T = 1 ms; then each mode at
T = 2 and 5 ms (the 1 ms trials serve both parts). Thirteen trials, one folder.
"""

from __future__ import annotations

from pathlib import Path

from ..config import Config
from ..model.params import Mode
from .common import ExperimentResult, OnFolder, Progress, repeat_specs, run_trials
from .dma import CAMPAIGN_GAMMAS
from .sampling_rate import DMA_GAMMA, PERIODS_S
from .trial import TrialSpec


def campaign_specs() -> list[TrialSpec]:
    t1 = PERIODS_S[0]
    specs = [TrialSpec(Mode.SDA_SUN, None, t1), TrialSpec(Mode.SDA_RING, None, t1)]
    specs += [TrialSpec(Mode.DMA, g, t1) for g in CAMPAIGN_GAMMAS]
    for period in PERIODS_S[1:]:
        specs += [TrialSpec(Mode.SDA_SUN, None, period), TrialSpec(Mode.SDA_RING, None, period),
                  TrialSpec(Mode.DMA, DMA_GAMMA, period)]
    return specs


async def run_campaign(
    cfg: Config, out_dir: Path, *, repeats: int = 1, backend_kind: str | None = None,
    progress: Progress | None = None, on_folder: OnFolder | None = None,
) -> ExperimentResult:
    specs = repeat_specs(campaign_specs(), repeats)
    return await run_trials(cfg, "campaign", specs, out_dir, backend_kind=backend_kind, progress=progress,
                            on_folder=on_folder)
