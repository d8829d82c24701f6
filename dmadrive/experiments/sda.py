"""SDA experiments: one motor drives, the other drive train is locked.

SDA-sun: the ring is locked, the sun drives (γ = 0). SDA-ring: the sun is locked, the ring
drives (γ = 1). The link approaches the target at the impact speed; the torque is cut just
before contact, so the collision is passive and its peak force is set by the effective
mass the locked configuration reflects at the tip.
"""

from __future__ import annotations

from pathlib import Path

from ..config import Config
from ..model.params import Mode
from .common import ExperimentResult, OnFolder, Progress, repeat_specs, run_trials
from .reaction import reaction_for
from .trial import TrialSpec


async def run_sda(
    cfg: Config,
    mode: Mode,
    out_dir: Path,
    *,
    repeats: int = 1,
    backend_kind: str | None = None,
    progress: Progress | None = None,
    on_folder: OnFolder | None = None,
) -> ExperimentResult:
    mode = Mode(mode)
    if mode is Mode.DMA:
        raise ValueError("run_sda takes sda-sun or sda-ring; use run_dma for the DMA")
    specs = repeat_specs(
        [TrialSpec(mode, None, cfg.experiment.period_s, reaction=reaction_for(cfg, "cutoff"))], repeats
    )
    return await run_trials(
        cfg, mode.value, specs, out_dir, backend_kind=backend_kind, progress=progress, on_folder=on_folder
    )
