"""The experiments of the study, one module per kind; each returns an :class:`ExperimentResult`.

- :func:`run_sda` — SDA-sun (ring locked) or SDA-ring (sun locked)
- :func:`run_dma` — the DMA at one or more internal speed ratios γ
- :func:`run_sampling_rate` — each mode at T = 1, 2, 5 ms
- :func:`run_campaign` — all of the above in one folder
- :func:`run_trial` — one trial, the building block
"""

from .campaign import campaign_specs, run_campaign
from .common import ExperimentResult, run_trials
from .dma import CAMPAIGN_GAMMAS, run_dma
from .sampling_rate import PERIODS_S, run_sampling_rate, sampling_rate_specs
from .sda import run_sda
from .trial import TrialAborted, TrialResult, TrialSpec, run_trial

__all__ = [
    "CAMPAIGN_GAMMAS",
    "PERIODS_S",
    "ExperimentResult",
    "TrialAborted",
    "TrialResult",
    "TrialSpec",
    "campaign_specs",
    "run_campaign",
    "run_dma",
    "run_sampling_rate",
    "run_sda",
    "run_trial",
    "run_trials",
    "sampling_rate_specs",
]
