"""The simulated bench's plant: the DMA on its link against the PRMS, behind two motor axes.

The physics is :class:`dmadrive.model.dynamics.DmaDynamics` (so the bench and the model
cannot drift apart); this module adds what sits between that physics and the controllers:

- a current loop per motor: the actual current follows the setpoint with a first-order lag
  of time constant ``sim.current_loop_tau_s`` (integrated exactly, inside the dynamics), and
  the motor torque is k_t · current;
- the measured current: the actual current plus seeded Gaussian noise of standard deviation
  ``sim.current_noise_a``, drawn once per plant step (so a measurement is repeatable within a
  period and the trace is bit-identical for a given ``sim.seed``);
- the measured position: the motor angle quantised to ``sim.encoder_counts_per_rev`` counts
  per revolution (nearest count; 0 = ideal). The measured velocity is the true shaft speed on
  the ideal bench; on the non-ideal one it is the drive's estimate, the difference of two
  quantised readings ``sim.velocity_window_s`` apart (1 ms by default, as drives of this
  class measure speed over about a millisecond; assumption), so it carries the encoder's
  quantisation (± q / w: ± 0.38 rad/s for 14 bit over 1 ms) and lags the true speed by w/2;
- gravity on the link when the bench is tilted (``bench.tilt_deg``): the link rotates in a
  plane tilted from horizontal, and the plane's downhill direction is the tip's direction of
  motion at the contact angle, so τ_g(θ_L) = (m_link l_com + M_pl l) g sin(tilt) cos(θ_L − θ_c),
  positive toward the target (at 90° the collision is in line with gravity);
- the locked drive train of the SDA modes (``locked="ring"`` for SDA-sun, ``"sun"`` for
  SDA-ring), the target at ``bench.contact_angle_rad`` and the start at rest at
  ``bench.start_angle_rad``.

The plant is not the host's model (``[sim] ideal = false``, the default): it integrates the
true parameters of :func:`sim_backend.truth.draw_truth` (inertias, Coulomb and viscous
friction, torque constants off their nominal values within the ``[sim]`` tolerances), adds
each rotor's cogging torque τ_cog(θ) on its shaft and a per-drive current-sensor offset to
the measured current. Cogging (about 1.3 kHz on the sun at 0.4 m/s) enters each integration
chunk (a period, or its two parts around the drive's velocity window) as its mean along the
chunk's sweep at the speed the chunk starts with, so each chunk gets the angular impulse the
ripple gives it (to first order in the speed change over the chunk); the ripple inside a
chunk is not resolved, and nothing on the host side samples faster than that. The firmware
converts torque to current with the nominal k_t it was given; the motor makes k_t,true · i.
``ideal = true`` is the exact bench: nominal values, no cogging, no offset.

Motor angles are absolute, θ_L = R_S θ_S + R_R θ_R. At the start the link angle is split
between the motors as if it had been reached at the trial's γ (``experiment.gamma``, γ_opt
when unset; all on the driving motor in the SDA modes). Units: rad, rad/s, A, N·m, N, s.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np

from dmadrive.config import Config
from dmadrive.model import STANDARD_GRAVITY_M_S2, gamma_opt
from dmadrive.model.dynamics import DmaDynamics, DmaState

from .truth import BenchTruth, draw_truth

_NOISE_BLOCK = 4096

#: round() of a float: the same int (half to even), called as the method round() looks up
#: on the float's type, without the per-call special-method lookup and bound method (about
#: half the cost). Only for arguments that are floats (a true division's result).
_round = float.__round__


def _from_dynamics(name: str, doc: str) -> property:
    """A read-only attribute of the plant that is the physics core's own."""
    return property(lambda self: getattr(self._dyn, name), doc=doc)


