"""The timing harness behind ``dmadrive timing``: the real cycle loop against the simulated
controllers, and this machine's baselines measured in the same run.

The loop is the driver's own (:class:`~dmadrive.actuator.Actuator` over
:class:`~dmadrive.canbus.CanLink`); the simulated controllers run in their own process
over the bench pipe (``bench="process"``, as the simulated backend runs them in real
time) or in a thread of this one on python-can's ``virtual`` bus (``"thread"``). The
simulated bench is reached only through :mod:`dmadrive.backend`.

What it reports (:class:`TimingReport`; times s, on ``time.perf_counter``, which is
CLOCK_MONOTONIC and so shared by the host and the bench process):

- ``cycles``: cycles whose SYNC and both FEEDBACKs reached the host during the run;
- ``missed``: cycles whose COMMAND reached the controllers after the next SYNC, or
  never, counted once per cycle on the controllers' side (a cycle missing both FEEDBACKs,
  or its COMMAND, is one missed cycle);
- ``host_late``: of those, the cycles whose SYNC and both FEEDBACKs reached the host on
  time (by the feedback deadline, 0.6 period after the SYNC) and whose COMMAND still came
  after its deadline: the host's own lateness;
- ``bench_overruns``: ticks at which the simulated controllers' clock slipped (their
  thread woke too late: the machine's fault, not the host's);
- ``feedback_missing_cycles``: cycles in which the host missed one or both FEEDBACKs (once
  per cycle; ``events`` counts each MissingFeedback);
- ``latency_*``: from the last FEEDBACK of a cycle reaching the host to that cycle's
  COMMAND reaching the controllers;
- ``host_cpu_per_cycle_*``: CPU time of the host's thread per cycle
  (``time.thread_time`` around the cycle's work: the control step, the COMMAND, the frames
  handled while waiting; the waiting itself costs none);
- ``bus_load``: wire bits (stuffing included) of every frame over the run / bit rate;
- ``baseline_latency_*``: a bare echo round trip (send a frame, a Notifier-based
  responder echoes it) on the same kind of bus: a bench pipe to another process for
  ``process``, python-can ``virtual`` in this process for ``thread``;
- ``baseline_late_ticks``: ticks at which a bare precise timer thread woke more than half
  a period late, over the same duration and period (both baselines run under the loop's
  scheduling: SCHED_FIFO when it was granted to the loop);
- ``scheduling``: what the host loop and the bench got (SCHED_FIFO granted, or why not);
- ``verdict``: the issue's bounds checked on these figures, one line.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import time
import uuid
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import can

from . import backend, rt
from .actuator import Actuator, CycleResult
from .canbus import CanLink
from .config import Config
from .errors import UserError
from .quantiles import percentile
from .rt import fifo_scheduling, gc_paused

__all__ = [
    "BENCH_KINDS",
    "EVENT_EXPLANATIONS",
    "LoopRun",
    "TimingReport",
    "check_options",
    "check_rate",
    "echo_round_trips",
    "measure_timing",
    "percentile",
    "run_cycle_loop",
    "timer_late_ticks",
    "verdict",
]

#: where ``dmadrive timing`` runs the simulated controllers
BENCH_KINDS = ("process", "thread")

#: what each cycle event means, for the human output
EVENT_EXPLANATIONS = {
    "NoSync": "no SYNC by its deadline (the bench's clock slipped, or the frame is still queued)",
    "MissingFeedback": "a controller's FEEDBACK did not reach the host by the feedback deadline",
    "LateFeedback": "a FEEDBACK reported missing arrived later",
    "LateCommand": "the host sent its COMMAND after the next SYNC had reached it",
    "DeadlineMissed": "the host fell behind: newer cycles were queued, it skipped to the newest",
    "TxOverflow": "a transmit queue was full: the frame was dropped, the cycle went on",
    "BusErrorEvent": "an error frame, error-passive state or failed send",
    "BusOff": "the CAN controller went bus-off",
    "LimitClipped": "a torque was limited before the bus",
    "HeartbeatLost": "no heartbeat from a controller within its timeout",
    "StateChanged": "a controller's state changed (heartbeat)",
    "ControllerFaulted": "a controller reported a fault",
    "CurrentLimitExceeded": "a measured current above its limit",
    "VelocityLimitExceeded": "a measured speed above its limit: both torques zeroed",
}


@dataclass
class TimingReport:
    """What ``dmadrive timing`` reports (see the module docstring)."""

    cycles: int
    missed: int
    rate_hz: float
    latency_p50_s: float
    latency_p99_s: float
    latency_max_s: float
    bus_load: float
    baseline_latency_p99_s: float
    baseline_late_ticks: int
    period_s: float
    duration_s: float
    baseline_latency_p50_s: float
    bench_overruns: int
    scheduling: str
    gc_paused: bool
    events: dict[str, int]
    #: where the simulated controllers ran: "process" or "thread"
    bench: str = "process"
    host_late: int = 0
    feedback_missing_cycles: int = 0
    host_cpu_per_cycle_p50_s: float = math.nan
    host_cpu_per_cycle_p99_s: float = math.nan
    bench_scheduling: str = ""
    #: frames the host (``host``) and the bench (``bench``) could not send during the
    #: measured window: queue full
    tx_overflows: dict[str, int] = field(default_factory=dict)
    verdict: str = ""
    passed: bool = False

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class LoopRun:
    """The cycle loop's own figures (before the baselines are added)."""

    cycles: int
    missed: int
    duration_s: float
    latencies_s: list[float]
    bus_load: float
    bench_overruns: int
    scheduling: str
    events: dict[str, int]
    host_late: int = 0
    feedback_missing_cycles: int = 0
    cpu_per_cycle_s: list[float] = field(default_factory=list)
    bench_scheduling: str = ""
    tx_overflows: dict[str, int] = field(default_factory=dict)


