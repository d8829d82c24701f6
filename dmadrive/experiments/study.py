"""The study's figures, recomputed: the data behind ``scripts/reproduce_study.py`` (MODEL.md §4).

Each function returns plain arrays or rows (SI units) and does no I/O; the plots and the
Markdown table are :mod:`.study_report`'s. The physics is :mod:`dmadrive.model`; the
detection figures come from the sampling-rate experiment on the simulated bench, called
through its public function so that they follow whatever that experiment does (react on
detection).

- :func:`falling_mass_sweeps` — peak force and time to peak against mass, target
  stiffness and speed, closed form beside the switching simulation, and the same over the
  study's whole grid;
- :func:`bench_modes` — SDA-sun, SDA-ring and the DMA on the bench, passive impacts of
  the motor-side model (2);
- :func:`gamma_curve` — the DMA's peak against γ, with and without friction;
- :func:`padding_curve` — padding stiffness against the skull's 130 N limit;
- :func:`sampling_period_trials` — detection delay and peak against the sampling period.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Config
from ..model import ActuatorParams, Mode, MotorParams, PaddingParams, TargetParams
from ..model.collision import simulate_collision
from ..model.dynamics import simulate_passive_collision
from ..model.scenario import bench_case
from ..model.sweep import closed_form_sweep, sweep_collisions
from ..safety import body_region, region_target

#: MODEL.md §4: the falling-mass collisions of the study
FALLING_K_H_N_PER_M = 50_000.0
FALLING_SPEED_M_S = 0.5
FALLING_MASS_KG = 12.0
#: the study's falling-mass target: k_h = 50 000 N/m, the medium damper (MODEL.md §3 defaults)
STUDY_TARGET = TargetParams(k_h=FALLING_K_H_N_PER_M)
MASSES_KG = np.linspace(5.0, 20.0, 16)
STIFFNESSES_N_PER_M = np.linspace(10_000.0, 150_000.0, 15)
SPEEDS_M_S = np.linspace(0.2, 1.0, 9)
#: the bench's approach speed at contact (the experiments' default)
BENCH_SPEED_M_S = 0.4


@dataclass(frozen=True)
class Curve:
    """One sweep: ``x`` and, per x, the simulation's and the closed form's peak F_s (N) and
    time to peak (s, from first contact)."""

    name: str
    x_label: str
    x: np.ndarray
    peak_n: np.ndarray
    time_to_peak_s: np.ndarray
    closed_peak_n: np.ndarray
    closed_time_to_peak_s: np.ndarray


@dataclass(frozen=True)
class GridSummary:
    """The switching simulation and the closed form over the whole mass × k_h × speed grid."""

    cases: int
    time_to_peak_range_s: tuple[float, float]
    max_force_deviation: float  # |closed / simulation − 1|, largest over the grid
    median_force_deviation: float
    max_time_deviation: float
    median_time_deviation: float
    heavier_stiffer_faster_raise_peak: bool
    share_within_study_range: float  # of the cases whose peak comes 17–79 ms after contact
    longest_after_separation: bool  # the latest peak follows a separation: a second impact's


def _curve(name: str, label: str, x: np.ndarray, m, k, v, target: TargetParams) -> Curve:
    sim = sweep_collisions(m, k, v, m_h_kg=target.m_h, k_d_n_per_m=target.k_d, c_d_n_s_per_m=target.c_d, gravity=True)
    cf_peak, cf_t = closed_form_sweep(
        m, k, v, m_h_kg=target.m_h, k_d_n_per_m=target.k_d, c_d_n_s_per_m=target.c_d, gravity=True
    )
    return Curve(name, label, x, sim.peak_force_n, sim.time_to_peak_s, cf_peak, cf_t)


def falling_mass_sweeps(target: TargetParams = STUDY_TARGET) -> tuple[list[Curve], GridSummary]:
    """The falling-mass sweeps about the study's case (12 kg, k_h = 50 000 N/m, 0.5 m/s,
    along gravity; ``target`` gives m_h, k_d, c_d), and the whole grid's summary."""
    m0, k0, v0 = FALLING_MASS_KG, FALLING_K_H_N_PER_M, FALLING_SPEED_M_S
    curves = [
        _curve("mass", "falling mass m_r, kg", MASSES_KG, MASSES_KG, k0, v0, target),
        _curve("stiffness", "PRMS spring k_h, N/m", STIFFNESSES_N_PER_M, m0, STIFFNESSES_N_PER_M, v0, target),
        _curve("speed", "speed at contact v₀, m/s", SPEEDS_M_S, m0, k0, SPEEDS_M_S, target),
    ]
    m, k, v = MASSES_KG[:, None, None], STIFFNESSES_N_PER_M[None, :, None], SPEEDS_M_S[None, None, :]
    grid = _curve("grid", "", np.array([]), m, k, v, target)
    force_dev = np.abs(grid.closed_peak_n / grid.peak_n - 1.0)
    time_dev = np.abs(grid.closed_time_to_peak_s / grid.time_to_peak_s - 1.0)
    rising = all(bool(np.all(np.diff(c.peak_n) > 0)) for c in curves)
    ttp = grid.time_to_peak_s
    i = np.unravel_index(int(np.argmax(ttp)), ttp.shape)
    longest = simulate_collision(
        float(MASSES_KG[i[0]]),
        replace(target, k_h=float(STIFFNESSES_N_PER_M[i[1]])),
        float(SPEEDS_M_S[i[2]]),
        gravity=True,
    )
    assert longest.t_s is not None and longest.contact_force_n is not None  # the simulation keeps its trace
    apart = (longest.contact_force_n <= 0.0) & (longest.t_s > 0.0) & (longest.t_s < longest.time_to_peak_s)
    summary = GridSummary(
        cases=int(grid.peak_n.size),
        time_to_peak_range_s=(float(grid.time_to_peak_s.min()), float(grid.time_to_peak_s.max())),
        max_force_deviation=float(force_dev.max()),
        median_force_deviation=float(np.median(force_dev)),
        max_time_deviation=float(time_dev.max()),
        median_time_deviation=float(np.median(time_dev)),
        heavier_stiffer_faster_raise_peak=rising,
        share_within_study_range=float(np.mean((ttp >= 0.017) & (ttp <= 0.079))),
        longest_after_separation=bool(apart[1:].any()),
    )
    return curves, summary


