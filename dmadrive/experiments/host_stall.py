"""The host-stall fault (``[sim.faults] host_stall_ms``): the trial loop sleeps once, mid-approach.

What a garbage-collector pause, a swapped-out page or a busy machine does to the host: no
COMMAND for a while, then the loop resumes on the newest cycle. In lockstep the stall runs
the bench's virtual time on (the plant moves, the controllers count their lease and
watchdog) while the host sends nothing; in real time it is a real, blocking sleep of the
host's event loop. Either way only the firmware's envelope acts during it.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass

from ..canbus import CanLink
from ..config import SimFaultsConfig
from ..control import ApproachTrajectory
from ..errors import UserError

__all__ = ["HostStall"]


@dataclass
class HostStall:
    """One stall of ``duration_s`` at ``at_s`` after the start of the approach."""

    at_s: float
    duration_s: float
    done: bool = False

    @classmethod
    def from_config(cls, faults: SimFaultsConfig, trajectory: ApproachTrajectory) -> HostStall | None:
        """The stall of a ``[sim.faults]`` section, None when it has none. ``host_stall_phase``
        is a fraction of the planned time from the start of the approach to the cut-off."""
        if faults.host_stall_ms <= 0:
            return None
        if faults.host_stall_at_s is not None and faults.host_stall_phase is not None:
            raise UserError("sim.faults.host_stall_at_s and sim.faults.host_stall_phase: give one, not both")
        if faults.host_stall_at_s is not None:
            at_s = faults.host_stall_at_s
        elif faults.host_stall_phase is not None:
            at_s = faults.host_stall_phase * trajectory.t_cutoff_s
        else:
            at_s = 0.0
        return cls(at_s, faults.host_stall_ms * 1e-3)

    def due(self, t_approach_s: float) -> bool:
        """True once: at the first cycle at or after ``at_s`` (approach time, s)."""
        if self.done or t_approach_s < self.at_s:
            return False
        self.done = True
        return True

    async def stall(self, link: CanLink) -> None:
        """Send nothing for ``duration_s`` on the link's clock."""
        if link.stepped:
            # Whoever waits on a stepped bus moves its time: the bench runs on without us.
            never: asyncio.Future[None] = asyncio.get_running_loop().create_future()
            await link.wait(never, self.duration_s)
            never.cancel()
        else:
            time.sleep(self.duration_s)  # blocking on purpose: the whole host stalls, not one task
