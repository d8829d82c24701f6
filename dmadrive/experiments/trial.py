"""One collision trial: approach, passive impact, record, analyse. Every experiment is made of these.

The trial opens a backend (simulated or hardware; it cannot tell which), enables the
actuator, and cycles at the period T: each cycle's feedback goes to the collision observer
and to the approach controller, whose torques go out in the next COMMAND. With the
``cutoff`` reaction the controller cuts the torques to zero just before contact, so the
impact is passive; with ``on-detection`` it tracks through contact and the torques go to zero
from the cycle the observer detects the collision (:mod:`.reaction`). The PRMS force
stream is read alongside. Before the approach both controllers get the trial's firmware
envelope (speed limits, armed cut-off: :mod:`dmadrive.envelope`), so that a stalled host
cannot make the impact harder. The trial ends a fixed time after first contact, or aborts on a
soft limit (link angle or speed, derived from the trial's plan: :class:`~dmadrive.control.SoftLimits`),
a fault, or Ctrl-C — the actuator then commands zero
torque and disables both motors, and the run folder says why.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import stop_signals
from ..backend import Backend, open_backend
from ..config import Config, Reaction, config_to_dict
from ..control import Controller, SoftLimits, cycle_data_complete, mode_gamma
from ..envelope import plan_envelope
from ..model.params import Mode
from ..observer import CollisionObserver, detection_report
from ..prms import PrmsSample
from ..protocol import CYCLE_MODULUS
from ..record import RunFolder
from ..recording import TrialRecorder
from ..served_bench import check_served_bench
from ..telemetry import live_publishers
from .analysis import (
    UNTRUSTED_STATUS,
    ForceTrace,
    TrialFigures,
    first_contact_s,
    force_gaps,
    model_peak_force_n,
    peak_after,
    validity_flags,
)
from .arming import ArmingFailed, arm_envelope
from .host_stall import HostStall
from .reaction import ReactionLatch, ZeroCommandWatch, reaction_report

#: a controller whose FEEDBACK is missing this many cycles in a row is lost: abort
LOST_CONTROLLER_CYCLES = 10

#: the trial loop yields to other tasks (the force reader) this often, in cycles
YIELD_EVERY_CYCLES = 4

#: the record window ends at the first cycle at or after its end; a cycle within this of the
#: end (s) is at it. The window is a whole number of periods, so its end falls on a SYNC,
#: and which side of it rounding of the clock's sums puts that SYNC must not decide the
#: record's length (it moved with the cycle the approach starts at).
RECORD_END_TIE_S = 1e-9

#: force above this (N) on the PRMS counts as contact; the contact instant is then walked
#: back to where the force left its resting level.
CONTACT_THRESHOLD_N = 2.0


class TrialAborted(Exception):
    """A soft limit or a fault ended the trial early (motors already safe)."""


@dataclass
class TrialSpec:
    """What one trial runs: the mode, γ (DMA), the period, the repeat index and the reaction
    (``"cutoff"``: passive impact; ``"on-detection"``: see :mod:`.reaction`).

    ``run_stamp`` (UTC, ``YYYYmmddTHHMMSS``) names the run folder ``<run_stamp>-<name>``;
    None: the time the trial starts. A campaign gives all its trials its own stamp, so
    that their folder names do not depend on when (or in which process) each one ran."""

    mode: Mode
    gamma: float | None
    period_s: float
    repeat: int = 0
    run_stamp: str | None = None
    reaction: Reaction = "cutoff"

    @property
    def name(self) -> str:
        g = "" if self.mode is not Mode.DMA or self.gamma is None else f"-g{self.gamma:g}"
        r = "-det" if self.reaction == "on-detection" else ""
        return f"{self.mode.value}{g}-T{self.period_s * 1e3:g}ms{r}-r{self.repeat}"


@dataclass
class TrialResult:
    """The figures of one trial (SI units; NaN where not measured).

    ``status``: ``completed``; ``invalid`` when the data cannot support the trial's
    contact or peak (``reason`` says why); ``aborted`` (soft limit, fault, no contact,
    interrupted). ``flags`` names each figure the data cannot support and why.
    """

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
    #: the reaction (.reaction): what cut the torque ("cutoff", "detection", "backstop"), first
    #: contact → first zero-torque COMMAND on the wire (s, negative for the cut-off), the share
    #: of the peak on the target by then
    reaction: str = "cutoff"
    reaction_cause: str | None = None
    reaction_delay_s: float = math.nan
    force_at_reaction_n: float = math.nan
    share_of_peak_at_reaction: float = math.nan
    #: figure name (or "contact") -> why the data cannot support it; that figure is NaN
    flags: dict[str, str] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _force_taker(backend: Backend, trace: ForceTrace, rec: TrialRecorder) -> Callable[[list[PrmsSample]], None]:
    """What to do with each chunk of force samples: into the trace and the record."""
    to_trial_s, append, record = backend.force_time_s, trace.append, rec.force

    def take(batch: list[PrmsSample]) -> None:
        for s in batch:
            t = to_trial_s(s)
            append(t, s.force_n, s.timestamp_us * 1e-6, s.seq, s.status)
            record(t, s)

    return take


async def _read_force(backend: Backend, take: Callable[[list[PrmsSample]], None]) -> None:
    """The force stream read in a task, chunk by chunk (about one a cycle, two samples at
    1 ms), for a backend that cannot push its samples (:meth:`Backend.push_force`)."""
    assert backend.force is not None
    async for batch in backend.force.sample_batches():
        take(batch)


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
    cfg.experiment.reaction = spec.reaction
    if backend_factory is None and (backend_kind or cfg.backend.kind) == "hardware":
        check_served_bench(cfg)  # a `sim serve` of another mode/period/start angle refuses here
    run = RunFolder.create(out_dir, spec.name, stamp=spec.run_stamp)
    run.write_config(config_to_dict(cfg))
    gamma = mode_gamma(cfg, spec.mode, spec.gamma)
    trace = ForceTrace()
    rec = TrialRecorder(
        run.path,
        metadata={"trial": spec.name, "started_at": run.started_at.isoformat()},
        publishers=live_publishers(cfg),
        publish_rate_hz=cfg.telemetry.rate_hz,
    )
    run.attach(rec)  # every file of the folder exists now; run.finish closes it
    status, reason = "completed", None
    n_cycles = missed = 0
    event_counts: dict[str, int] = {}
    observer = CollisionObserver(
        cfg,
        spec.mode,
        spec.period_s,
        band_n=cfg.observer.band_n,
        time_constant_cycles=cfg.observer.time_constant_for(spec.period_s * 1e3),
    )
    on_detection = spec.reaction == "on-detection"
    controller = Controller(cfg, spec.mode, spec.gamma, spec.period_s, track_through_contact=on_detection)
    latch = ReactionLatch(spec.reaction, cfg.experiment.reaction_backstop_s)
    zero_watch = ZeroCommandWatch()
    limits = SoftLimits.from_plan(cfg, controller.trajectory, spec.mode)
    e = cfg.experiment
    backend = backend_factory(cfg, spec.mode) if backend_factory else open_backend(cfg, backend_kind, mode=spec.mode)
    # the firmware's own envelope (speed limits, armed cut-off), from the planned approach
    # (on detection: tracking through contact, so the firmware cuts at the reaction's backstop)
    cutoff_at_s = controller.trajectory.t_contact_s + cfg.experiment.reaction_backstop_s if on_detection else None
    envelope = plan_envelope(
        controller.trajectory,
        controller.allocator,
        spec.period_s,
        speed_ratio=cfg.controller.speed_envelope_ratio,
        cutoff_at_s=cutoff_at_s,
    )
    stall = HostStall.from_config(cfg.sim.faults, controller.trajectory) if backend.kind == "sim" else None
    cycle_t: list[float] = []
    link_speed: list[float] = []
    force_task: asyncio.Task[None] | None = None
    remove_tap: Callable[[], None] | None = None
    try:
        async with backend:
            assert backend.link is not None
            remove_tap = rec.attach(backend.link)  # both directions, error frames
            take_force = _force_taker(backend, trace, rec)
            if not backend.push_force(take_force):
                force_task = asyncio.create_task(_read_force(backend, take_force))
            async with backend.actuator() as act:
                res = act.last
                for _ in range(50):  # a real-time start may lose the first feedbacks
                    if cycle_data_complete(res.timing.sync_s, res.sun, res.ring):
                        break
                    res = await act.cycle(0.0, 0.0)
                else:
                    raise TrialAborted("no complete cycle (SYNC and both FEEDBACKs) in the first 50 at start")
                try:  # after ENABLE, before the approach; the approach starts at the returned cycle
                    res = await arm_envelope(act, envelope, res)
                except ArmingFailed as exc:
                    raise TrialAborted(str(exc)) from None
                t_end: float | None = None
                t_start = t_clock = res.timing.sync_s
                prev_cycle = (res.cycle - 1) % CYCLE_MODULUS
                # Give up if contact never comes: planned contact time plus a margin.
                t_give_up = t_start + controller.trajectory.t_contact_s + 1.0
                tau = (0.0, 0.0)
                missing_sun = missing_ring = 0  # cycles in a row without the controller's FEEDBACK
                while True:
                    # This cycle's feedbacks are the measurements (a MotorFeedback has the
                    # three fields the control reads), None where one is missing (the cycle
                    # reports that as an event). Never the previous cycle's: the controller
                    # commands zero torque for a cycle without fresh data, the observer skips it.
                    sun, ring = res.sun, res.ring
                    t = res.timing.sync_s
                    complete = cycle_data_complete(t, sun, ring)
                    # The trial's own clock goes on through a lost SYNC (NaN time), so the
                    # record window and the give-up time still end the loop.
                    t_clock = t if complete else t_clock + spec.period_s
                    if complete and sun and ring and res.cycle == (prev_cycle + 1) % CYCLE_MODULUS:
                        est = observer.update(t, sun, ring, *tau)
                    else:
                        observer.gap()
                        est = observer.estimate_n
                    prev_cycle = res.cycle
                    tau = controller.update(t, sun, ring)  # (0, 0) for an incomplete cycle
                    # On-detection: zero torque from the cycle the observer first crossed its band.
                    # (With the cut-off the latch never fires: the controller cuts by itself.)
                    if on_detection and latch.update(t_clock, observer.detected, controller.t_contact_s):
                        tau = (0.0, 0.0)
                    n_cycles += 1
                    theta, omega = controller.link_angle_rad, controller.link_speed_rad_s
                    if complete:  # figures (contact speed) come only from cycles with data
                        cycle_t.append(t)
                        link_speed.append(omega)
                    # Written before the abort checks: the cycle that showed the fault is in the record.
                    rec.cycle(res, sun, ring, tau, theta, omega, est)  # queued; the writer process writes it
                    for ev in res.events:
                        name = type(ev).__name__
                        event_counts[name] = event_counts.get(name, 0) + 1
                        if name in ("DeadlineMissed", "LateCommand", "MissingFeedback", "NoSync"):
                            missed += 1
                        if name in ("ControllerFaulted", "BusOff"):
                            raise TrialAborted(_abort_sentence(ev, res.events, spec.period_s))
                    missing_sun = 0 if res.sun is not None else missing_sun + 1
                    missing_ring = 0 if res.ring is not None else missing_ring + 1
                    if missing_sun >= LOST_CONTROLLER_CYCLES or missing_ring >= LOST_CONTROLLER_CYCLES:
                        role = "sun" if missing_sun >= LOST_CONTROLLER_CYCLES else "ring"
                        raise TrialAborted(
                            f"{role} controller lost: no FEEDBACK for {LOST_CONTROLLER_CYCLES} cycles in a row"
                        )
                    crossed = limits.check(theta, omega)
                    if crossed is not None:
                        raise TrialAborted(crossed)
                    if t_end is None and trace.last_force_n() > CONTACT_THRESHOLD_N:
                        t_end = t_clock + e.record_after_contact_s
                    if t_end is not None and t_clock >= t_end - RECORD_END_TIE_S:
                        break
                    if t_end is None and t_clock > t_give_up:
                        raise TrialAborted(
                            "no contact: the force never rose above "
                            f"{CONTACT_THRESHOLD_N} N within 1 s of the planned contact"
                        )
                    # Let the force reader (a task, or the pushed samples' callback) and any
                    # subscriber task run: in lockstep the cycle itself never has to wait.
                    # Every few cycles is enough (it only sets when the record window ends)
                    # and keeps the loop's overhead down.
                    if n_cycles % YIELD_EVERY_CYCLES == 0:
                        await asyncio.sleep(0)
                    if stall is not None and stall.due(t - t_start):
                        await stall.stall(backend.link)  # an injected fault: no COMMAND meanwhile
                    res = await act.cycle(*tau)
                    zero_watch.observe(res.command)
            await _drain_force(trace, cycle_t[-1] if cycle_t else 0.0)
            if len(trace):
                t_dev = trace.device_times()
                trace.remap(backend.final_force_times(t_dev, trace.arrays()[0]))
    except TrialAborted as exc:
        status, reason = "aborted", str(exc)
        run.event("aborted", reason=reason)
    except (KeyboardInterrupt, asyncio.CancelledError):
        why = stop_signals.stop_reason()  # "terminated" after SIGTERM/SIGHUP, else "interrupted"
        run.event("aborted", reason=why)
        _finish(run, "aborted", why, None)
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

    rec.send_now()  # the cycles' records to the writer now: it writes them during the analysis
    try:
        # the first contact once, for the figures and for the reaction's
        t_contact = first_contact_s(*trace.arrays(), CONTACT_THRESHOLD_N)
        result = _analyse(
            cfg,
            spec,
            gamma,
            trace,
            observer,
            np.array(cycle_t),
            np.array(link_speed),
            run,
            status,
            reason,
            n_cycles,
            missed,
            event_counts,
            t_contact,
        )
        if backend.force is not None:
            result.prms = backend.force.stats.as_dict()
        _add_reaction(result, spec, latch, zero_watch, trace, run, t_contact)
    except BaseException as exc:
        # The motors are safe by now; the folder must still end in a final status.
        _finish(run, "failed", f"analysis failed: {type(exc).__name__}: {exc}", None)
        raise
    _finish(run, result.status, result.reason, result.as_dict())
    return result


def _abort_sentence(ev: Any, events: Sequence[Any] = (), period_s: float = math.nan) -> str:
    """The abort reason for a fault event, as a sentence that names the cause (not a repr).

    A fault seen in the same cycle as a skip over several cycles says so: the host itself
    was not running (a stall of its process), and the firmware's watchdog or lease did
    what it is for. Without that, "WATCHDOG" reads as a bus or controller problem."""
    if type(ev).__name__ == "BusOff":
        detail = "" if ev.description in ("", "bus-off") else f" ({ev.description})"
        return f"the CAN bus went bus-off{detail}: no frame gets through"
    faults = "|".join(f.name or str(int(f)) for f in type(ev.faults) if f & ev.faults) or "no fault bits"
    skipped = max((e.skipped for e in events if type(e).__name__ == "DeadlineMissed"), default=0)
    if skipped >= 2:
        stalled = f", {skipped * period_s * 1e3:.0f} ms" if period_s == period_s else ""
        return (
            f"{ev.role} controller faulted: {faults} (the host was not running for {skipped} cycles{stalled} "
            "just before: a stall of the host, and the firmware zeroed the torque)"
        )
    if faults == "WATCHDOG":
        # The bare name reads as "the host stopped"; often it did not: it answered every
        # SYNC, but too late (a loaded machine, a TCP transport such as sim serve's).
        return (
            f"{ev.role} controller faulted: WATCHDOG (no COMMAND for the current cycle within the watchdog time; "
            "a COMMAND that reaches it after the next SYNC is stale, so a host or transport slower than the "
            "period trips it)"
        )
    return f"{ev.role} controller faulted: {faults}"


def _add_reaction(
    result: TrialResult,
    spec: TrialSpec,
    latch: ReactionLatch,
    watch: ZeroCommandWatch,
    trace: ForceTrace,
    run: RunFolder,
    t_contact_s: float | None,
) -> None:
    """The reaction's figures into the result (and an event into the run folder);
    ``t_contact_s`` is the trace's first contact (:func:`first_contact_s`), s."""
    t, f = trace.arrays()
    cause = latch.cause if spec.reaction == "on-detection" else ("cutoff" if watch.sent_at_s is not None else None)
    rep = reaction_report(spec.reaction, cause, watch.sent_at_s, t_contact_s, t, f, result.peak_force_n)
    result.reaction, result.reaction_cause = rep.reaction, rep.cause
    result.reaction_delay_s = rep.delay_s
    result.force_at_reaction_n, result.share_of_peak_at_reaction = (
        rep.force_at_reaction_n,
        rep.share_of_peak_at_reaction,
    )
    if watch.sent_at_s is not None:
        run.event(
            "reaction",
            t_s=watch.sent_at_s,
            cycle=watch.cycle,
            cause=cause,
            delay_s=rep.delay_s,
            force_n=rep.force_at_reaction_n,
        )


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
    cfg: Config,
    spec: TrialSpec,
    gamma: float,
    trace: ForceTrace,
    observer: CollisionObserver,
    cycle_t: np.ndarray,
    link_speed: np.ndarray,
    run: RunFolder,
    status: str,
    reason: str | None,
    n_cycles: int,
    missed: int,
    event_counts: dict[str, int],
    t_c: float | None,
) -> TrialResult:
    """The trial's figures, each only where the data supports it.

    ``t_c`` is the trace's first contact (:func:`first_contact_s`, None: none), s.
    ``cycle_t``/``link_speed`` hold the complete control cycles only. A figure that a gap in
    the force stream (or a false detection, or missing cycles) leaves unsupported is NaN and
    named in ``flags`` with the reason; a trial whose contact, peak or contact speed was not
    measured is ``invalid``, never ``completed``.
    """
    t, f = trace.arrays()
    nan = math.nan
    peak = ttp = delay = f_det = share = v_c = m_peak = m_ttp = nan
    gaps = force_gaps(t, trace.device_times(), trace.seqs(), until_s=float(cycle_t[-1]) if len(cycle_t) else None)
    flags: dict[str, str] = {}
    if t_c is not None:
        peak, t_peak = peak_after(t, f, t_c)
        ttp = t_peak - t_c
        # Contact speed: the tip speed at the last (complete) cycle before first contact.
        i = int(np.searchsorted(cycle_t, t_c, side="right")) - 1
        if i >= 0:
            v_c = float(link_speed[i] * cfg.bench.link_length_m)
        rep = detection_report(observer.detected_at_s, t_c, t, f)  # type: ignore[arg-type]
        delay, f_det = rep.delay_s, rep.force_at_detection_n
        if math.isfinite(f_det) and peak > 0:
            share = f_det / peak
        if math.isfinite(v_c) and v_c > 0:
            m_peak, m_ttp = model_peak_force_n(cfg, spec.mode, gamma, v_c)
        above = np.flatnonzero(f > CONTACT_THRESHOLD_N)
        untrusted = t[(trace.statuses() & UNTRUSTED_STATUS) != 0]
        flags = validity_flags(
            TrialFigures(
                t_c,
                float(t[above[0]]),
                t_peak,
                observer.detected_at_s,
                float(cycle_t[i]) if i >= 0 else None,
                spec.period_s,
            ),
            gaps,
            [float(x) for x in untrusted],
        )
        # No figure from a gap: what a flag names is not reported.
        figures = {
            "peak_force_n": peak,
            "time_to_peak_s": ttp,
            "detection_delay_s": delay,
            "force_at_detection_n": f_det,
            "share_of_peak_at_detection": share,
            "contact_speed_m_s": v_c,
            "model_peak_force_n": m_peak,
            "model_time_to_peak_s": m_ttp,
        }
        for name in flags:
            if name in figures:
                figures[name] = nan
        peak, ttp, delay, f_det, share, v_c, m_peak, m_ttp = figures.values()
        run.event("contact", t_s=t_c, contact_speed_m_s=v_c)
        det = observer.detected_at_s
        if det is not None and det < t_c and "contact" not in flags:
            run.event("false_detection", t_s=det, before_contact_s=t_c - det)
        elif det is not None:
            run.event("detection", t_s=det, delay_s=delay, force_n=f_det)
        # The contact speed is the trial's input to the model (and to the study's comparison):
        # a trial without it is no data point either.
        decisive = [name for name in ("contact", "peak_force_n", "contact_speed_m_s") if name in flags]
        if status == "completed" and decisive:
            status, reason = "invalid", flags[decisive[0]]
        for name, why in flags.items():
            run.event("figure_flagged", figure=name, reason=why)
    elif status == "completed":
        lost = [g for g in gaps if g.significant]
        if lost:
            status, reason = "invalid", f"no contact seen on the PRMS, and {lost[0].describe()}"
        else:
            status, reason = "aborted", "no contact seen on the PRMS"
    return TrialResult(
        mode=spec.mode.value,
        gamma=gamma if spec.mode is Mode.DMA else None,
        period_s=spec.period_s,
        repeat=spec.repeat,
        status=status,
        reason=reason,
        peak_force_n=peak,
        time_to_peak_s=ttp,
        detection_delay_s=delay,
        force_at_detection_n=f_det,
        share_of_peak_at_detection=share,
        contact_speed_m_s=v_c,
        model_peak_force_n=m_peak,
        model_time_to_peak_s=m_ttp,
        cycles=n_cycles,
        missed_cycles=missed,
        run_dir=str(run.path),
        events=event_counts,
        flags=flags,
    )
