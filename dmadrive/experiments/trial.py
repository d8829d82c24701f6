"""One collision trial: approach, passive impact, record, analyse. Every experiment is made of these.

The trial opens a backend (simulated or hardware; it cannot tell which), enables the
actuator, and cycles at the period T: each cycle's feedback goes to the collision observer
and to the approach controller, whose torques go out in the next COMMAND. The controller
cuts the torques to zero just before contact, so the impact is passive. The PRMS force
stream is read alongside. The trial ends a fixed time after first contact, or aborts on a
soft limit (link angle or speed), a fault, or Ctrl-C — the actuator then commands zero
torque and disables both motors, and the run folder says why.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..backend import Backend, open_backend
from ..config import Config, config_to_dict
from ..control import Controller, MotorMeasurement, mode_gamma
from ..model.params import Mode
from ..observer import CollisionObserver, detection_report
from ..record import RunFolder
from ..recording import TrialRecorder
from ..telemetry import live_publishers
from .analysis import ForceTrace, first_contact_s, model_peak_force_n, peak_after

#: a controller whose FEEDBACK is missing this many cycles in a row is lost: abort
LOST_CONTROLLER_CYCLES = 10

#: the trial loop yields to other tasks (the force reader) this often, in cycles
YIELD_EVERY_CYCLES = 4

#: force above this (N) on the PRMS counts as contact; the contact instant is then walked
#: back to where the force left its resting level.
CONTACT_THRESHOLD_N = 2.0


class TrialAborted(Exception):
    """A soft limit or a fault ended the trial early (motors already safe)."""


@dataclass
class TrialSpec:
    """What one trial runs: the mode, γ (DMA), the period and the repeat index."""

    mode: Mode
    gamma: float | None
    period_s: float
    repeat: int = 0

    @property
    def name(self) -> str:
        g = "" if self.mode is not Mode.DMA or self.gamma is None else f"-g{self.gamma:g}"
        return f"{self.mode.value}{g}-T{self.period_s * 1e3:g}ms-r{self.repeat}"


@dataclass
class TrialResult:
    """The figures of one trial (SI units; NaN where not measured)."""

    mode: str
    gamma: float | None
    period_s: float
    repeat: int
    status: str
    reason: str | None
    peak_force_n: float
    time_to_peak_s: float
    detection_delay_s: float
    force_at_detection_n: float
    share_of_peak_at_detection: float
    contact_speed_m_s: float
    model_peak_force_n: float
    model_time_to_peak_s: float
    cycles: int
    missed_cycles: int
    run_dir: str
    events: dict[str, int] = field(default_factory=dict)
    prms: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _meas(fb: Any, previous: MotorMeasurement | None) -> MotorMeasurement:
    """A feedback as the controller's measurement; a missing one holds the previous value
    (the cycle reports it as an event)."""
    if fb is None:
        if previous is None:
            raise TrialAborted("no feedback from a controller at start")
        return previous
    return MotorMeasurement(fb.position_rad, fb.velocity_rad_s, fb.current_a)


async def _read_force(backend: Backend, trace: ForceTrace, rec: TrialRecorder) -> None:
    assert backend.force is not None
    async for s in backend.force.samples():
        t = backend.force_time_s(s)
        trace.append(t, s.force_n, s.timestamp_us * 1e-6)
        rec.force(t, s)


async def run_trial(
    cfg: Config,
    spec: TrialSpec,
    out_dir: Path,
    *,
    backend_kind: str | None = None,
    backend_factory: Callable[[Config, Mode], Backend] | None = None,
) -> TrialResult:
    """Run one trial and return its result; the run folder is complete on every exit path."""
    cfg = cfg.model_copy(deep=True)
    cfg.experiment.mode = spec.mode
    cfg.experiment.gamma = spec.gamma
    cfg.experiment.period_ms = spec.period_s * 1e3
    cfg.sim.seed = cfg.sim.seed + spec.repeat
    run = RunFolder.create(out_dir, spec.name)
    run.write_config(config_to_dict(cfg))
    gamma = mode_gamma(cfg, spec.mode, spec.gamma)
    trace = ForceTrace()
    rec = TrialRecorder(run.path, metadata={"trial": spec.name, "started_at": run.started_at.isoformat()},
                        publishers=live_publishers(cfg))
    run.attach(rec)  # every file of the folder exists now; run.finish closes it
    status, reason = "completed", None
    n_cycles = missed = 0
    event_counts: dict[str, int] = {}
    observer = CollisionObserver(cfg, spec.mode, spec.period_s)
    controller = Controller(cfg, spec.mode, spec.gamma, spec.period_s)
    e = cfg.experiment
    backend = backend_factory(cfg, spec.mode) if backend_factory else open_backend(cfg, backend_kind, mode=spec.mode)
    cycle_t: list[float] = []
    link_speed: list[float] = []
    force_task: asyncio.Task[None] | None = None
    remove_tap: Callable[[], None] | None = None
    try:
        async with backend:
            assert backend.link is not None
            remove_tap = rec.attach(backend.link)  # both directions and error frames
            force_task = asyncio.create_task(_read_force(backend, trace, rec))
            async with backend.actuator() as act:
                res = act.last
                for _ in range(50):  # a real-time start may lose the first feedbacks
                    if res.sun is not None and res.ring is not None:
                        break
                    res = await act.cycle(0.0, 0.0)
                t_end: float | None = None
                t_start = res.timing.sync_s
                sun = ring = None
                # Give up if contact never comes: planned contact time plus a margin.
                t_give_up = t_start + controller.trajectory.t_contact_s + 1.0
                tau = (0.0, 0.0)
                missing_in_a_row = {"sun": 0, "ring": 0}
                while True:
                    sun, ring = _meas(res.sun, sun), _meas(res.ring, ring)
                    t = res.timing.sync_s
                    est = observer.update(t, sun, ring, *tau)
                    tau = controller.update(t, sun, ring)
                    n_cycles += 1
                    for ev in res.events:
                        name = type(ev).__name__
                        event_counts[name] = event_counts.get(name, 0) + 1
                        if name in ("DeadlineMissed", "LateCommand", "MissingFeedback", "NoSync"):
                            missed += 1
                        if name in ("ControllerFaulted", "BusOff"):
                            raise TrialAborted(f"{name}: {ev}")
                    for role, fb in (("sun", res.sun), ("ring", res.ring)):
                        missing_in_a_row[role] = 0 if fb is not None else missing_in_a_row[role] + 1
                        if missing_in_a_row[role] >= LOST_CONTROLLER_CYCLES:
                            raise TrialAborted(f"{role} controller lost: no FEEDBACK for "
                                               f"{LOST_CONTROLLER_CYCLES} cycles in a row")
                    theta, omega = controller.link_angle_rad, controller.link_speed_rad_s
                    cycle_t.append(t)
                    link_speed.append(omega)
                    rec.cycle(res, sun, ring, tau, theta, omega, est)  # queued; a thread writes it
                    if not (e.min_link_angle_rad <= theta <= e.max_link_angle_rad):
                        raise TrialAborted(f"soft limit: link angle {theta:.3f} rad outside "
                                           f"[{e.min_link_angle_rad}, {e.max_link_angle_rad}]")
                    if abs(omega) > e.max_link_speed_rad_s:
                        raise TrialAborted(f"soft limit: link speed {omega:.2f} rad/s above {e.max_link_speed_rad_s}")
                    if t_end is None and trace.last_force_n() > CONTACT_THRESHOLD_N:
                        t_end = t + e.record_after_contact_s
                    if t_end is not None and t >= t_end:
                        break
                    if t_end is None and t > t_give_up:
                        raise TrialAborted("no contact: the force never rose above "
                                           f"{CONTACT_THRESHOLD_N} N within 1 s of the planned contact")
                    # Let the force reader (and any subscriber task) run: in lockstep the
                    # cycle itself never has to wait. Every few cycles is enough (it only
                    # sets when the record window ends) and keeps the loop's overhead down.
                    if n_cycles % YIELD_EVERY_CYCLES == 0:
                        await asyncio.sleep(0)
                    res = await act.cycle(*tau)
            await _drain_force(trace, cycle_t[-1] if cycle_t else 0.0)
            if len(trace):
                t_dev = trace.device_times()
                trace.remap(backend.final_force_times(t_dev, trace.arrays()[0]))
    except TrialAborted as exc:
        status, reason = "aborted", str(exc)
        run.event("aborted", reason=reason)
    except (KeyboardInterrupt, asyncio.CancelledError):
        run.event("aborted", reason="interrupted")
        _finish(run, "aborted", "interrupted", None)
        raise
    except BaseException as exc:
        _finish(run, "failed", f"{type(exc).__name__}: {exc}", None)
        raise
    finally:
        if force_task is not None:
            force_task.cancel()
            await asyncio.gather(force_task, return_exceptions=True)
        if remove_tap is not None:
            remove_tap()

    result = _analyse(cfg, spec, gamma, trace, observer, np.array(cycle_t), np.array(link_speed), run,
                      status, reason, n_cycles, missed, event_counts)
    if backend.force is not None:
        result.prms = backend.force.stats.as_dict()
    _finish(run, status, reason, result.as_dict())
    return result


async def _drain_force(trace: ForceTrace, until_s: float, wall_timeout_s: float = 1.0) -> None:
    """Wait (briefly) until the force samples have caught up with the last cycle."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + wall_timeout_s
    while trace.last_time_s() < until_s - 0.002 and loop.time() < deadline:
        await asyncio.sleep(0.001)


