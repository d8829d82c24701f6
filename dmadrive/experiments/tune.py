"""Tuning the collision observer by the study's rule: the fastest one that stays quiet in free motion.

For each control period T, :func:`tune_observer` runs free-motion approaches on the
configured bench (the same approach, controller and cut-off as a trial, with the target out
of the link's reach: on the simulated bench it is moved past the soft limit, on hardware the
operator removes it) for each mode of the campaign, records every cycle's measurements, and
replays them offline through :class:`~dmadrive.observer.CollisionObserver` with each
candidate time constant (the observer is pure and, in free motion, nothing it says feeds
back into the motion, so one run serves every candidate). The pick is the smallest time
constant (the fastest observer) whose largest |estimate| over every run stays below
``(1 − observer.tune_margin) × observer.free_motion_limit_n`` (default 0.8 × 10 N = 8 N: a
20 % margin under the study's ±10 N for the variation between runs). The observer has no
other filter to tune: its only low-pass is the residual's own first order.

The free-motion window is from the start of the motion to 50 ms after the planned contact:
it holds the acceleration, the cruise, the cut-off's torque step and the start of the coast,
all of which a trial's observer sees before the contact.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..backend import Backend, open_backend
from ..config import Config, TunedObserver
from ..control import MotorMeasurement, cycle_data_complete
from ..errors import UserError
from ..model.params import Mode
from ..observer import CollisionObserver
from ..protocol import CYCLE_MODULUS
from .common import experiment_dir
from .dma import CAMPAIGN_GAMMAS
from .sampling_rate import DMA_GAMMA
from .trial import TrialSpec, run_trial

#: residual time constants tried, in cycles (fastest first)
CANDIDATE_TIME_CONSTANTS_CYCLES = (
    0.5,
    0.75,
    1.0,
    1.5,
    2.0,
    3.0,
    4.0,
    5.0,
    6.0,
    8.0,
    10.0,
    12.0,
    15.0,
    20.0,
    25.0,
    30.0,
    40.0,
    50.0,
)

#: the window of free motion ends this long after the planned contact, s
WINDOW_AFTER_PLANNED_CONTACT_S = 0.05

#: on the simulated bench the target moves this far past the upper soft limit, rad
_TARGET_OUT_OF_REACH_RAD = 0.5

#: a free-motion run whose window lost more than this share of its cycles (a missing SYNC or
#: FEEDBACK, a skipped cycle) is no run to tune on: the observer would be judged on the
#: cycles that came, and the peak of its free-motion band may lie in the ones that did not
MAX_INCOMPLETE_FRACTION = 0.01


class FreeMotionError(UserError):
    """A free-motion run that did not stay free (it touched something, or faulted)."""


@dataclass
class FreeRun:
    """One free-motion approach as the host saw it, cycle by cycle (SI units)."""

    mode: Mode
    gamma: float | None
    period_s: float
    t_s: list[float]
    sun: list[MotorMeasurement]
    ring: list[MotorMeasurement]
    tau: list[tuple[float, float]]
    window_end_s: float
    run_dir: str
    #: each cycle's counter (cycles.csv's ``cycle``): a gap in it is a skipped cycle
    cycle: list[int] = field(default_factory=list)

    @property
    def label(self) -> str:
        return self.mode.value if self.gamma is None else f"{self.mode.value} γ={self.gamma:g}"

    def usable(self) -> list[bool]:
        """Per cycle, whether a trial's observer would take it (:func:`cycle_data_complete`
        and the cycle right after the previous one), else it gets a gap, as in a trial."""
        out = []
        prev: int | None = None
        for i, (t, s, r) in enumerate(zip(self.t_s, self.sun, self.ring, strict=True)):
            c = self.cycle[i] if i < len(self.cycle) else None
            follows = c is None or prev is None or c == (prev + 1) % CYCLE_MODULUS
            out.append(cycle_data_complete(t, s, r) and follows)
            prev = c
        return out

    def start_s(self) -> float | None:
        """When the motion started (s): the first row's time, or (its SYNC lost) the first row
        that has one, less the periods before it; None when no row has a time."""
        i0 = next((i for i, t in enumerate(self.t_s) if math.isfinite(t)), None)
        return None if i0 is None else self.t_s[i0] - i0 * self.period_s

    def window_rows(self) -> int:
        """How many rows from the first lie in the window: up to the first row whose time is
        past :attr:`window_end_s` (a row with no time, a lost SYNC, is inside when a later
        row is)."""
        for i, t in enumerate(self.t_s):
            if t > self.window_end_s:
                return i
        return len(self.t_s)

    def incomplete_in_window(self) -> tuple[int, int]:
        """(cycles the observer could not take, cycles) in the window. A skipped stretch
        counts every cycle it skipped, not just the row after it: by the counter, or for a
        stretch of more than half its wrap, by the time between the rows around it."""
        usable = self.usable()
        rows = self.window_rows()
        lost = usable[:rows].count(False)
        cycles = rows
        prev_c: int | None = None
        prev_t = math.nan
        for i in range(rows):
            c = self.cycle[i] if i < len(self.cycle) else None
            t = self.t_s[i]
            if c is not None and prev_c is not None:
                skipped = (c - prev_c - 1) % CYCLE_MODULUS
                periods = (t - prev_t) / self.period_s  # NaN unless both rows have a time
                if periods > CYCLE_MODULUS / 2:  # the counter is ambiguous there: the clock says
                    skipped = round(periods) - 1
                lost += skipped
                cycles += skipped
            prev_c = c
            if math.isfinite(t):
                prev_t = t
            else:
                prev_t = math.nan  # the time between two rows is known only for neighbours
        return lost, cycles


@dataclass
class PeriodTuning:
    """The outcome for one period: the pick (None if no candidate met the rule), its band,
    and the worst band of every candidate (N)."""

    period_ms: float
    limit_n: float
    margin: float
    time_constant_cycles: float | None
    free_motion_band_n: float | None
    bands_n: dict[float, float] = field(default_factory=dict)
    worst_run: dict[float, str] = field(default_factory=dict)

    @property
    def threshold_n(self) -> float:
        return (1.0 - self.margin) * self.limit_n

    def tuned(self) -> TunedObserver | None:
        if self.time_constant_cycles is None or self.free_motion_band_n is None:
            return None
        return TunedObserver(
            period_ms=self.period_ms,
            time_constant_cycles=self.time_constant_cycles,
            free_motion_band_n=round(self.free_motion_band_n, 3),
        )

    def as_dict(self) -> dict[str, Any]:
        return {
            "period_ms": self.period_ms,
            "limit_n": self.limit_n,
            "margin": self.margin,
            "threshold_n": self.threshold_n,
            "time_constant_cycles": self.time_constant_cycles,
            "free_motion_band_n": self.free_motion_band_n,
            "bands_n": {f"{k:g}": v for k, v in self.bands_n.items()},
            "worst_run": {f"{k:g}": v for k, v in self.worst_run.items()},
        }


def free_motion_specs(period_s: float) -> list[TrialSpec]:
    """The campaign's modes at this period: SDA-sun, SDA-ring and the DMA at its γs (1 ms)
    or at the sampling-rate γ (other periods)."""
    gammas = CAMPAIGN_GAMMAS if abs(period_s - 0.001) < 1e-12 else (DMA_GAMMA,)
    return [TrialSpec(Mode.SDA_SUN, None, period_s), TrialSpec(Mode.SDA_RING, None, period_s)] + [
        TrialSpec(Mode.DMA, g, period_s) for g in gammas
    ]


def _target_away(cfg: Config) -> Config:
    """The bench's config with the target out of reach (the host keeps ``cfg``)."""
    away = cfg.model_copy(deep=True)
    away.bench.contact_angle_rad = cfg.experiment.max_link_angle_rad + _TARGET_OUT_OF_REACH_RAD
    return away


