"""Does a stalled host make a trial hit harder? One trial with a host stall, judged by the plant.

:func:`run_stall_trial` runs a normal trial (``run_trial``, the real driver and trial loop)
on the lockstep bench with ``[sim.faults] host_stall_ms`` at a chosen instant of the
approach, and takes its figures from the simulated plant's truth rather than from the
host, which stops looking when it aborts: the PRMS force at every 2 kHz sample of the
whole trial and of a coast of ``coast_s`` after it (the link keeps moving after an abort,
as on the bench), and the tip speed at the exact instant of first touch.

The criteria of issue 10: contact speed at most 1.10 × the planned speed, peak force at most
1.15 × the passive model's peak at the planned speed. ``envelope=False`` runs the same trial
against the firmware without its envelope (protocol-1 behaviour), to show what it prevents.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config import Config
from ..control import Controller, mode_gamma
from ..model.params import Mode
from .analysis import model_peak_force_n
from .trial import TrialSpec, run_trial
from .truth_backend import TruthBackend

__all__ = ["CONTACT_SPEED_RATIO", "PEAK_FORCE_RATIO", "StallOutcome", "run_stall_trial"]

#: issue 10: a stall may not raise the contact speed more than 10 % above the planned speed ...
CONTACT_SPEED_RATIO = 1.10
#: ... nor the peak force more than 15 % above the passive model's at the planned speed
PEAK_FORCE_RATIO = 1.15


@dataclass(frozen=True)
class StallOutcome:
    """One stalled trial, judged by the plant (SI units; NaN contact speed: never touched)."""

    mode: str
    gamma: float
    period_s: float
    stall_ms: float
    stall_at_s: float
    envelope: bool
    status: str
    reason: str | None
    planned_speed_m_s: float
    contact_speed_m_s: float
    peak_force_n: float
    model_peak_force_n: float
    #: counted by the simulated sun controller: SYNCs without a valid COMMAND, leases it ended
    cycles_without_command: int = 0
    lease_expiries: int = 0

    @property
    def speed_ratio(self) -> float:
        return self.contact_speed_m_s / self.planned_speed_m_s

    @property
    def force_ratio(self) -> float:
        return self.peak_force_n / self.model_peak_force_n

    @property
    def safe(self) -> bool:
        """Within both limits of issue 10 (a link that never touched is safe)."""
        speed_ok = not math.isfinite(self.contact_speed_m_s) or self.speed_ratio <= CONTACT_SPEED_RATIO
        return speed_ok and self.force_ratio <= PEAK_FORCE_RATIO

    def as_dict(self) -> dict[str, Any]:
        return {**self.__dict__, "speed_ratio": self.speed_ratio, "force_ratio": self.force_ratio, "safe": self.safe}


async def run_stall_trial(
    cfg: Config,
    mode: Mode,
    gamma: float | None,
    period_s: float,
    stall_ms: float,
    stall_at_s: float,
    out_dir: Path,
    *,
    envelope: bool = True,
    coast_s: float = 1.0,
) -> StallOutcome:
    """One lockstep trial with a host stall of ``stall_ms`` at ``stall_at_s`` after the start
    of the approach, and ``coast_s`` of plant after it ended (see the module docstring)."""
    cfg = cfg.model_copy(deep=True)
    cfg.sim.clock = "lockstep"
    cfg.sim.faults.host_stall_ms = stall_ms
    cfg.sim.faults.host_stall_at_s = stall_at_s
    backends: list[TruthBackend] = []

    def factory(c: Config, m: Mode) -> TruthBackend:
        backends.append(TruthBackend(c, m, envelope=envelope))
        return backends[-1]

    result = await run_trial(cfg, TrialSpec(mode, gamma, period_s), out_dir, backend_factory=factory)
    backend = backends[-1]
    backend.coast(coast_s)
    g = mode_gamma(cfg, mode, gamma)
    planned = Controller(cfg, mode, gamma, period_s).trajectory.speed_m_s
    contact = backend.bench.plant.contact_speed_m_s
    return StallOutcome(
        mode=Mode(mode).value,
        gamma=g,
        period_s=period_s,
        stall_ms=stall_ms,
        stall_at_s=stall_at_s,
        envelope=envelope,
        status=result.status,
        reason=result.reason,
        planned_speed_m_s=planned,
        contact_speed_m_s=math.nan if contact is None else contact,
        peak_force_n=backend.peak_force_n,
        model_peak_force_n=model_peak_force_n(cfg, mode, g, planned)[0],
        cycles_without_command=backend.bench.sun.stats.cycles_without_command,
        lease_expiries=backend.bench.sun.stats.lease_expiries + backend.bench.ring.stats.lease_expiries,
    )
