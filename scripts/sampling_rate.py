"""Sampling-rate trials: SDA-sun, SDA-ring and the DMA (γ = 0.2) at control periods of 1, 2
and 5 ms. The impact is passive, so what the period changes is how late the collision
observer sees it, and how much of the peak has built up by then.

    python scripts/sampling_rate.py [config.toml]
"""

import sys
from pathlib import Path

from dmadrive import rt
from dmadrive.config import load_config
from dmadrive.experiments import run_sampling_rate
from dmadrive.experiments.report import present

cfg = load_config(sys.argv[1] if len(sys.argv) > 1 else None)
result = rt.run(run_sampling_rate(cfg, Path("runs"), repeats=cfg.experiment.repeats))
present(result)
