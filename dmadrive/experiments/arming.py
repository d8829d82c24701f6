"""Write a trial's firmware envelope to both controllers before the approach.

The speed limits and the armed cut-off (:mod:`dmadrive.envelope`) go out while the cycle
keeps streaming zero-torque COMMANDs: a parameter round trip never pauses the stream that
feeds the watchdog. The approach then starts at a cycle chosen ahead of time, so that the
cut-off could be armed relative to it before it began.
"""

from __future__ import annotations

import asyncio
import math

from ..actuator import Actuator, BusOff, CycleResult
from ..envelope import TrialEnvelope
from ..errors import DmadriveError
from ..motor import ControllerFaulted, MotorController, MotorError
from ..protocol import CYCLE_MODULUS, Arm, OutOfRange, check_range

__all__ = ["ArmingFailed", "arm_envelope", "lead_cycles"]

#: the approach starts this long after the arm is sent, s: room for the PARAM_SET and ARM
#: round trips (a reply comes within a period or two; a retry after a lost frame takes longer)
LEAD_S = 0.05
#: an ARM's reference may be at most 127 cycles old at the controller; stay well inside that
MAX_LEAD_CYCLES = 100
#: a stepped (lockstep) link's first attempt: its clock waits for the host, so each reply
#: comes the cycle after its request (two round trips here) and no wall-clock delay needs room
STEPPED_LEAD_CYCLES = 10


class ArmingFailed(DmadriveError):
    """The envelope could not be written and confirmed: the trial must not start."""


def lead_cycles(period_s: float) -> int:
    """Cycles between the arm's reference cycle and the approach's cycle 0 (on a stepped
    link the first attempt leads by :data:`STEPPED_LEAD_CYCLES` instead)."""
    return min(MAX_LEAD_CYCLES, max(10, math.ceil(LEAD_S / period_s)))


async def _arm_one(motor: MotorController, env: TrialEnvelope, reference: int, cutoff_after: int) -> None:
    await motor.set_trial_speed_limit(env.speed_limit_rad_s(motor.role))
    await motor.arm_cutoff(reference, cutoff_after)


async def _zero_cycle(act: Actuator, res: CycleResult) -> tuple[CycleResult, int]:
    """One zero-torque cycle; the next result and how many SYNCs it moved on."""
    new = await act.cycle(0.0, 0.0)
    for ev in new.events:
        if isinstance(ev, (ControllerFaulted, BusOff)):
            raise ArmingFailed(f"while arming the envelope: {type(ev).__name__}: {ev}")
    # counted cycle by cycle: a slow confirmation may take longer than the counter's wrap
    return new, (new.cycle - res.cycle) % CYCLE_MODULUS


async def arm_envelope(act: Actuator, env: TrialEnvelope, res: CycleResult, *, attempts: int = 3) -> CycleResult:
    """Write both speed limits, arm both cut-offs and return the result of the cycle at which
    the approach starts (cycle 0 of ``env.cutoff_after_cycles``), streaming zero torque
    meanwhile. ``res`` is the latest cycle. Raises :class:`ArmingFailed` naming the cause
    (a refused or unconfirmed arm, a fault or bus-off meanwhile)."""
    full = lead_cycles(act.period_s)
    try:
        check_range(Arm(act.sun.node_id, 0, full + env.cutoff_after_cycles))
    except OutOfRange as exc:
        raise ArmingFailed(f"the approach is too long to arm its cut-off: {exc}") from None
    # On a stepped link a first, short attempt needs only the round trips; if it is late (a
    # reply lost to an injected fault, whose wait is a timeout) the ``attempts`` with the
    # full lead follow, as on any link.
    leads = ([min(full, STEPPED_LEAD_CYCLES)] if act.link.stepped else []) + [full] * attempts
    for lead in leads:
        cutoff_after = lead + env.cutoff_after_cycles
        reference, elapsed = res.cycle, 0
        setup = asyncio.gather(*(_arm_one(m, env, reference, cutoff_after) for m in (act.sun, act.ring)))
        try:
            while not setup.done():
                res, n = await _zero_cycle(act, res)
                elapsed += n
            setup.result()
        except MotorError as exc:
            raise ArmingFailed(f"arming the envelope failed: {exc}") from None
        finally:
            if not setup.done():
                setup.cancel()
            await asyncio.gather(setup, return_exceptions=True)
        # Cycle on (zeros) up to the planned start. Confirmed too late (past it)? Arm again:
        # started late, the armed cut-off would fall early on the trajectory.
        while elapsed < lead:
            res, n = await _zero_cycle(act, res)
            elapsed += n
        if elapsed == lead:
            return res
    raise ArmingFailed(f"the envelope was not confirmed within {full} cycles in {attempts} attempts of the full lead")