def study_case(mass_kg: float, target: TargetParams = STUDY_TARGET) -> dict[str, float]:
    """One falling mass at the study's speed and k_h: simulation and closed form (N, s)."""
    sim = sweep_collisions(
        mass_kg,
        target.k_h,
        FALLING_SPEED_M_S,
        m_h_kg=target.m_h,
        k_d_n_per_m=target.k_d,
        c_d_n_s_per_m=target.c_d,
        gravity=True,
    )
    cf_peak, cf_t = closed_form_sweep(
        mass_kg,
        target.k_h,
        FALLING_SPEED_M_S,
        m_h_kg=target.m_h,
        k_d_n_per_m=target.k_d,
        c_d_n_s_per_m=target.c_d,
        gravity=True,
    )
    return {
        "peak_n": float(sim.peak_force_n),
        "time_to_peak_s": float(sim.time_to_peak_s),
        "closed_peak_n": float(cf_peak),
        "closed_time_to_peak_s": float(cf_t),
    }


def _without_friction(act: ActuatorParams) -> ActuatorParams:
    def bare(m: MotorParams) -> MotorParams:
        return replace(m, coulomb_nm=0.0, viscous_nms=0.0)

    return replace(act, sun=bare(act.sun), ring=bare(act.ring))


@dataclass(frozen=True)
class ModeRow:
    """One actuator on the bench: the passive impact's peak F_s (N), its time to peak (s),
    the effective mass at the tip m_r (kg) and how it was computed."""

    name: str
    peak_n: float
    time_to_peak_s: float
    robot_mass_kg: float
    model: str


def bench_modes(cfg: Config, speed_m_s: float = BENCH_SPEED_M_S, dma_gamma: float = 0.2) -> list[ModeRow]:
    """SDA-sun, SDA-ring (each a plain SDA: one motor through its gear, the other train
    locked) and the DMA at ``dma_gamma`` on the bench: passive impacts of the motor-side
    model with both motors' friction, horizontal, at ``speed_m_s``."""
    act, link, target = cfg.actuator.params(), cfg.bench.link(), cfg.target.params()
    rows = []
    for mode, gamma in ((Mode.SDA_SUN, None), (Mode.SDA_RING, None), (Mode.DMA, dma_gamma)):
        res = simulate_passive_collision(act, link, target, mode=mode, v0_m_s=speed_m_s, gamma0=gamma)
        name = mode.value if gamma is None else f"dma γ={gamma:g}"
        rows.append(
            ModeRow(
                name, float(res.peak_force_n), float(res.time_to_peak_s), float(res.robot_mass_kg), "motor-side (2)"
            )
        )
    return rows