# --------------------------------------------------------------------------- the loop


@dataclass
class _HostRun:
    """The host's side of a timing run, before the bench's log is matched to it."""

    results: list[CycleResult]
    cpu_s: list[float]
    t0_s: float
    t1_s: float
    bits: int
    scheduling: str
    tx_overflows: int


async def _cycle_loop(
    host_bus: can.BusABC, cfg: Config, period_s: float, duration_s: float, fifo: bool, gc_pause: bool, warmup_s: float
) -> _HostRun:
    results: list[CycleResult] = []
    cpu: list[float] = []
    two_pi_f = 2 * math.pi * 5.0  # a 5 Hz torque wave: the loop computes something
    thread_time = time.thread_time
    # SCHED_FIFO first: python-can's reader thread, started with the link, inherits it.
    with fifo_scheduling(enabled=fifo) as status:
        link = CanLink(host_bus, bitrate_bit_s=cfg.can.bitrate)
        act = Actuator.from_config(link, cfg, period_s=period_s)
        now = link.clock.now
        try:
            async with act:
                end = now() + warmup_s
                while now() < end:
                    await act.cycle(0.0, 0.0)
                with gc_paused(enabled=gc_pause):
                    stats = link.stats
                    bits0 = stats.bits_in + stats.bits_out
                    t0 = now()
                    t_end = t0 + duration_s
                    c0 = thread_time()
                    while (t := now()) < t_end:
                        tau = 0.01 * math.sin(two_pi_f * t)
                        results.append(await act.cycle(tau, -tau))
                        c1 = thread_time()
                        cpu.append(c1 - c0)
                        c0 = c1
                    t1 = now()
                bits1 = stats.bits_in + stats.bits_out
        finally:
            link.close()
    return _HostRun(results, cpu, t0, t1, bits1 - bits0, f"host: {status.message}", link.stats.tx_overflows)


def _match(results: list[CycleResult], log: list[Any]) -> list[tuple[Any, CycleResult | None]]:
    """Each record of the controllers' log (one per SYNC, chronological) with the host
    result of the same cycle counter whose FEEDBACKs came after that SYNC was sent (the
    counter wraps every 256 cycles, far longer than any delay), or None when the host had
    no complete cycle for it."""
    host = [r for r in results if r.timing.feedback_s == r.timing.feedback_s]
    out: list[tuple[Any, CycleResult | None]] = []
    j = 0
    for rec in log:
        while j < len(host) and host[j].timing.feedback_s < rec.sync_s:
            j += 1
        match = None
        for r in host[j : j + 4]:
            if r.cycle == rec.cycle:
                match = r
                break
        out.append((rec, match))
    return out


