"""Cycle timing of the host driver against the simulated controllers (issue 3, §5).

Runs the real cycle loop (Actuator over CanLink against the simulated controllers: by
default in their own process over the bench pipe, as the simulated backend runs them;
``--bench thread`` puts them on a thread of this process on python-can's ``virtual`` bus)
and, in the same run, the two baselines of this machine: a bare python-can echo round trip
and a bare precise timer thread. Prints the figures against the targets:

    1 kHz for 10 s: cycles >= 9 900; missed <= 3 x baseline_late_ticks + 10;
                    latency_p99 <= 2 x baseline echo p99; bus load < 50 % of 1 Mbit/s
    2 kHz: reported.

Then what the two real-time helpers buy, measured on the same loop at 1 kHz:
- garbage collection paused (``rt.gc_paused``) against running, with a heap of live
  objects such as a lab process carries (numpy, plotting, recorded runs);
- SCHED_FIFO (``rt.fifo_scheduling``) against the normal scheduler, where permitted.

Usage: python scripts/benchmarks/cycle_timing.py [--duration 10] [--bench process|thread] [--skip-extras]
"""

from __future__ import annotations

import argparse
import gc
import sys
import time

from dmadrive.cli.bus import LoopRun, TimingReport, measure_timing, percentile, run_cycle_loop
from dmadrive.rt import request_fifo

US = 1e6


def show(report: TimingReport, rate_hz: float) -> None:
    r = report
    print(f"--- {rate_hz:g} Hz, {r.duration_s:.1f} s  ({r.scheduling}; gc {'paused' if r.gc_paused else 'on'})")
    print(
        f"cycles {r.cycles}  rate {r.rate_hz:.1f} Hz  missed {r.missed}  "
        f"baseline_late_ticks {r.baseline_late_ticks}  bench_overruns {r.bench_overruns}"
    )
    print(
        f"latency p50 {r.latency_p50_s * US:.0f} µs  p99 {r.latency_p99_s * US:.0f} µs  "
        f"max {r.latency_max_s * US:.0f} µs;"
        f"  baseline echo p50 {r.baseline_latency_p50_s * US:.0f} µs  p99 {r.baseline_latency_p99_s * US:.0f} µs"
    )
    print(f"bus load {r.bus_load * 100:.1f} %")
    if r.events:
        print("events " + ", ".join(f"{k} {v}" for k, v in sorted(r.events.items())))


def targets(r: TimingReport, duration_s: float) -> bool:
    expected = 9900 * duration_s / 10.0
    checks = [
        (f"cycles >= {expected:.0f}", r.cycles >= expected, f"{r.cycles}"),
        (
            f"missed <= 3 x {r.baseline_late_ticks} + 10 = {3 * r.baseline_late_ticks + 10}",
            r.missed <= 3 * r.baseline_late_ticks + 10,
            f"{r.missed}",
        ),
        (
            f"latency_p99 <= 2 x {r.baseline_latency_p99_s * US:.0f} µs",
            r.latency_p99_s <= 2 * r.baseline_latency_p99_s,
            f"{r.latency_p99_s * US:.0f} µs ({r.latency_p99_s / r.baseline_latency_p99_s:.2f} x)",
        ),
        ("bus load < 50 %", r.bus_load < 0.5, f"{r.bus_load * 100:.1f} %"),
    ]
    ok = True
    for name, passed, value in checks:
        print(f"  [{'ok' if passed else 'MISS'}] {name}: {value}")
        ok &= passed
    return ok


def loop_line(name: str, run: LoopRun) -> str:
    lat = run.latencies_s
    return (
        f"  {name:<28s} cycles {run.cycles:6d}  missed {run.missed:5d}  latency p50 {percentile(lat, 0.5) * US:5.0f}"
        f"  p99 {percentile(lat, 0.99) * US:6.0f}  max {max(lat) * US:7.0f} µs"
    )


def gc_effect(duration_s: float, bench: str) -> None:
    print("--- what keeping gc out of the loop buys (1 kHz, 300 000 live objects, each setting run twice)")
    ballast = [{"sample": i, "tags": [i]} for i in range(150_000)]  # a lab process's heap
    gc.collect()
    t0 = time.perf_counter()
    gc.collect()
    pause_s = time.perf_counter() - t0
    print(
        f"  a full collection of this heap pauses the interpreter {pause_s * 1e3:.1f} ms (once per period it lands in)"
    )
    try:
        for _ in range(2):
            print(loop_line("gc running", run_cycle_loop(1000, duration_s, gc_pause=False, bench=bench)))
            print(loop_line("gc paused (rt.gc_paused)", run_cycle_loop(1000, duration_s, gc_pause=True, bench=bench)))
    finally:
        del ballast


def fifo_effect(duration_s: float, bench: str) -> None:
    print("--- what SCHED_FIFO buys (1 kHz, host loop and python-can reader at priority 40)")
    probe = request_fifo()
    if probe.granted:
        import os

        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    else:
        print(f"  not measurable here: {probe.message}")
        return
    for _ in range(2):
        print(loop_line("normal scheduler", run_cycle_loop(1000, duration_s, fifo=False, bench=bench)))
        print(loop_line("SCHED_FIFO", run_cycle_loop(1000, duration_s, fifo=True, bench=bench)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per loop run (targets are for 10)")
    ap.add_argument("--skip-extras", action="store_true", help="only the 1 and 2 kHz reports")
    ap.add_argument(
        "--bench", choices=["process", "thread"], default="process", help="where the simulated controllers run"
    )
    args = ap.parse_args()
    print(f"simulated controllers: {args.bench}")
    r1 = measure_timing(1000, args.duration, bench=args.bench)
    show(r1, 1000)
    ok = targets(r1, args.duration)
    r2 = measure_timing(2000, args.duration, bench=args.bench)
    show(r2, 2000)
    if not args.skip_extras:
        extra = min(args.duration, 5.0)
        gc_effect(extra, args.bench)
        fifo_effect(extra, args.bench)
    print("1 kHz targets: " + ("all met" if ok else "NOT all met"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
