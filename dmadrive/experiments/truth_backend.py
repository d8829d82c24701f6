"""The lockstep simulated backend that also keeps what the plant really did: the largest true
PRMS force of the trial, and the plant run on after it (a link still moving hits anyway).

For the checks that judge a trial by the plant rather than by what the host measured (the
stall check, the fault matrix): the host side of the trial is the ordinary one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from ..backend import SimBackend
from ..config import Config
from ..model.params import Mode

__all__ = ["TruthBackend"]


class TruthBackend(SimBackend):
    """:class:`SimBackend` (lockstep), recording the plant's true PRMS force at every sample
    into :attr:`peak_force_n` (N), at :attr:`peak_t_s` (plant time, s). ``envelope=False``
    builds the simulated controllers without their envelope (protocol-1 behaviour: no lease,
    no speed envelope), to show what it prevents."""

    def __init__(self, cfg: Config, mode: Mode | str, *, envelope: bool = True) -> None:
        super().__init__(cfg, mode)
        self.envelope = envelope
        self.peak_force_n = 0.0
        self.peak_t_s = math.nan

    async def open(self) -> None:
        await super().open()
        bench = self.bench
        if not self.envelope:
            for c in (bench.sun, bench.ring):
                c.params.envelope = False
        plant = bench.plant
        step = plant.step

        def recording_step(dt_s: float, times: Sequence[float] = ()) -> list[float]:
            forces = step(dt_s, times)
            if len(forces):
                top = max(forces)
                if top > self.peak_force_n:
                    self.peak_force_n, self.peak_t_s = top, times[forces.index(top)]
            return forces

        plant.step = recording_step

    def coast(self, duration_s: float) -> None:
        """The plant on after the trial for ``duration_s`` with the currents the controllers
        left (zero once disabled or faulted), sampling the force at the PRMS rate."""
        plant = self.bench.plant
        rate = self.cfg.sim.prms_rate_hz
        dt = self.cfg.experiment.period_s
        for _ in range(round(duration_s / dt)):
            t0 = plant.t_s
            k0, k1 = math.floor(t0 * rate + 1e-9) + 1, math.floor((t0 + dt) * rate + 1e-9)
            plant.step(dt, [k / rate for k in range(k0, k1 + 1)])
