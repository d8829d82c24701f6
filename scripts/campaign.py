"""The whole campaign of the study in one folder: SDA-sun, SDA-ring and the DMA at
γ = 0, 0.2, 0.5, 0.8, 1 at 1 ms, then each mode at 2 and 5 ms.

    python scripts/campaign.py [config.toml]
"""

import sys
from pathlib import Path

from dmadrive import rt
from dmadrive.config import load_config
from dmadrive.experiments import run_campaign
from dmadrive.experiments.report import present

cfg = load_config(sys.argv[1] if len(sys.argv) > 1 else None)
result = rt.run(run_campaign(cfg, Path("runs"), repeats=cfg.experiment.repeats))
present(result)