def _latencies(results: list[CycleResult], log: list[Any]) -> list[float]:
    """Last FEEDBACK at the host -> COMMAND at the controllers, per cycle (see _match)."""
    out: list[float] = []
    for rec, r in _match(results, log):
        if rec.received_s is not None and r is not None:
            out.append(rec.received_s - r.timing.feedback_s)
    return out


def _host_late(results: list[CycleResult], log: list[Any], period_s: float) -> int:
    """Missed cycles whose SYNC and both FEEDBACKs reached the host by the feedback
    deadline (0.6 period after the SYNC left the bench): the host's own lateness."""
    late = 0
    for rec, r in _match(results, log):
        if rec.on_time or r is None:
            continue
        t = r.timing
        if r.sun is None or r.ring is None or t.sync_s != t.sync_s:
            continue
        if t.feedback_s <= rec.sync_s + 0.6 * period_s and t.sync_s <= rec.sync_s + 0.6 * period_s:
            late += 1
    return late


def _loop_run(
    host: _HostRun,
    timing_log: Any,
    overruns: int,
    cfg: Config,
    period_s: float,
    bench_scheduling: str = "",
    bench_overflow_times: Sequence[float] = (),
) -> LoopRun:
    """The host's results matched with the bench's log of when each COMMAND arrived."""
    t0, t1, results = host.t0_s, host.t1_s, host.results
    # only those of the measured window (before it and after it the host is not reading)
    bench_tx_overflows = sum(t0 <= t < t1 for t in bench_overflow_times)
    log = [r for r in list(timing_log) if t0 <= r.sync_s < t1 - period_s]
    events: Counter[str] = Counter(type(e).__name__ for r in results for e in r.events)
    return LoopRun(
        cycles=sum(r.sun is not None and r.ring is not None for r in results),
        missed=sum(not r.on_time for r in log),
        duration_s=t1 - t0,
        latencies_s=_latencies(results, log),
        bus_load=host.bits / (cfg.can.bitrate * (t1 - t0)),
        bench_overruns=overruns,
        scheduling=host.scheduling,
        events=dict(events),
        host_late=_host_late(results, log, period_s),
        feedback_missing_cycles=sum((r.sun is None or r.ring is None) for r in results),
        cpu_per_cycle_s=host.cpu_s,
        bench_scheduling=bench_scheduling,
        tx_overflows={"host": host.tx_overflows, "bench": bench_tx_overflows},
    )


def run_cycle_loop(
    rate_hz: float,
    duration_s: float,
    *,
    cfg: Config | None = None,
    fifo: bool = True,
    gc_pause: bool = True,
    warmup_s: float = 0.3,
    bench: str = "process",
) -> LoopRun:
    """The cycle loop alone against the simulated controllers (no baselines).

    ``bench="process"`` (default) runs the bench in its own process, as the simulated
    backend does in real time: the controllers keep their clock like devices across a
    wire. ``bench="thread"`` runs it on a thread of this process, on python-can's
    ``virtual`` bus; there the bench's clock and the host's loop share one interpreter
    lock, which on a loaded two-core machine costs both. ``fifo``: request SCHED_FIFO
    for the loop (granted or not, ``scheduling`` says which).
    """
    check_options(rate_hz, duration_s, bench)
    period_s = 1.0 / rate_hz
    cfg = (cfg or Config()).model_copy(deep=True)
    cfg.experiment.period_ms = period_s * 1e3
    if bench == "thread":
        with backend.simulated_controllers_bus(cfg, period_s) as (host_bus, runner):
            host = rt.run(_cycle_loop(host_bus, cfg, period_s, duration_s, fifo, gc_pause, warmup_s))
            if runner.error is not None:
                raise RuntimeError(f"the simulated bench failed: {runner.error!r}")
            return _loop_run(
                host,
                runner.core.timing_log,
                runner.overruns,
                cfg,
                period_s,
                "bench: a thread of the host process",
                list(runner.tx_overflow_times),
            )
    with backend.simulated_bench_process(cfg) as (host_bus, bench_process):
        host = rt.run(_cycle_loop(host_bus, cfg, period_s, duration_s, fifo, gc_pause, warmup_s))
    report = bench_process.final_report
    if report is None or report.error is not None:
        raise RuntimeError(f"the simulated bench failed: {report.error if report else 'it ended without its report'}")
    return _loop_run(
        host, report.timing_log, report.overruns, cfg, period_s, report.scheduling, report.tx_overflow_times
    )


