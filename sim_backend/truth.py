"""The simulated bench's true parameters: the nominal ones, off by what a real bench is off by.

A real bench is not its datasheet: each motor's torque constant, rotor inertia and gear
friction differ from the catalogue values the host uses, the rotor cogs, and the drive's
current sensor reads with an offset. :func:`draw_truth` draws one such bench from the
nominal configuration and ``[sim]``; the plant (:mod:`sim_backend.plant`) integrates these
values while the host (controller, observer, model predictions) keeps the nominal ones.
Nothing in :mod:`dmadrive` imports this module: the host never reads the true values.

Which bench is drawn depends on ``sim.truth_seed`` only (the *unit*: repeats and the noise,
which follow ``sim.seed``, keep the same bench, as repeats on one real bench do). Each factor
is drawn uniformly within ± its tolerance; ``sim.ideal = true`` draws nothing (the plant is
then its own model, as before this module existed).

Where the default tolerances come from (the bench's motors are of the Maxon EC / Faulhaber
brushless class with planetary gears; figures of that class, not of a specific part number,
so each default is an assumption to replace with the bench's own measurements):

- torque constant k_t ± 10 %: the spread motor makers give between nominal and delivered
  k_t (magnet grade, air gap, winding; catalogue values are nominal at 25 °C, and k_t falls
  by about 0.1 %/K with magnet temperature on top of that);
- rotor + gear inertia ± 10 %: catalogue rotor inertias are nominal, and the gear's share
  (the sun's planetary stage, the ring's pinion) is rarely stated at all (assumption);
- Coulomb and viscous friction ± 20 %: gear friction is not a datasheet figure beyond a
  no-load current and a maximum efficiency; it changes with temperature, lubricant and
  run-in by tens of percent (assumption, deliberately moderate);
- cogging: amplitude 2 % of rated torque (the brief's 1–3 % for slotted brushless motors;
  slotless/ironless windings cog far less), here 2 % of 0.08 N·m, the rated torque of a
  50 W flat brushless motor with k_t ≈ 0.03 N·m/A, so 1.6 mN·m; 24 periods per revolution
  (the least common multiple of 12 slots and 8 poles); the rotor's phase against the
  encoder zero is drawn (unknown at power-on);
- current-sensor offset: up to ± 0.03 A per drive after the drive's power-on calibration
  (a few tenths of a percent of a 10–20 A sensing range; assumption);
- the current noise (``sim.current_noise_a``, 0.01 A) and the encoder resolution
  (``sim.encoder_counts_per_rev``, 16384 = 14 bit, within the 12–17 bit of the encoders of
  this class) were already part of the bench and stay as they are in both modes.

Units: SI (kg·m², N·m, N·m·s/rad, N·m/A, A, rad).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from dmadrive.config import Config, MotorConfig
from dmadrive.model.params import ActuatorParams, MotorParams

#: the draw's own stream within ``truth_seed`` (so adding a draw later does not reshuffle noise)
_STREAM = 0x7472_7574  # "trut"


@dataclass(frozen=True)
class MotorTruth:
    """One motor as it really is (at the motor shaft).

    ``cogging_nm`` is the amplitude of τ_cog(θ) = A sin(n θ + φ) with ``cogging_periods``
    n per revolution and phase ``cogging_phase_rad`` φ, positive driving +θ.
    ``current_offset_a`` is added to every current the drive reports.
    """

    inertia_kgm2: float
    coulomb_nm: float
    viscous_nms: float
    torque_constant_nm_per_a: float
    cogging_nm: float
    cogging_periods: int
    cogging_phase_rad: float
    current_offset_a: float

    def cogging_torque_nm(self, angle_rad: float) -> float:
        """τ_cog at motor angle θ (rad), N·m."""
        if self.cogging_nm == 0.0:
            return 0.0
        return self.cogging_nm * math.sin(self.cogging_periods * angle_rad + self.cogging_phase_rad)

    def mean_cogging_torque_nm(self, angle0_rad: float, angle1_rad: float) -> float:
        """The mean of τ_cog over a sweep from θ0 to θ1 at constant speed, N·m: held over the
        sweep's time it gives the shaft the same angular impulse as the ripple itself,
        A (cos(nθ0 + φ) − cos(nθ1 + φ)) / (n (θ1 − θ0)); at rest, τ_cog(θ0)."""
        return self.mean_cogging_fn()(angle0_rad, angle1_rad)

    def mean_cogging_fn(self) -> Callable[[float, float], float]:
        """:meth:`mean_cogging_torque_nm` as a function of (θ0, θ1) with this motor's
        constants bound (the plant calls it for both motors every period: the three fields
        are read once, not per call; the same arithmetic, so the same floats)."""
        a, n, phi = self.cogging_nm, self.cogging_periods, self.cogging_phase_rad
        sin, cos = math.sin, math.cos

        def mean(angle0_rad: float, angle1_rad: float) -> float:
            if a == 0.0:
                return 0.0
            sweep = n * (angle1_rad - angle0_rad)
            if abs(sweep) < 1e-6:
                return a * sin(n * 0.5 * (angle0_rad + angle1_rad) + phi)
            return a * (cos(n * angle0_rad + phi) - cos(n * angle1_rad + phi)) / sweep

        return mean


@dataclass(frozen=True)
class BenchTruth:
    """Both motors as they really are; ``ideal`` when it is the nominal bench unchanged."""

    sun: MotorTruth
    ring: MotorTruth
    ideal: bool

    def actuator(self, nominal: ActuatorParams) -> ActuatorParams:
        """The actuator the plant integrates: the nominal one with the true motor values."""

        def motor(p: MotorParams, t: MotorTruth) -> MotorParams:
            return replace(p, inertia_kgm2=t.inertia_kgm2, coulomb_nm=t.coulomb_nm, viscous_nms=t.viscous_nms)

        return replace(nominal, sun=motor(nominal.sun, self.sun), ring=motor(nominal.ring, self.ring))

    @property
    def cogs(self) -> bool:
        return self.sun.cogging_nm > 0.0 or self.ring.cogging_nm > 0.0

    def as_dict(self) -> dict[str, dict[str, float]]:
        """For the bench's own records (never sent to the host)."""
        from dataclasses import asdict

        return {"sun": asdict(self.sun), "ring": asdict(self.ring)}


