"""The firmware's safety envelope of one trial, computed from the planned approach (pure, no I/O).

The controllers enforce it by themselves (firmware_proto/PROTOCOL.md, "Envelope"), so that a
late or stalled host can make a trial fail but never make it hit harder:

- the watchdog, configured on the host in milliseconds and written in cycles
  (:func:`watchdog_cycles_for`);
- the per-trial speed limit of each motor, about 1.2 × its planned peak speed
  (:func:`plan_envelope`);
- the armed cut-off: the SYNC, counted from the first cycle of the approach, from which the
  controllers apply zero torque whatever the COMMANDs say.

Conventions: motor speeds in rad/s at the motor shafts (magnitudes: the limit applies to
|θ̇|); cycles are SYNC periods of the trial's sampling period T; cycle 0 of the approach is
the cycle at which :class:`~dmadrive.control.Controller` is first updated (trajectory time 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .control import ApproachTrajectory, TorqueAllocator
from .errors import UserError
from .protocol import Param, param_range

__all__ = [
    "DEFAULT_SPEED_RATIO",
    "SPEED_FLOOR_SHARE",
    "TrialEnvelope",
    "cutoff_after_cycles",
    "plan_envelope",
    "watchdog_cycles_for",
]

#: Speed limit = this × the planned peak motor speed (the issue: "about 1.2×").
DEFAULT_SPEED_RATIO = 1.2
#: A motor planned to turn slowly or not at all (γ near 0 or 1, the locked train of an SDA
#: mode) still gets a limit, the speed it would have carrying this share of the planned
#: output speed alone: enough for encoder noise and the internal mode's regulation, small
#: enough that a runaway motor adds at most this share to the tip speed.
SPEED_FLOOR_SHARE = 0.1
# Guard against float noise in the ms → cycles conversion (20 ms / 1 ms must be 20, not 21).
_EPS = 1e-9


def watchdog_cycles_for(watchdog_ms: float, period_s: float, hold_cycles: int) -> int:
    """WATCHDOG_CYCLES for a watchdog of ``watchdog_ms`` at the period ``period_s``:
    ceil(watchdog_ms / T_ms), at least ``hold_cycles`` + 1 (the lease must end first) and
    at least the wire minimum. Raises :class:`UserError` if the wire cannot carry it."""
    if not (math.isfinite(watchdog_ms) and watchdog_ms > 0):
        raise UserError(f"controller.watchdog_ms: must be > 0, got {watchdog_ms!r}")
    if not (math.isfinite(period_s) and period_s > 0):
        raise UserError(f"period_s: must be > 0, got {period_s!r}")
    lo, hi, _ = param_range(Param.WATCHDOG_CYCLES)
    cycles = max(math.ceil(watchdog_ms / (period_s * 1e3) - _EPS), hold_cycles + 1, int(lo))
    if cycles > hi:
        raise UserError(
            f"controller.watchdog_ms: {watchdog_ms:g} ms is {cycles} cycles at {period_s * 1e3:g} ms, "
            f"above the controller's {hi:g}"
        )
    return cycles


def cutoff_after_cycles(trajectory: ApproachTrajectory, period_s: float, cutoff_at_s: float | None = None) -> int:
    """The armed cut-off, in SYNCs after cycle 0 of the approach: floor(t_cutoff / T), at least 1.

    ``cutoff_at_s`` (s after the start of the motion) replaces the planned cut-off instant for a
    trial that tracks through contact (reaction on detection): its torque must outlive the
    contact, so the firmware's cut-off is its backstop, after the planned contact.

    A torque commanded at SYNC k is held over [kT, (k+1)T]. The cut-off SYNC is the first
    whose torque would reach past the planned cut-off instant t_cutoff (the link at the
    cut-off distance on the planned trajectory), so the torque of the cycle before it ends
    at that instant at the latest, as the host's own :class:`~dmadrive.control.TorqueCutoff`
    cuts (there by the measured distance)."""
    t_cut = trajectory.t_cutoff_s if cutoff_at_s is None else cutoff_at_s
    if not (math.isfinite(t_cut) and t_cut > 0):
        raise ValueError(f"cutoff_at_s: must be a finite time > 0 s, got {t_cut!r}")
    return max(1, math.floor(t_cut / period_s + _EPS))


@dataclass(frozen=True, slots=True)
class TrialEnvelope:
    """What the host writes to both controllers before the approach.

    ``speed_limit_*_rad_s``: TRIAL_SPEED_LIMIT_RAD_S per motor; ``planned_peak_*_rad_s`` the
    planned peak |speed| it was derived from; ``cutoff_after_cycles``: SYNCs after cycle 0
    of the approach at which the torque goes to zero (:func:`cutoff_after_cycles`).
    """

    speed_limit_sun_rad_s: float
    speed_limit_ring_rad_s: float
    planned_peak_sun_rad_s: float
    planned_peak_ring_rad_s: float
    cutoff_after_cycles: int

    def speed_limit_rad_s(self, role: str) -> float:
        return self.speed_limit_sun_rad_s if role == "sun" else self.speed_limit_ring_rad_s


def plan_envelope(
    trajectory: ApproachTrajectory,
    allocator: TorqueAllocator,
    period_s: float,
    *,
    speed_ratio: float = DEFAULT_SPEED_RATIO,
    cutoff_at_s: float | None = None,
) -> TrialEnvelope:
    """The envelope of the approach ``trajectory`` at the allocator's γ and mode.

    The planned link speed rises monotonically to V and stays there (ApproachTrajectory), so
    each motor's planned peak is its speed at V (MODEL.md eq. 6). Its limit is
    ``speed_ratio`` × that peak, at least :data:`SPEED_FLOOR_SHARE` of the speed it would
    need to carry V alone, within the wire's range of TRIAL_SPEED_LIMIT_RAD_S. ``cutoff_at_s``:
    see :func:`cutoff_after_cycles`.
    """
    if not (math.isfinite(speed_ratio) and speed_ratio > 1.0):
        raise UserError(f"controller.speed_envelope_ratio: must be > 1, got {speed_ratio!r}")
    v = trajectory.link_speed_rad_s
    peak_sun, peak_ring = (abs(w) for w in allocator.motor_speeds_rad_s(v))
    lo, hi, _ = param_range(Param.TRIAL_SPEED_LIMIT_RAD_S)

    def limit(peak: float, r: float) -> float:
        floor = SPEED_FLOOR_SHARE * v / r
        # one decimal: the wire's resolution, rounded up so the limit is never below the rule
        return min(hi, max(lo, math.ceil(max(speed_ratio * peak, floor) * 10.0) / 10.0))

    return TrialEnvelope(
        speed_limit_sun_rad_s=limit(peak_sun, allocator.r_s),
        speed_limit_ring_rad_s=limit(peak_ring, allocator.r_r),
        planned_peak_sun_rad_s=peak_sun,
        planned_peak_ring_rad_s=peak_ring,
        cutoff_after_cycles=cutoff_after_cycles(trajectory, period_s, cutoff_at_s),
    )