# --------------------------------------------------------------------------- baselines


def timer_late_ticks(period_s: float, duration_s: float) -> int:
    """Ticks at which a bare precise timer thread (the bench runner's own timer, doing
    nothing else) woke more than half a period late over ``duration_s``."""
    late = 0

    def run() -> None:
        nonlocal late
        start = time.perf_counter()
        tick = start + period_s
        end = start + duration_s
        while tick < end:
            backend.precise_wait_until(tick)
            lag = time.perf_counter() - tick
            if lag > 0.5 * period_s:
                late += 1
            tick += period_s
            if time.perf_counter() > tick:  # a pause: skip the lost ticks, as the runner does
                tick += (int((time.perf_counter() - tick) // period_s) + 1) * period_s

    t = threading.Thread(target=run, name="dmadrive-baseline-timer", daemon=True)
    t.start()
    t.join()
    return late


def _echo_responder(sock: Any) -> None:
    """Child process of the ``process`` echo baseline: a Notifier-based responder on the
    far end of a bench pipe, until the pipe closes."""
    bus = backend.bench_pipe_bus(sock)
    echo = _Echo(bus)
    notifier = can.Notifier(bus, [echo], timeout=0.05)
    echo.done.wait()
    notifier.stop()
    bus.shutdown()


class _Echo(can.Listener):
    """Answers every frame with the next id; ``done`` is set when the bus fails (the
    parent closed the pipe)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.done = threading.Event()

    def on_message_received(self, msg: can.Message) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=msg.arbitration_id + 1, data=msg.data, is_extended_id=False))
        except can.CanOperationError as exc:
            if exc.error_code is None:  # not a full pipe (which loses the echo, like a bus)
                raise

    def on_error(self, exc: Exception) -> None:
        self.done.set()


@contextlib.contextmanager
def _echo_pair(bench: str) -> Iterator[can.BusABC]:
    """The host's end of a bus with a Notifier-based echo responder on the other end, of
    the same kind as the timing loop's bench: python-can ``virtual`` in this process
    (``thread``), or a bench pipe to another process (``process``)."""
    if bench == "thread":
        channel = f"dmadrive-echo-{uuid.uuid4().hex[:8]}"
        host = can.Bus(interface="virtual", channel=channel)
        responder = can.Bus(interface="virtual", channel=channel)
        notifier = can.Notifier(responder, [_Echo(responder)], timeout=0.05)
        try:
            yield host
        finally:
            notifier.stop()
            host.shutdown()
            responder.shutdown()
        return
    import multiprocessing as mp
    import socket

    host_sock, child_sock = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    proc = mp.get_context("spawn").Process(
        target=_echo_responder, args=(child_sock,), name="dmadrive-echo", daemon=True
    )
    # Deaf to Ctrl-C (an ignored signal stays ignored across exec): this process stops it.
    in_main = threading.current_thread() is threading.main_thread()
    old_handler = signal.signal(signal.SIGINT, signal.SIG_IGN) if in_main else None
    try:
        proc.start()
    finally:
        if in_main:
            signal.signal(signal.SIGINT, old_handler)
    child_sock.close()
    host = backend.bench_pipe_bus(host_sock)
    try:
        # Wait for the responder to answer once: a spawned interpreter takes a while.
        probe = can.Message(arbitration_id=0x7E0, data=b"", is_extended_id=False)
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            with contextlib.suppress(can.CanOperationError):  # a full pipe: try again
                host.send(probe, timeout=0.2)
            if host.recv(timeout=0.2) is not None:
                break
        while host.recv(timeout=0.05) is not None:  # late answers to the probes
            pass
        yield host
    finally:
        host.shutdown()
        proc.join(5.0)
        if proc.is_alive():
            proc.kill()


def echo_round_trips(period_s: float, count: int, bench: str = "thread") -> list[float]:
    """Round trips of a bare python-can echo on the same kind of bus as the timing loop's
    (see :func:`_echo_pair`): send a frame, a Notifier-based responder sends it back; one
    per period. Seconds."""
    frame = can.Message(arbitration_id=0x020, data=bytes(5), is_extended_id=False)
    rtts: list[float] = []
    with _echo_pair(bench) as host:
        next_t = time.perf_counter()
        for _ in range(count):
            next_t += period_s
            t0 = time.perf_counter()
            try:
                host.send(frame, timeout=0.5)
            except can.CanOperationError:
                continue  # a full pipe: no round trip this period
            reply = host.recv(timeout=0.5)
            if reply is not None:
                rtts.append(time.perf_counter() - t0)
            pause = next_t - time.perf_counter()
            if pause > 0:
                time.sleep(pause)
    return rtts


# --------------------------------------------------------------------------- options and verdict


def check_options(rate_hz: float, duration_s: float, bench: str = "process") -> None:
    """The timing options, each refused with its name."""
    check_rate(rate_hz, duration_s)
    if bench not in BENCH_KINDS:
        raise UserError(f"--bench: must be one of {', '.join(BENCH_KINDS)}, got {bench!r}")


def check_rate(rate_hz: float, duration_s: float) -> None:
    if not (math.isfinite(rate_hz) and 50.0 <= rate_hz <= 4000.0):
        raise UserError(f"--rate: must be in [50, 4000] Hz, got {rate_hz:g}")
    if not (math.isfinite(duration_s) and 0 < duration_s <= 3600):
        raise UserError(f"--duration: must be in (0, 3600] s, got {duration_s:g}")


def verdict(r: TimingReport) -> tuple[bool, str]:
    """The issue's bounds on one report (issue 9, "Figures to reach"): ``host_late`` <= 3 ×
    the bare timer's late ticks + 10; p99 latency <= 2 × the echo baseline's p99; bus load
    under 50 % (80 % above 1.5 kHz). Returns (all held, one line)."""
    late_bound = 3 * r.baseline_late_ticks + 10
    load_bound = 0.8 if r.rate_hz > 1500 or r.period_s < 1 / 1500 else 0.5
    ok_late = r.host_late <= late_bound
    checks = [(ok_late, f"host_late {r.host_late} {'<=' if ok_late else '>'} {late_bound}")]
    p99, base = r.latency_p99_s, r.baseline_latency_p99_s
    if p99 == p99 and base == base and base > 0:
        ok = p99 <= 2 * base
        checks.append((ok, f"latency p99 {p99 / base:.2f} x echo {'<=' if ok else '>'} 2"))
    else:
        checks.append((False, "latency p99 not measured"))
    ok_load = r.bus_load < load_bound
    checks.append((ok_load, f"bus load {r.bus_load * 100:.0f} % {'<' if ok_load else '>='} {load_bound * 100:.0f} %"))
    passed = all(ok for ok, _ in checks)
    return passed, ("PASS: " if passed else "FAIL: ") + "; ".join(text for _, text in checks)


def measure_timing(
    rate_hz: float,
    duration_s: float,
    *,
    cfg: Config | None = None,
    fifo: bool = True,
    gc_pause: bool = True,
    echo_count: int | None = None,
    bench: str = "process",
) -> TimingReport:
    """The cycle loop, then both baselines, in this process (see the module docstring)."""
    run = run_cycle_loop(rate_hz, duration_s, cfg=cfg, fifo=fifo, gc_pause=gc_pause, bench=bench)
    period_s = 1.0 / rate_hz
    n_echo = echo_count if echo_count is not None else max(200, min(5000, int(rate_hz * min(duration_s, 3.0))))
    # The baselines under the loop's scheduling (the timer thread and the echo responder
    # inherit it), so that the verdict compares like with like.
    with fifo_scheduling(enabled=fifo):
        late_ticks = timer_late_ticks(period_s, duration_s)
        rtts = echo_round_trips(period_s, n_echo, bench)
    lat = run.latencies_s
    report = TimingReport(
        cycles=run.cycles,
        missed=run.missed,
        rate_hz=run.cycles / run.duration_s,
        latency_p50_s=percentile(lat, 0.5),
        latency_p99_s=percentile(lat, 0.99),
        latency_max_s=max(lat) if lat else math.nan,
        bus_load=run.bus_load,
        baseline_latency_p99_s=percentile(rtts, 0.99),
        baseline_late_ticks=late_ticks,
        period_s=period_s,
        duration_s=run.duration_s,
        baseline_latency_p50_s=percentile(rtts, 0.5),
        bench_overruns=run.bench_overruns,
        scheduling=run.scheduling,
        gc_paused=gc_pause,
        events=run.events,
        bench=bench,
        host_late=run.host_late,
        feedback_missing_cycles=run.feedback_missing_cycles,
        host_cpu_per_cycle_p50_s=percentile(run.cpu_per_cycle_s, 0.5),
        host_cpu_per_cycle_p99_s=percentile(run.cpu_per_cycle_s, 0.99),
        bench_scheduling=run.bench_scheduling,
        tx_overflows=run.tx_overflows,
    )
    report.passed, report.verdict = verdict(report)
    return report


def human_lines(report: TimingReport, bitrate_bit_s: int) -> list[str]:
    """The report for people: figures, what the event names mean, the verdict."""
    us = 1e6
    r = report
    lines = [
        f"cycles            {r.cycles} in {r.duration_s:.2f} s ({r.rate_hz:.1f} Hz)",
        f"missed            {r.missed} cycles (COMMAND after the next SYNC, or never; once per cycle)",
        f"  host_late       {r.host_late}   (SYNC and both FEEDBACKs on time, COMMAND after its deadline)",
        f"  bench_overruns  {r.bench_overruns}   (ticks at which the simulated controllers' clock slipped)",
        f"  feedback gaps   {r.feedback_missing_cycles} cycles with a FEEDBACK missing at the host",
        f"baseline          bare timer late {r.baseline_late_ticks} ticks; "
        f"echo p50 {r.baseline_latency_p50_s * us:.0f} µs  p99 {r.baseline_latency_p99_s * us:.0f} µs",
        f"latency           p50 {r.latency_p50_s * us:.0f} µs  p99 {r.latency_p99_s * us:.0f} µs  "
        f"max {r.latency_max_s * us:.0f} µs  (last FEEDBACK at the host -> COMMAND at the controllers)",
        f"host cpu / cycle  p50 {r.host_cpu_per_cycle_p50_s * us:.0f} µs  "
        f"p99 {r.host_cpu_per_cycle_p99_s * us:.0f} µs  (time.thread_time of the loop's thread)",
        f"bus load          {r.bus_load * 100:.1f} % of {bitrate_bit_s / 1e6:g} Mbit/s",
        f"scheduling        {r.scheduling}",
        f"                  {r.bench_scheduling}",
        f"gc                {'paused' if r.gc_paused else 'running'} in the loop",
    ]
    overflows = {k: v for k, v in r.tx_overflows.items() if v}
    if overflows:
        lines.append(
            "tx overflows      "
            + ", ".join(f"{k} {v}" for k, v in sorted(overflows.items()))
            + " (a full transmit queue: frames dropped, never waited for)"
        )
    if r.events:
        lines.append("events")
        for name, count in sorted(r.events.items()):
            lines.append(f"  {name:<22s}{count:6d}  {EVENT_EXPLANATIONS.get(name, '')}".rstrip())
    lines.append(f"verdict           {r.verdict}")
    return lines