def _finish(run: RunFolder, status: str, reason: str | None, summary: dict[str, Any] | None) -> None:
    if run.status == "running":
        run.finish(status, reason, summary)


def _analyse(
    cfg: Config, spec: TrialSpec, gamma: float, trace: ForceTrace, observer: CollisionObserver,
    cycle_t: np.ndarray, link_speed: np.ndarray, run: RunFolder, status: str, reason: str | None,
    n_cycles: int, missed: int, event_counts: dict[str, int],
) -> TrialResult:
    t, f = trace.arrays()
    nan = math.nan
    peak = ttp = delay = f_det = share = v_c = m_peak = m_ttp = nan
    t_c = first_contact_s(t, f, CONTACT_THRESHOLD_N)
    if t_c is not None:
        peak, t_peak = peak_after(t, f, t_c)
        ttp = t_peak - t_c
        # Contact speed: the tip speed at the last cycle before first contact.
        i = int(np.searchsorted(cycle_t, t_c, side="right")) - 1
        if i >= 0:
            v_c = float(link_speed[i] * cfg.bench.link_length_m)
        rep = detection_report(observer.detected_at_s, t_c, t, f)
        delay, f_det = rep.delay_s, rep.force_at_detection_n
        if math.isfinite(f_det) and peak > 0:
            share = f_det / peak
        if math.isfinite(v_c) and v_c > 0:
            m_peak, m_ttp = model_peak_force_n(cfg, spec.mode, gamma, v_c)
        run.event("contact", t_s=t_c, contact_speed_m_s=v_c)
        if observer.detected_at_s is not None:
            run.event("detection", t_s=observer.detected_at_s, delay_s=delay, force_n=f_det)
    elif status == "completed":
        status, reason = "aborted", "no contact seen on the PRMS"
    return TrialResult(
        mode=spec.mode.value, gamma=gamma if spec.mode is Mode.DMA else None, period_s=spec.period_s,
        repeat=spec.repeat, status=status, reason=reason, peak_force_n=peak, time_to_peak_s=ttp,
        detection_delay_s=delay, force_at_detection_n=f_det, share_of_peak_at_detection=share,
        contact_speed_m_s=v_c, model_peak_force_n=m_peak, model_time_to_peak_s=m_ttp,
        cycles=n_cycles, missed_cycles=missed, run_dir=str(run.path), events=event_counts,
    )
