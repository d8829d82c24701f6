"""SDA-sun: the ring drive train is locked and the sun motor alone drives the link into the
PRMS target at 0.4 m/s; torque is cut 2 mm before contact so the impact is passive.

    python scripts/sda_sun.py [config.toml]
"""

import sys
from pathlib import Path

from dmadrive import rt
from dmadrive.config import load_config
from dmadrive.experiments import run_sda
from dmadrive.experiments.report import present
from dmadrive.model import Mode

cfg = load_config(sys.argv[1] if len(sys.argv) > 1 else None)
result = rt.run(run_sda(cfg, Mode.SDA_SUN, Path("runs"), repeats=cfg.experiment.repeats))
present(result)