@dataclass(frozen=True)
class GammaCurve:
    """The DMA's passive impact against the initial γ: peak F_s (N) with the drive trains'
    friction and without it (where every γ gives the same collision, MODEL.md §1)."""

    gamma: np.ndarray
    peak_n: np.ndarray
    peak_frictionless_n: np.ndarray

    @property
    def gamma_at_minimum(self) -> float:
        return float(self.gamma[int(np.argmin(self.peak_n))])


def gamma_curve(cfg: Config, gammas: np.ndarray | None = None, speed_m_s: float = BENCH_SPEED_M_S) -> GammaCurve:
    g = np.linspace(0.0, 1.0, 21) if gammas is None else np.asarray(gammas, dtype=float)
    act, link, target = cfg.actuator.params(), cfg.bench.link(), cfg.target.params()
    bare = _without_friction(act)
    with_f = [
        simulate_passive_collision(act, link, target, mode=Mode.DMA, v0_m_s=speed_m_s, gamma0=x).peak_force_n for x in g
    ]
    without = [
        simulate_passive_collision(bare, link, target, mode=Mode.DMA, v0_m_s=speed_m_s, gamma0=x).peak_force_n
        for x in g
    ]
    return GammaCurve(g, np.array(with_f), np.array(without))


@dataclass(frozen=True)
class PaddingCurve:
    """Peak F_s (N) against the padding stiffness k_r (N/m) on the bench's DMA hitting a
    skull-like target (k_h = K of the skull), its limit, and the unpadded peak."""

    k_r_n_per_m: np.ndarray
    peak_n: np.ndarray
    limit_n: float
    unpadded_peak_n: float
    speed_m_s: float
    robot_mass_kg: float

    @property
    def stiffest_within_limit_n_per_m(self) -> float | None:
        """The padding stiffness at which the peak reaches the limit (interpolated on the
        grid in log k_r; the peak rises with k_r), None if no grid point is within it."""
        below = self.peak_n <= self.limit_n
        if not below.any():
            return None
        i = int(np.flatnonzero(below)[-1])
        if i == self.peak_n.size - 1:
            return float(self.k_r_n_per_m[i])
        lo, hi = np.log(self.k_r_n_per_m[i]), np.log(self.k_r_n_per_m[i + 1])
        frac = (self.limit_n - self.peak_n[i]) / (self.peak_n[i + 1] - self.peak_n[i])
        return float(np.exp(lo + frac * (hi - lo)))


def padding_curve(
    cfg: Config, speed_m_s: float = BENCH_SPEED_M_S, k_r_n_per_m: np.ndarray | None = None, region: str = "skull"
) -> PaddingCurve:
    """The bench's DMA (γ = 0.2, its tip friction) against the region's target with soft
    padding of each stiffness in series (no damping of its own)."""
    k_r = np.logspace(3.0, 6.0, 19) if k_r_n_per_m is None else np.asarray(k_r_n_per_m, dtype=float)
    body = body_region(region)
    target = region_target(body, cfg.target.params())
    case = bench_case(cfg.actuator.params(), cfg.bench.link(), Mode.DMA, gamma=0.2)

    def peak(padding: PaddingParams | None) -> float:
        return simulate_collision(
            case.robot_mass_kg,
            target,
            speed_m_s,
            c_act_n_s_per_m=case.damping_n_s_per_m,
            coulomb_n=case.coulomb_n,
            padding=padding,
        ).peak_force_n

    peaks = np.array([peak(PaddingParams(k)) for k in k_r])
    return PaddingCurve(k_r, peaks, body.transient_limit_n, peak(None), speed_m_s, case.robot_mass_kg)


@dataclass
class SamplingRow:
    """One trial of the sampling-rate experiment (SI units, NaN where not measured)."""

    mode: str
    period_s: float
    peak_n: float
    detection_delay_s: float
    share_of_peak_at_detection: float
    status: str


@dataclass
class SamplingStudy:
    rows: list[SamplingRow] = field(default_factory=list)
    run_dir: str = ""


async def sampling_period_trials(cfg: Config, out_dir: Path, **kwargs: Any) -> SamplingStudy:
    """The sampling-rate experiment on ``cfg``'s bench (the simulated one by default):
    each mode at T = 1, 2 and 5 ms; ``kwargs`` go to :func:`run_sampling_rate`."""
    from .sampling_rate import run_sampling_rate

    result = await run_sampling_rate(cfg, out_dir, **kwargs)
    rows = [
        SamplingRow(
            t.mode if t.gamma is None else f"{t.mode} γ={t.gamma:g}",
            t.period_s,
            t.peak_force_n,
            t.detection_delay_s,
            t.share_of_peak_at_detection,
            t.status,
        )
        for t in result.trials
    ]
    return SamplingStudy(rows, str(result.run_dir))
