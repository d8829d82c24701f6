"""When a trial's drive lets go: the reaction to the collision, and what it let through.

Two reactions (``experiment.reaction``, or a trial's own):

- ``"cutoff"`` (the SDA-sun, SDA-ring and DMA experiments): the controller zeroes the
  torques just before contact (:class:`dmadrive.control.TorqueCutoff`), so the impact is
  passive; the reaction comes *before* the contact and its delay is negative.
- ``"on-detection"`` (the sampling-rate experiment, as the study ran it): the controller
  tracks the approach through contact, pushing with up to its torque limits, and the torques
  go to zero from the cycle in which the collision observer first crosses its band; a later
  detection (a longer period) lets the drive push longer. A backstop zeroes them at the
  latest ``experiment.reaction_backstop_s`` after the planned contact, detected or not, so a
  blind observer cannot make the drive push on (the soft limits, the firmware's speed limit
  and its torque lease apply as in every trial).

Pure computation, no I/O. Times are on the trial's cycle clock (s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal, get_args

import numpy as np

from ..config import Config, Reaction

__all__ = ["REACTIONS", "ReactionLatch", "ReactionReport", "ZeroCommandWatch", "reaction_for", "reaction_report"]

REACTIONS: tuple[str, ...] = get_args(Reaction)

Cause = Literal["detection", "backstop"]


def reaction_for(cfg: Config, default: Reaction) -> Reaction:
    """The reaction a trial runs with: the config's, else the experiment kind's ``default``."""
    r = cfg.experiment.reaction
    return default if r is None else r


class ReactionLatch:
    """On-detection: True from the cycle the observer has detected (or the backstop time has
    passed) on, for good. With ``"cutoff"`` it never fires (the controller cuts by itself)."""

    def __init__(self, reaction: Reaction, backstop_after_contact_s: float) -> None:
        if reaction not in REACTIONS:
            raise ValueError(f"reaction must be one of {', '.join(REACTIONS)}, got {reaction!r}")
        self.reaction = reaction
        self.backstop_after_contact_s = float(backstop_after_contact_s)
        self.active = False
        self.cut_at_s: float | None = None
        self.cause: Cause | None = None

    def update(self, t_s: float, detected: bool, planned_contact_s: float | None) -> bool:
        """Whether this cycle's command must be zero torque."""
        if self.active or self.reaction != "on-detection":
            return self.active
        cause: Cause | None = None
        if detected:
            cause = "detection"
        elif planned_contact_s is not None and t_s >= planned_contact_s + self.backstop_after_contact_s:
            cause = "backstop"
        if cause is not None:
            self.active, self.cut_at_s, self.cause = True, t_s, cause
        return self.active


class ZeroCommandWatch:
    """Finds the zero-torque COMMAND that ended the drive: the reaction on the wire.

    Feed it every cycle call's :class:`~dmadrive.actuator.CommandRecord` (the torques as
    applied after limits, when the frame left, whether python-can accepted it). The start-up
    cycles' zeros do not count: only a zero that follows a non-zero command. Nor does a zero
    the drive pushes on after (a cycle without fresh data commands zero, in real time on a
    loaded machine now and then mid-approach): the reaction is the first zero of the last
    stretch of zeros. ``cycle`` is the SYNC counter that zero command answers, ``sent_at_s``
    when it left (link clock, s).
    """

    def __init__(self) -> None:
        self._pushed = False
        self.cycle: int | None = None
        self.sent_at_s: float | None = None

    def observe(self, command: Any) -> None:
        if command is None or not command.sent:
            return
        if command.tau_sun_nm != 0.0 or command.tau_ring_nm != 0.0:
            self._pushed = True
            self.cycle = self.sent_at_s = None  # the drive went on: that zero was no reaction
        elif self._pushed and self.sent_at_s is None and math.isfinite(command.sent_s):
            self.cycle, self.sent_at_s = int(command.cycle), float(command.sent_s)


@dataclass(frozen=True, slots=True)
class ReactionReport:
    """``delay_s``: first contact → first zero-torque COMMAND on the wire (negative for the
    cut-off, which comes before contact); ``force_at_reaction_n`` the PRMS force then and
    ``share_of_peak_at_reaction`` its share of the peak. NaN where not measured."""

    reaction: str
    cause: str | None
    delay_s: float
    force_at_reaction_n: float
    share_of_peak_at_reaction: float


def reaction_report(
    reaction: Reaction,
    cause: str | None,
    zero_command_s: float | None,
    first_contact_s: float | None,
    force_time_s: np.ndarray,
    force_n: np.ndarray,
    peak_force_n: float,
) -> ReactionReport:
    """The reaction's figures from the wire time of the first zero command and the force trace."""
    nan = math.nan
    if zero_command_s is None or first_contact_s is None or len(force_time_s) == 0:
        return ReactionReport(reaction, cause, nan, nan, nan)
    # Before contact the target carries nothing: the cut-off's share is 0 by definition.
    f = float(np.interp(zero_command_s, force_time_s, force_n)) if zero_command_s > first_contact_s else 0.0
    share = f / peak_force_n if math.isfinite(peak_force_n) and peak_force_n > 0 else nan
    return ReactionReport(reaction, cause, zero_command_s - first_contact_s, f, share)
