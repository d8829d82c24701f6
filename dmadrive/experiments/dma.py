"""DMA experiments: both motors drive, with the internal speed ratio γ = R_R θ̇_R / θ̇_L.

Without friction every γ reflects the same inertia at the tip; γ changes the peak force
only through the drive trains' friction. Toward γ = 1 the sun starts at rest and its
Coulomb friction holds it, so the actuator behaves more like SDA-ring.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ..config import Config
from ..model.params import Mode
from .common import ExperimentResult, OnFolder, Progress, repeat_specs, run_trials
from .reaction import reaction_for
from .trial import TrialSpec

CAMPAIGN_GAMMAS = (0.0, 0.2, 0.5, 0.8, 1.0)


async def run_dma(
    cfg: Config,
    gammas: Sequence[float | None],
    out_dir: Path,
    *,
    repeats: int = 1,
    backend_kind: str | None = None,
    progress: Progress | None = None,
    on_folder: OnFolder | None = None,
) -> ExperimentResult:
    reaction = reaction_for(cfg, "cutoff")
    specs = repeat_specs([TrialSpec(Mode.DMA, g, cfg.experiment.period_s, reaction=reaction) for g in gammas], repeats)
    return await run_trials(
        cfg, "dma", specs, out_dir, backend_kind=backend_kind, progress=progress, on_folder=on_folder
    )
