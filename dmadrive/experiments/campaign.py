"""The campaign of the study: every mode at 1 ms, the DMA over γ, and the sampling-rate trials.

SDA-sun, SDA-ring and DMA at γ = 0, 0.2, 0.5, 0.8, 1.0 at T = 1 ms with the cut-off before
contact (passive impacts); then the sampling-rate trials, each mode at T = 1, 2 and 5 ms with
the reaction on detection. Sixteen trials, one folder. A ``reaction`` in the config applies
to both parts (with ``cutoff`` the sampling-rate part's 1 ms rows repeat the first part's).
"""

from __future__ import annotations

from pathlib import Path

from ..config import Config
from ..model.params import Mode
from .common import ExperimentResult, Progress, repeat_specs, run_trials
from .dma import CAMPAIGN_GAMMAS
from ..config import Reaction
from .reaction import reaction_for
from .sampling_rate import DEFAULT_REACTION, DMA_GAMMA, PERIODS_S
from .trial import TrialSpec


def campaign_specs(modes_reaction: Reaction = "cutoff", sampling_reaction: Reaction = DEFAULT_REACTION,
                   ) -> list[TrialSpec]:
    t1 = PERIODS_S[0]
    r = modes_reaction
    specs = [TrialSpec(Mode.SDA_SUN, None, t1, reaction=r), TrialSpec(Mode.SDA_RING, None, t1, reaction=r)]
    specs += [TrialSpec(Mode.DMA, g, t1, reaction=r) for g in CAMPAIGN_GAMMAS]
    for period in PERIODS_S:
        specs += [TrialSpec(m, DMA_GAMMA if m is Mode.DMA else None, period, reaction=sampling_reaction)
                  for m in (Mode.SDA_SUN, Mode.SDA_RING, Mode.DMA)]
    return specs


async def run_campaign(
    cfg: Config, out_dir: Path, *, repeats: int = 1, backend_kind: str | None = None,
    progress: Progress | None = None,
) -> ExperimentResult:
    specs = repeat_specs(campaign_specs(reaction_for(cfg, "cutoff"), reaction_for(cfg, DEFAULT_REACTION)), repeats)
    return await run_trials(cfg, "campaign", specs, out_dir, backend_kind=backend_kind, progress=progress)
