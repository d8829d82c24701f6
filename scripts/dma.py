"""DMA: both motors drive, sharing the output speed by the internal ratio γ. Sweeps γ from
0 (all sun) to 1 (all ring): the reflected inertia is the same for every γ, so the peak
force changes only through the drive trains' friction.

    python scripts/dma.py [config.toml]
"""

import sys
from pathlib import Path

from dmadrive import rt
from dmadrive.config import load_config
from dmadrive.experiments import CAMPAIGN_GAMMAS, run_dma
from dmadrive.experiments.report import present

cfg = load_config(sys.argv[1] if len(sys.argv) > 1 else None)
result = rt.run(run_dma(cfg, CAMPAIGN_GAMMAS, Path("runs"), repeats=cfg.experiment.repeats))
present(result)
