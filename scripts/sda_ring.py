"""SDA-ring: the sun drive train is locked and the ring motor alone drives the link. The ring
path has the higher reduction, so it reflects the larger inertia and hits hardest.

    python scripts/sda_ring.py [config.toml]
"""

import sys
from pathlib import Path

from dmadrive import rt
from dmadrive.config import load_config
from dmadrive.experiments import run_sda
from dmadrive.experiments.report import present
from dmadrive.model import Mode

cfg = load_config(sys.argv[1] if len(sys.argv) > 1 else None)
result = rt.run(run_sda(cfg, Mode.SDA_RING, Path("runs"), repeats=cfg.experiment.repeats))
present(result)