def draw_truth(cfg: Config) -> BenchTruth:
    """The bench of ``cfg``: nominal values from ``cfg.actuator``, tolerances from ``cfg.sim``.

    Deterministic for ``sim.truth_seed``; does not touch ``cfg``."""
    sim, act = cfg.sim, cfg.actuator
    if sim.ideal:
        return BenchTruth(_nominal(act.sun), _nominal(act.ring), ideal=True)
    rng = np.random.default_rng([_STREAM, sim.truth_seed])

    def factor(tolerance: float) -> float:
        return 1.0 + tolerance * float(rng.uniform(-1.0, 1.0))

    def draw(m: MotorConfig) -> MotorTruth:
        return MotorTruth(
            inertia_kgm2=m.inertia_kgm2 * factor(sim.inertia_tolerance),
            coulomb_nm=m.coulomb_nm * factor(sim.coulomb_tolerance),
            viscous_nms=m.viscous_nms * factor(sim.viscous_tolerance),
            torque_constant_nm_per_a=m.torque_constant_nm_per_a * factor(sim.torque_constant_tolerance),
            cogging_nm=sim.cogging_torque_nm,
            cogging_periods=sim.cogging_periods_per_rev,
            cogging_phase_rad=float(rng.uniform(0.0, 2.0 * math.pi)),
            current_offset_a=sim.current_offset_a * float(rng.uniform(-1.0, 1.0)),
        )

    # Order fixed: sun first, then ring, each field in the order above.
    return BenchTruth(draw(act.sun), draw(act.ring), ideal=False)


def _nominal(m: MotorConfig) -> MotorTruth:
    return MotorTruth(
        m.inertia_kgm2,
        m.coulomb_nm,
        m.viscous_nms,
        m.torque_constant_nm_per_a,
        0.0,
        1,
        0.0,
        0.0,
    )
