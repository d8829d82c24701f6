"""What one control cycle costs the host: Python calls and CPU time, in a lockstep trial.

Runs complete lockstep trials (approach, passive impact, recording) and prints

- Python calls per cycle (cProfile's total calls / cycles), for the whole stack and for
  the host alone (the profiler is switched off while the simulated bench runs);
- host CPU time per cycle, median and p90 (thread CPU time from one bench tick to the
  next, minus the CPU time spent inside the bench in between), and the bench's own;
- the whole stack in x real time against the bench alone, both measured in this run by
  ``lockstep.py``'s functions, and their ratio.

In lockstep the bench runs inside the host's ``recv`` (same thread, same event loop), so a
tick-to-tick interval is one cycle of host work plus one cycle of bench work (the force samples
the host parses inside the bench's tick, as the bench produces them, count as the host's). The timing
wrappers around the bench's entry points cost a few µs per cycle of their own, counted on
the host's side (so the host figure is a slight overestimate; compare runs, not absolutes). Targets of
issue 9: host CPU per cycle median <= 100 µs; whole stack >= 5x real time (aim 10x).

    python scripts/benchmarks/cycle_cost.py [--mode sda-sun] [--period-ms 1] [--repeats 5] [--top 25] [--by-module 20]
        [--spikes]

``--spikes`` runs the trials once more with the usual suspects of a slow cycle marked (the
recorder writing its backlog in the cycle, the link sizing frames for the bus load, a bus-state
poll, a garbage collection) and prints how often each ran, its cycles' median and its share of
the slowest 10 %.
"""

from __future__ import annotations

import argparse
import asyncio
import cProfile
import pstats
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from dmadrive.backend import SimBackend
from dmadrive.config import Config
from dmadrive.experiments import TrialSpec, run_trial
from dmadrive.model import Mode
from sim_backend.core import BenchCore

sys.path.insert(0, str(Path(__file__).resolve().parent))
import lockstep

#: the BenchCore entry points through which the host's recv/send run the bench
_BENCH_ENTRIES = ("tick", "deliver", "due_late_frames", "poll")