class PlantAxis:
    """One motor as its controller sees it (the MotorAxis protocol of sim_backend.controller)."""

    def __init__(self, plant: DmaPlant, index: int) -> None:
        self._plant = plant
        self._i = index
        # The controller calls these every SYNC and COMMAND: bound to the plant's own methods
        # (a partial is C), instead of one more Python frame each time. Same calls, same docs.
        self.measure = functools.partial(plant._measure, index)  # type: ignore[method-assign]
        self.command_current = functools.partial(plant._command, index)  # type: ignore[method-assign]

    def measure(self) -> tuple[float, float, float]:
        """(position_rad, velocity_rad_s, current_a) at the motor shaft: encoder-quantised
        angle, true speed, actual current plus this period's noise."""
        return self._plant._measure(self._i)

    def command_current(self, current_a: float) -> None:
        """Current setpoint (A); the current loop follows it from now on."""
        self._plant._command(self._i, current_a)


class DmaPlant:
    """The bench plant for one configuration; ``locked`` selects an SDA mode's locked train."""

    def __init__(self, cfg: Config, *, locked: Literal[None, "sun", "ring"] = None) -> None:
        if locked not in (None, "sun", "ring"):
            raise ValueError(f"locked must be None, 'sun' or 'ring', got {locked!r}")
        self.cfg = cfg
        self.locked = locked
        act, link, target, bench, sim = (
            cfg.actuator.params(),
            cfg.bench.link(),
            cfg.target.params(),
            cfg.bench,
            cfg.sim,
        )
        #: the bench as it really is; the host never sees this (it keeps cfg's nominal values)
        self.true_params: BenchTruth = draw_truth(cfg)
        truth = self.true_params
        self._kt = (truth.sun.torque_constant_nm_per_a, truth.ring.torque_constant_nm_per_a)
        self._offset_a = (truth.sun.current_offset_a, truth.ring.current_offset_a)
        self._window_s = 0.0 if truth.ideal else sim.velocity_window_s
        # quantised angles at the start of the velocity window, and its length (s)
        self._window_start: tuple[float, float] | None = None
        self._window_len_s = 0.0
        self._r = (act.sun.r, act.ring.r)
        self._q = 2.0 * math.pi / sim.encoder_counts_per_rev if sim.encoder_counts_per_rev > 0 else 0.0
        self._noise_a = sim.current_noise_a
        self._rng = np.random.default_rng(sim.seed)
        self._noise: list[float] = []
        self._ni = 0
        self._cmd_a = [0.0, 0.0]

        gravity = None
        if bench.tilt_deg != 0.0:
            moment = bench.link_mass_kg * bench.link_com_m + link.payload_kg * link.length_m
            amplitude = moment * STANDARD_GRAVITY_M_S2 * math.sin(math.radians(bench.tilt_deg))
            theta_c = bench.contact_angle_rad

            def gravity(theta_l: float) -> float:
                return amplitude * math.cos(theta_l - theta_c)

        if locked == "ring":
            gamma = 0.0
        elif locked == "sun":
            gamma = 1.0
        else:
            gamma = cfg.experiment.gamma if cfg.experiment.gamma is not None else gamma_opt(act)
        start = bench.start_angle_rad
        substep_s = cfg.experiment.period_s / sim.substeps
        self._substeps = sim.substeps
        self._cogs = truth.cogs
        self._mean_cog_s, self._mean_cog_r = truth.sun.mean_cogging_fn(), truth.ring.mean_cogging_fn()
        self._dyn = DmaDynamics(
            truth.actuator(act),
            link,
            target,
            locked=locked,
            contact_angle_rad=bench.contact_angle_rad,
            gravity_torque_fn=gravity,
            torque_lag_s=sim.current_loop_tau_s,
            shaft_torque_inputs=truth.cogs,
            substep_s=substep_s,
            initial_state=DmaState(
                sun_angle_rad=(1.0 - gamma) * start / act.sun.r,
                ring_angle_rad=gamma * start / act.ring.r,
            ),
        )
        self._dyn.warm_up(self._substeps)
        self.sun_axis = PlantAxis(self, 0)
        self.ring_axis = PlantAxis(self, 1)
        self._draw_noise()

    # ------------------------------------------------------------------ stepping
    def step(self, dt_s: float, force_sample_times_s: Sequence[float] = ()) -> list[float]:
        """Advance by ``dt_s`` with the current setpoints held; return F_s (N) at each absolute
        time of ``force_sample_times_s`` inside (t, t + dt]."""
        kt, cmd = self._kt, self._cmd_a
        tau_s, tau_r = kt[0] * cmd[0], kt[1] * cmd[1]
        if self._window_s <= 0.0:
            out = self._advance(dt_s, tau_s, tau_r, force_sample_times_s)
        else:
            # Stop where the drive's velocity window starts and note the encoder there. With
            # the window as long as the period (the default) the part before it is empty, or
            # the rounding of the tick's time (about one step in two in lockstep).
            w = self._window_s if not dt_s < self._window_s else dt_s  # min(window, dt), as min picks
            out = []
            rest = force_sample_times_s
            if w < dt_s:
                dyn = self._dyn
                split = dyn.t_s + (dt_s - w)
                if force_sample_times_s and force_sample_times_s[0] <= split:
                    first = [s for s in force_sample_times_s if s <= split]
                else:
                    # none at or before the split (the tick's rounding, every period): the instants
                    # ascend (step() raises if not), so the first one says it without the scan
                    first = []
                if not first and dyn.only_moves_clock(dt_s - w):
                    dyn.advance_clock(dt_s - w)  # what step() would do, without its set-up
                else:
                    out = self._advance(dt_s - w, tau_s, tau_r, first)
                    rest = force_sample_times_s[len(first) :]
            shaft = self._dyn.shaft_state()
            q = self._q
            if q > 0.0:  # the encoder reads the nearest count
                self._window_start = (_round(shaft[0] / q) * q, _round(shaft[1] / q) * q)
            else:
                self._window_start = (shaft[0], shaft[1])
            self._window_len_s = w
            last = self._advance(w, tau_s, tau_r, rest, shaft)
            out = out + last if out else last
        i = self._ni
        if i + 2 <= len(self._noise):  # _draw_noise without its call, until the block is used up
            self._noise_now = (self._noise[i], self._noise[i + 1])
            self._ni = i + 2
        else:
            self._draw_noise()
        return out

    def _advance(
        self,
        dt_s: float,
        tau_s: float,
        tau_r: float,
        samples: Sequence[float],
        shaft: tuple[float, float, float, float] | None = None,
    ) -> list[float]:
        """One integration chunk with the motor torques held and cogging as its mean over the
        chunk's predicted sweep. ``shaft``: the dynamics' shaft_state() now, if already read."""
        dyn = self._dyn
        if not self._cogs or dyn.only_moves_clock(dt_s):
            # (a chunk that only moves the clock integrates nothing: the cogging is not needed)
            return dyn.step(dt_s, tau_s, tau_r, sample_times_s=samples)
        a0, b0, w0, v0 = shaft if shaft is not None else dyn.shaft_state()
        cog = (self._mean_cog_s(a0, a0 + w0 * dt_s), self._mean_cog_r(b0, b0 + v0 * dt_s))
        return dyn.step(dt_s, tau_s, tau_r, sample_times_s=samples, shaft_torques_nm=cog)

    def _draw_noise(self) -> None:
        if self._ni + 2 > len(self._noise):
            # a block as Python floats (the same values): two are read every period
            self._noise = (self._rng.standard_normal(2 * _NOISE_BLOCK) * self._noise_a).tolist()
            self._ni = 0
        i = self._ni
        self._noise_now = (self._noise[i], self._noise[i + 1])
        self._ni = i + 2

    def _command(self, i: int, current_a: float) -> None:
        if not math.isfinite(current_a):
            raise ValueError(f"current setpoint must be finite, got {current_a}")
        self._cmd_a[i] = float(current_a)

    def _measure(self, i: int) -> tuple[float, float, float]:
        angle, speed, torque = self._dyn.motor_state(i)
        q = self._q
        if q > 0.0:
            angle = _round(angle / q) * q  # the encoder reads the nearest count
        if self._window_s > 0.0:
            # The drive's estimate; at rest before the first period.
            start = self._window_start
            speed = 0.0 if start is None else (angle - start[i]) / self._window_len_s
        return angle, speed, torque / self._kt[i] + self._offset_a[i] + self._noise_now[i]

    # ------------------------------------------------------------------ observables
    @property
    def t_s(self) -> float:
        return self._dyn.t_s

    @property
    def dynamics(self) -> DmaDynamics:
        """The physics core (read it; stepping it directly bypasses the current loop)."""
        return self._dyn

    link_angle_rad = _from_dynamics("link_angle_rad", "θ_L = R_S θ_S + R_R θ_R, rad")
    link_speed_rad_s = _from_dynamics("link_speed_rad_s", "θ̇_L, rad/s")
    tip_speed_m_s = _from_dynamics("tip_speed_m_s", "l θ̇_L, m/s (positive toward the target)")
    in_contact = _from_dynamics("in_contact", "whether the tip presses on the target")
    contact_force_n = _from_dynamics("contact_force_n", "F_env, the force between tip and target, N")
    prms_force_n = _from_dynamics("prms_force_n", "F_s = k_h x_h, the force the PRMS spring measures, N")
    first_contact_t_s = _from_dynamics(
        "first_contact_t_s", "the exact instant of the first touch (plant time, s), None before"
    )

    @property
    def contact_speed_m_s(self) -> float | None:
        """Tip speed at the exact instant of first touch (m/s), None before it."""
        speeds = self._contact_speeds()
        return None if speeds is None else speeds[0] * self.cfg.bench.link_length_m

    @property
    def contact_gamma(self) -> float | None:
        """γ at the instant of first touch (NaN if the link was at rest), None before it."""
        speeds = self._contact_speeds()
        if speeds is None:
            return None
        return speeds[1] / speeds[0] if speeds[0] != 0.0 else math.nan

    def _contact_speeds(self) -> tuple[float, float] | None:
        """(θ̇_L, R_R θ̇_R) at the first touch."""
        st = self._dyn.first_contact_state
        if st is None:
            return None
        ring = self._r[1] * st.ring_speed_rad_s
        return self._r[0] * st.sun_speed_rad_s + ring, ring

    def truth(self) -> dict[str, Any]:
        """The true state, for recording (SI units; currents in A, torques in N·m)."""
        d = self._dyn
        s = d.state
        return {
            "t_s": d.t_s,
            "sun_angle_rad": s.sun_angle_rad,
            "ring_angle_rad": s.ring_angle_rad,
            "sun_speed_rad_s": s.sun_speed_rad_s,
            "ring_speed_rad_s": s.ring_speed_rad_s,
            "sun_current_a": s.sun_torque_nm / self._kt[0],
            "ring_current_a": s.ring_torque_nm / self._kt[1],
            "sun_torque_nm": s.sun_torque_nm,
            "ring_torque_nm": s.ring_torque_nm,
            "sun_current_setpoint_a": self._cmd_a[0],
            "ring_current_setpoint_a": self._cmd_a[1],
            "sun_mode": d.sun_mode,
            "ring_mode": d.ring_mode,
            "link_angle_rad": d.link_angle_rad,
            "link_speed_rad_s": d.link_speed_rad_s,
            "tip_speed_m_s": d.tip_speed_m_s,
            "gamma": d.gamma,
            "penetration_m": d.penetration_m,
            "plate_position_m": s.plate_position_m,
            "plate_speed_m_s": s.plate_speed_m_s,
            "in_contact": d.in_contact,
            "contact_force_n": d.contact_force_n,
            "prms_force_n": d.prms_force_n,
            "contact_phases": d.contact_phases,
            "first_contact_t_s": d.first_contact_t_s,
            "contact_speed_m_s": self.contact_speed_m_s,
            "contact_gamma": self.contact_gamma,
        }