def _load_run(spec: TrialSpec, run_dir: str, window_end_s: float) -> FreeRun:
    t, sun, ring, tau, cycle = [], [], [], [], []
    with open(Path(run_dir) / "cycles.csv", newline="", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            t.append(float(row["t_s"]))
            cycle.append(int(row["cycle"]))
            sun.append(
                MotorMeasurement(
                    float(row["sun_position_rad"]), float(row["sun_velocity_rad_s"]), float(row["sun_current_a"])
                )
            )
            ring.append(
                MotorMeasurement(
                    float(row["ring_position_rad"]), float(row["ring_velocity_rad_s"]), float(row["ring_current_a"])
                )
            )
            tau.append((float(row["tau_sun_nm"]), float(row["tau_ring_nm"])))
    return FreeRun(spec.mode, spec.gamma, spec.period_s, t, sun, ring, tau, window_end_s, run_dir, cycle)


async def free_motion_runs(
    cfg: Config,
    period_s: float,
    out_dir: Path,
    *,
    repeats: int = 1,
    backend_kind: str | None = None,
    specs: Sequence[TrialSpec] | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[FreeRun]:
    """Run the free-motion approaches of one period (``specs``, default :func:`free_motion_specs`);
    each leaves a run folder under ``out_dir``."""
    from ..control import Controller

    away = _target_away(cfg)

    def factory(c: Config, mode: Mode) -> Backend:
        # The trial's per-trial settings (mode, period, seed) on the bench with the target away.
        # Only the simulated bench moves it: a hardware backend gets the config unchanged (the
        # operator removes the target), so nothing derived from the contact angle moves there.
        if (backend_kind or c.backend.kind) != "sim":
            return open_backend(c, backend_kind, mode=mode)
        bench = c.model_copy(deep=True)
        bench.bench.contact_angle_rad = away.bench.contact_angle_rad
        return open_backend(bench, backend_kind, mode=mode)

    runs = []
    for base in free_motion_specs(period_s) if specs is None else specs:
        for r in range(repeats):
            spec = TrialSpec(base.mode, base.gamma, period_s, repeat=r, reaction="cutoff")
            if progress:
                progress(f"free motion {spec.name}")
            result = await run_trial(cfg, spec, out_dir, backend_factory=factory)
            # A free run ends with "no contact" (or coasts into the angle soft limit); anything
            # else (a fault, a lost controller) is not a clean free motion: do not tune on it.
            if not (result.status == "aborted" and (result.reason or "").startswith(("no contact", "soft limit"))):
                raise FreeMotionError(f"free-motion run {spec.name} ended {result.status}: {result.reason}")
            planned = Controller(cfg, spec.mode, spec.gamma, period_s).trajectory.t_contact_s
            run = _load_run(spec, result.run_dir, 0.0)
            if not run.t_s:
                raise FreeMotionError(f"free-motion run {spec.name} recorded no cycles (see {result.run_dir})")
            start_s = run.start_s()
            if start_s is None:
                raise FreeMotionError(f"free-motion run {spec.name} has no cycle with a SYNC time")
            run.window_end_s = start_s + planned + WINDOW_AFTER_PLANNED_CONTACT_S
            lost, n = run.incomplete_in_window()
            if lost > MAX_INCOMPLETE_FRACTION * n:
                raise FreeMotionError(
                    f"free-motion run {spec.name} lost {lost} of its {n} cycles (a missing SYNC or FEEDBACK, "
                    f"a skipped cycle; more than {MAX_INCOMPLETE_FRACTION:.0%}): no run to tune on, "
                    f"see {result.run_dir}/events.jsonl"
                )
            runs.append(run)
    return runs


def free_motion_band_n(cfg: Config, run: FreeRun, time_constant_cycles: float) -> float:
    """Largest |estimate| (N) an observer with this time constant shows over the run's window."""
    obs = CollisionObserver(
        cfg, run.mode, run.period_s, band_n=cfg.observer.band_n, time_constant_cycles=time_constant_cycles
    )
    worst = 0.0
    # The cycles a trial's observer takes; the others are gaps to it, as in the trial.
    rows = run.window_rows()
    for t, s, r, tau, usable in zip(
        run.t_s[:rows], run.sun[:rows], run.ring[:rows], run.tau[:rows], run.usable()[:rows], strict=True
    ):
        if not usable:
            obs.gap()
            continue
        est = obs.update(t, s, r, *tau)
        if not math.isfinite(est):
            return math.inf
        worst = max(worst, abs(est))
    return worst


def pick_observer(
    cfg: Config, runs: Sequence[FreeRun], candidates: Sequence[float] = CANDIDATE_TIME_CONSTANTS_CYCLES
) -> PeriodTuning:
    """The fastest candidate whose worst band over ``runs`` is under the threshold."""
    if not runs:
        raise ValueError("pick_observer needs at least one free-motion run")
    o = cfg.observer
    out = PeriodTuning(runs[0].period_s * 1e3, o.free_motion_limit_n, o.tune_margin, None, None)
    for tc in sorted(candidates):
        bands = [(free_motion_band_n(cfg, run, tc), run.label) for run in runs]
        band, label = max(bands)
        out.bands_n[tc], out.worst_run[tc] = band, label
        if out.time_constant_cycles is None and band <= out.threshold_n:
            out.time_constant_cycles, out.free_motion_band_n = tc, band
    return out


async def tune_observer(
    cfg: Config,
    periods_s: Sequence[float],
    out_dir: Path,
    *,
    repeats: int = 1,
    backend_kind: str | None = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[list[PeriodTuning], Path]:
    """Free-motion runs and the pick for each period; the run folders go under one new folder."""
    folder = experiment_dir(out_dir, "tune-observer")
    results = []
    for period_s in periods_s:
        runs = await free_motion_runs(
            cfg, period_s, folder, repeats=repeats, backend_kind=backend_kind, progress=progress
        )
        results.append(pick_observer(cfg, runs))
    return results, folder


def write_tuned(path: Path, tuned: Sequence[TunedObserver]) -> None:
    """Put the tuned observers into the TOML config at ``path`` (created if missing), as
    ``[[observer.tuned]]`` entries; an entry for another period is kept, one for the same
    period replaced. The rest of the file (comments, order) is left as it was (tomlkit)."""
    import tomlkit

    doc = tomlkit.parse(path.read_text(encoding="utf-8")) if path.exists() else tomlkit.document()
    observer = doc.get("observer")
    if observer is None:
        observer = tomlkit.table()
        doc["observer"] = observer
    new_periods = {t.period_ms for t in tuned}
    kept = [dict(e) for e in observer.get("tuned", []) if float(e["period_ms"]) not in new_periods]
    entries = tomlkit.aot()
    for e in sorted(kept + [t.model_dump() for t in tuned], key=lambda e: float(e["period_ms"])):
        item = tomlkit.table()
        for k, v in e.items():
            item[k] = v
        entries.append(item)
    observer["tuned"] = entries
    path.write_text(tomlkit.dumps(doc), encoding="utf-8")