@contextmanager
def _bench_wrapped(before: Callable[[str], None], after: Callable[[str], None]) -> Iterator[None]:
    """Call ``before(name)`` / ``after(name)`` around every bench entry while inside.

    The host's own work that runs inside a bench entry is handed back to the host: the
    force samples a lockstep backend parses as the bench produces them
    (``Backend.push_force``) get ``after("host")`` before and ``before("host")`` after."""
    originals = {name: getattr(BenchCore, name) for name in _BENCH_ENTRIES}
    push_force = getattr(SimBackend, "push_force", None)

    def hooked_push_force(self: SimBackend, consumer: Callable[..., None]) -> bool:
        assert push_force is not None
        pushed = bool(push_force(self, consumer))
        if pushed:
            sink = self.bench.prms_sink
            on_bytes = sink.on_bytes

            def host_side(data: bytes) -> None:
                after("host")
                try:
                    on_bytes(data)
                finally:
                    before("host")

            sink.on_bytes = host_side
        return pushed

    def wrap(name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def wrapped(self: BenchCore, *args: Any, **kwargs: Any) -> Any:
            before(name)
            try:
                return fn(self, *args, **kwargs)
            finally:
                after(name)

        return wrapped

    for name, fn in originals.items():
        setattr(BenchCore, name, wrap(name, fn))
    if push_force is not None:
        SimBackend.push_force = hooked_push_force  # type: ignore[method-assign]
    try:
        yield
    finally:
        for name, fn in originals.items():
            setattr(BenchCore, name, fn)
        if push_force is not None:
            SimBackend.push_force = push_force  # type: ignore[method-assign]


def _trial(spec: TrialSpec, out: Path) -> int:
    res = asyncio.run(run_trial(Config(), spec, out))
    if res.status != "completed":
        raise SystemExit(f"error: trial {spec.name} did not complete: {res.reason}")
    return res.cycles


def calls_per_cycle(spec: TrialSpec, out: Path) -> tuple[float, float, pstats.Stats, int]:
    """(whole stack, host alone) Python calls per cycle, the host-only profile, its cycles."""
    whole = cProfile.Profile()
    whole.enable()
    cycles = _trial(spec, out)
    whole.disable()
    total_whole = pstats.Stats(whole).total_calls  # type: ignore[attr-defined]

    host = cProfile.Profile()
    depth = [0]  # bench entries nest (tick inside nothing, but be safe)

    def off(_: str) -> None:
        if depth[0] == 0:
            host.disable()
        depth[0] += 1

    def on(_: str) -> None:
        depth[0] -= 1
        if depth[0] == 0:
            host.enable()

    with _bench_wrapped(off, on):
        host.enable()
        cycles_h = _trial(spec, out)
        host.disable()
    host_stats = pstats.Stats(host)
    # The wrappers' own calls (entered before the profiler goes off) are not the host's.
    here = str(Path(__file__).resolve())
    ours = sum(v[1] for k, v in host_stats.stats.items() if k[0] == here)  # type: ignore[attr-defined]
    for key in [k for k in host_stats.stats if k[0] == here]:  # type: ignore[attr-defined]
        del host_stats.stats[key]  # type: ignore[attr-defined]
    host_calls = host_stats.total_calls - ours  # type: ignore[attr-defined]
    return total_whole / cycles, host_calls / cycles_h, host_stats, cycles_h


class _CycleClock:
    """Splits thread CPU time into host and bench shares, one pair per tick-to-tick interval."""

    def __init__(self) -> None:
        self.clock = time.thread_time
        self.host_s: list[float] = []
        self.bench_s: list[float] = []
        self._depth = 0
        self._entered = 0.0
        self._in_bench = 0.0
        self._tick_at: float | None = None
        self._bench_at_tick = 0.0

    def before(self, name: str) -> None:
        now = self.clock()
        if name == "tick":
            if self._tick_at is not None:
                bench = self._in_bench - self._bench_at_tick
                self.host_s.append(now - self._tick_at - bench)
                self.bench_s.append(bench)
            self._tick_at, self._bench_at_tick = now, self._in_bench
        if self._depth == 0:
            self._entered = now
        self._depth += 1

    def after(self, _: str) -> None:
        self._depth -= 1
        if self._depth == 0:
            self._in_bench += self.clock() - self._entered


def cpu_per_cycle(spec: TrialSpec, out: Path, repeats: int) -> tuple[list[float], list[float]]:
    """Per-cycle host and bench CPU time (s), pooled over ``repeats`` trials."""
    host_s: list[float] = []
    bench_s: list[float] = []
    for _ in range(repeats):
        cc = _CycleClock()
        with _bench_wrapped(cc.before, cc.after):
            _trial(spec, out)
        host_s += cc.host_s
        bench_s += cc.bench_s
    return host_s, bench_s


#: what may run inside a cycle besides the cycle itself: (tag, module, class, method); a
#: method the code at hand does not have is left out (the recorder's in-cycle catch-up is
#: gone since its writer became a process, which gets its records in batches)
_SPIKE_SUSPECTS = (
    ("recorder catch-up", "dmadrive.recording", "TrialRecorder", "_catch_up"),
    ("recorder batch sent", "dmadrive.recording", "TrialRecorder", "_send"),
    ("bus-load sizing", "dmadrive.canbus", "LinkStats", "settle"),
    ("bus-state poll", "dmadrive.canbus", "CanLink", "poll_state"),
)


@contextmanager
def _tagged(tags: set[str]) -> Iterator[None]:
    """Add a suspect's tag to ``tags`` whenever it runs (and ``gc<generation>`` for a
    collection) while inside."""
    import gc
    import importlib

    originals = []
    for tag, module, cls_name, name in _SPIKE_SUSPECTS:
        cls = getattr(importlib.import_module(module), cls_name)
        fn = getattr(cls, name, None)
        if fn is None:
            continue
        originals.append((cls, name, fn))

        def wrapped(*args: Any, _fn: Any = fn, _tag: str = tag, **kwargs: Any) -> Any:
            tags.add(_tag)
            return _fn(*args, **kwargs)

        setattr(cls, name, wrapped)

    def on_gc(phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            tags.add(f"gc{info['generation']}")

    gc.callbacks.append(on_gc)
    try:
        yield
    finally:
        gc.callbacks.remove(on_gc)
        for cls, name, fn in originals:
            setattr(cls, name, fn)


def _spiky_trial(spec: TrialSpec, out: Path, tags: set[str]) -> tuple[list[float], list[frozenset[str]]]:
    cc = _CycleClock()
    marks: list[frozenset[str]] = []

    def mark(name: str) -> None:
        if name == "tick" and cc._tick_at is not None:  # one cycle ends: what ran in it
            marks.append(frozenset(tags))
            tags.clear()
        cc.before(name)

    tags.clear()
    with _tagged(tags), _bench_wrapped(mark, cc.after):
        _trial(spec, out)
    return cc.host_s, marks[: len(cc.host_s)]


def spikes(spec: TrialSpec, out: Path, repeats: int) -> tuple[list[float], list[frozenset[str]]]:
    """Per-cycle host CPU (s) and what ran in that cycle (see :data:`_SPIKE_SUSPECTS`)."""
    host_s: list[float] = []
    tagged: list[frozenset[str]] = []
    for _ in range(repeats):
        h, marks = _spiky_trial(spec, out, set())
        host_s += h
        tagged += marks
    return host_s, tagged


def print_spikes(host_s: list[float], tagged: list[frozenset[str]]) -> None:
    """What the slowest 10 % of the cycles had in them, against all cycles."""
    p90 = _p(host_s, 0.9)
    tail = [i for i, h in enumerate(host_s) if h > p90]
    print(f"\nthe slowest 10 % (host CPU > p90 = {p90 * 1e6:.0f} µs, {len(tail)} cycles): what ran in them")
    names = sorted({t for ts in tagged for t in ts})
    for name in [*names, "(none of these)"]:
        has = [i for i, ts in enumerate(tagged) if (name in ts if name != "(none of these)" else not ts)]
        if not has:
            continue
        in_tail = len(set(tail) & set(has))
        med = statistics.median(host_s[i] for i in has) * 1e6
        print(
            f"  {name:18s} in {len(has) / len(host_s) * 100:5.1f} % of cycles, median {med:7.1f} µs; "
            f"{in_tail / len(tail) * 100:5.1f} % of the slowest 10 %"
        )


def by_module(stats: pstats.Stats, cycles_hint: float) -> list[tuple[str, float, float]]:
    """(module, calls per cycle, share of own time) of a profile, largest share first.

    C functions (builtins, methods of C types) are counted where they are defined, not
    where they are called from, so they form rows of their own."""
    rows: dict[str, list[float]] = {}
    total = 0.0
    for (filename, _, name), (_, ncalls, tottime, _, _) in stats.stats.items():  # type: ignore[attr-defined]
        parts = Path(filename).parts
        if filename == "~":
            key = "(C) " + name.split(" of ")[-1].strip("<>'{}").split("'")[0]
        elif "asyncio" in parts:
            key = "asyncio"
        elif "site-packages" in parts:
            key = parts[parts.index("site-packages") + 1]
        elif "dmadrive" in parts or "sim_backend" in parts:
            root = "dmadrive" if "dmadrive" in parts else "sim_backend"
            key = "/".join(parts[len(parts) - 1 - parts[::-1].index(root) :])
        else:
            key = Path(filename).name
        row = rows.setdefault(key, [0.0, 0.0])
        row[0] += ncalls
        row[1] += tottime
        total += tottime
    out = [(k, n / cycles_hint, t / total) for k, (n, t) in rows.items()]
    return sorted(out, key=lambda r: -r[2])


def _p(values: list[float], q: float) -> float:
    return statistics.quantiles(values, n=100, method="inclusive")[round(q * 100) - 1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", default="sda-sun", choices=[m.value for m in Mode])
    ap.add_argument("--gamma", type=float, default=0.2, help="DMA only")
    ap.add_argument("--period-ms", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--top", type=int, default=0, help="print the host profile's top N functions by own time")
    ap.add_argument(
        "--by-module", type=int, default=0, metavar="N", help="print the host profile's N largest modules by own time"
    )
    ap.add_argument(
        "--spikes",
        action="store_true",
        help="also say what ran in the slowest 10 %% of the cycles (recorder catch-up, bus-load sizing, "
        "bus-state polls, gc), from extra trials",
    )
    args = ap.parse_args()
    mode = Mode(args.mode)
    gamma = args.gamma if mode is Mode.DMA else None
    period_s = args.period_ms * 1e-3
    spec = TrialSpec(mode, gamma, period_s)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        _trial(spec, out)  # warm up: imports, caches, first-call costs
        whole_calls, host_calls, host_stats, host_cycles = calls_per_cycle(spec, out)
        host_s, bench_s = cpu_per_cycle(spec, out, args.repeats)
        spiky = spikes(spec, out, args.repeats) if args.spikes else None
    base = statistics.median(lockstep.bench_alone(args.repeats, period_s=period_s, mode=mode))
    stack = statistics.median(lockstep.whole_stack(args.repeats, mode, gamma, period_s=period_s))

    host_med, host_p90 = statistics.median(host_s) * 1e6, _p(host_s, 0.9) * 1e6
    print(f"{spec.name}, {len(host_s)} cycles over {args.repeats} trials")
    print(
        f"Python calls per cycle: whole stack {whole_calls:7.1f}, host alone {host_calls:7.1f}, "
        f"bench {whole_calls - host_calls:7.1f}"
    )
    print(
        f"host CPU per cycle:  median {host_med:6.1f} µs, p90 {host_p90:6.1f} µs   "
        f"target median <= 100 µs: {'met' if host_med <= 100 else 'NOT met'}"
    )
    print(
        f"bench CPU per cycle: median {statistics.median(bench_s) * 1e6:6.1f} µs, p90 {_p(bench_s, 0.9) * 1e6:6.1f} µs"
    )
    print(
        f"whole stack {stack:5.1f}x real time, bench alone {base:5.1f}x: {stack / base:.2f} of the bench alone   "
        f"target >= 5x: {'met' if stack >= 5 else 'NOT met'}"
    )
    if spiky is not None:
        print_spikes(*spiky)
    if args.by_module:
        print("\nhost alone, by module (cProfile): calls per cycle, share of the host's own time")
        for key, calls, share in by_module(host_stats, host_cycles)[: args.by_module]:
            print(f"  {key:40s} {calls:7.1f} {share * 100:5.1f} %")
    if args.top:
        print(f"\nhost alone, top {args.top} by own time (cProfile):")
        host_stats.sort_stats("tottime").print_stats(args.top)


if __name__ == "__main__":
    main()
