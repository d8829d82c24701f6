"""What one control period costs the simulated bench (plant, controllers, PRMS frames), in CPU.

Three figures, each the median over ``--repeats`` runs of the per-cycle thread CPU time:

- ``idle``: the bench ticked alone (what ``lockstep.py`` calls the bench alone: the plant at
  rest, the controllers not enabled), 1000 ticks of the DMA bench;
- ``driven``: the bench with a scripted host in the same thread: both controllers enabled,
  one COMMAND a cycle that drives the link into the target at ~0.4 m/s and then lets it
  hit passively (the SDA-sun bench, 1.3 s), no driver code;
- ``in trial``: CPU spent inside the bench's entry points (tick, deliver, ...) during a
  whole lockstep trial (sda-sun, T = 1 ms), per cycle; the host's code runs in between,
  so caches are colder than in the two loops above.

With ``--against DIR`` (a source tree, e.g. ``git archive main | tar -x -C DIR``) the same
measurement runs in a subprocess on that tree, interleaved with this one round by round,
and the ratios (this / that) are printed: compare versions in one run, on the same load.

``--bytecodes N`` counts the bytecodes and Python calls per driven cycle instead (the first
400 cycles, sys.settrace opcode events) and lists the N largest functions; ``--instructions``
counts machine instructions per driven cycle under valgrind
(cachegrind's I refs, start-up subtracted): a count that the machine's load does not move,
for comparing two trees when the CPU-time figures are too noisy.

    python scripts/benchmarks/bench_cost.py [--repeats 5] [--rounds 3] [--against /tmp/main_src]
    python scripts/benchmarks/bench_cost.py --bytecodes 25 [--against /tmp/main_src]
    python scripts/benchmarks/bench_cost.py --instructions [--against /tmp/main_src]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

FIGURES = ("idle_us", "driven_us", "in_trial_us")


def idle_us(cycles: int = 1000) -> float:
    from dmadrive.config import Config
    from dmadrive.model import Mode
    from sim_backend.bench import SimBench

    core = SimBench(Config(), Mode.DMA).core
    t0 = time.thread_time()
    for k in range(1, cycles + 1):
        core.tick(k * 0.001, k * 0.001)
    return (time.thread_time() - t0) / cycles * 1e6


def driven_us(cycles: int = 1300, trace: Any = None) -> float:
    """Per-cycle CPU of the bench under a scripted host (no driver): boot, ENABLE, then a
    COMMAND every cycle (see the module docstring). ``cycles`` 0 builds and boots only;
    ``trace``: a sys.settrace function active inside the bench's calls only."""
    from dmadrive import protocol as proto
    from dmadrive.config import Config
    from dmadrive.model import Mode
    from sim_backend.bench import SimBench

    bench = SimBench(Config(), Mode.SDA_SUN)
    core, plant = bench.core, bench.plant
    bench.prms_sink.on_bytes = lambda data: None
    period = 0.001
    core.poll(0.0)
    for k in range(1, 80):
        core.tick(k * period, k * period)
    core.deliver(proto.encode(proto.StateRequest(0, proto.StateRequestKind.ENABLE)), 79 * period + 1e-4)
    cpu = 0.0
    for k in range(80, 80 + cycles):
        t = k * period
        # the host's share (reading the truth, building the COMMAND) is left out of the figure
        c0 = time.thread_time()
        sys.settrace(trace)
        core.tick(t, t)
        sys.settrace(None)
        cpu += time.thread_time() - c0
        if plant.first_contact_t_s is None and plant.link_angle_rad < -0.01:
            # a steady torque, smooth as the host's trajectory is (a torque that keeps the
            # shaft near zero acceleration has the stick/slip search run every cycle, which
            # is not a trial's load)
            tau = 0.05
        elif k - 80 < 1000:
            tau = 0.0
        else:
            tau = -0.004
        frame = proto.encode(proto.Command((core.cycle - 1) % proto.CYCLE_MODULUS, tau, 0.0))
        c0 = time.thread_time()
        sys.settrace(trace)
        core.deliver(frame, t + 0.3 * period)
        core.due_late_frames(t + 0.5 * period)
        sys.settrace(None)
        cpu += time.thread_time() - c0
    if cycles >= 1300 and plant.first_contact_t_s is None:
        raise SystemExit("error: the driven bench never reached the target (the script is out of date)")
    return cpu / max(cycles, 1) * 1e6


def bytecodes_per_cycle(cycles: int = 400) -> tuple[float, float, list[tuple[str, float, float]]]:
    """(bytecodes, Python calls) per driven cycle inside the bench, counted with sys.settrace's
    opcode events (a count: the load does not move it), and (function, bytecodes, calls) per
    cycle of each function, most first. Only the first ``cycles`` cycles: the approach."""
    ops: dict[str, int] = {}
    calls: dict[str, int] = {}

    def tracer(frame: Any, event: str, arg: Any) -> Any:
        frame.f_trace_opcodes = True
        co = frame.f_code
        key = f"{co.co_name} ({'/'.join(Path(co.co_filename).parts[-2:])}:{co.co_firstlineno})"
        calls[key] = calls.get(key, 0) + 1

        def local(frame: Any, event: str, arg: Any) -> Any:
            if event == "opcode":
                ops[key] = ops.get(key, 0) + 1
            return local

        return local

    driven_us(cycles, trace=tracer)
    rows = sorted(((k, v / cycles, calls[k] / cycles) for k, v in ops.items()), key=lambda r: -r[1])
    return sum(ops.values()) / cycles, sum(calls.values()) / cycles, rows


def instructions_per_cycle(src: Path | None, cycles: int = 1300) -> float:
    """Machine instructions per driven cycle, counted by valgrind (cachegrind's I refs) over
    ``cycles`` driven cycles minus the same run with none (start-up, imports, boot): a
    count, not a time, so the load of a shared machine does not move it. ``src``: the tree
    to run (None: this one). It includes the scripted host's few lines per cycle."""
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = str(src)

    def refs(n: int) -> int:
        cmd = ["valgrind", "--tool=cachegrind", "--cache-sim=no", "--cachegrind-out-file=/dev/null"]
        cmd += [sys.executable, str(Path(__file__).resolve()), "--driven-cycles", str(n)]
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False, cwd=tempfile.gettempdir())
        for line in done.stderr.splitlines():
            if "I" in line and "refs:" in line:
                return int(line.split("refs:")[1].strip().replace(",", ""))
        raise SystemExit(f"error: valgrind gave no instruction count: {done.stderr.strip().splitlines()[-1:]}")

    return (refs(cycles) - refs(0)) / cycles


def in_trial_us() -> float:
    from dmadrive.config import Config
    from dmadrive.experiments import TrialSpec, run_trial
    from dmadrive.model import Mode
    from sim_backend.core import BenchCore

    names = ("tick", "deliver", "due_late_frames", "poll")
    originals = {n: getattr(BenchCore, n) for n in names}
    inside = [0.0, 0.0, 0]  # total, entered at, depth

    def wrap(fn: Any) -> Any:
        def wrapped(self: BenchCore, *args: Any, **kwargs: Any) -> Any:
            if inside[2] == 0:
                inside[1] = time.thread_time()
            inside[2] += 1
            try:
                return fn(self, *args, **kwargs)
            finally:
                inside[2] -= 1
                if inside[2] == 0:
                    inside[0] += time.thread_time() - inside[1]

        return wrapped

    with tempfile.TemporaryDirectory() as tmp:
        for n, fn in originals.items():
            setattr(BenchCore, n, wrap(fn))
        try:
            res = asyncio.run(run_trial(Config(), TrialSpec(Mode.SDA_SUN, None, 0.001), Path(tmp)))
        finally:
            for n, fn in originals.items():
                setattr(BenchCore, n, fn)
    if res.status != "completed":
        raise SystemExit(f"error: the trial did not complete: {res.reason}")
    return inside[0] / res.cycles * 1e6


def measure(repeats: int) -> dict[str, float]:
    """One round: the median of ``repeats`` runs of each figure (after one warm-up each)."""
    out: dict[str, float] = {}
    for name, fn in (("idle_us", idle_us), ("driven_us", driven_us), ("in_trial_us", in_trial_us)):
        fn()
        out[name] = statistics.median(fn() for _ in range(repeats))
    return out


def _other(src: Path, repeats: int) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(src))
    cmd = [sys.executable, str(Path(__file__).resolve()), "--repeats", str(repeats), "--json-round"]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False, cwd=tempfile.gettempdir())
    if done.returncode != 0:
        raise SystemExit(f"error: the measurement on {src} failed: {done.stderr.strip().splitlines()[-1:]}")
    result: dict[str, float] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def _geo(values: list[float]) -> float:
    return math.exp(statistics.fmean(math.log(v) for v in values))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="runs of each figure per round (median)")
    ap.add_argument("--rounds", type=int, default=3, help="with --against: interleaved rounds")
    ap.add_argument("--against", type=Path, default=None, metavar="DIR", help="a source tree to compare with")
    ap.add_argument(
        "--instructions",
        action="store_true",
        help="instead: machine instructions per driven cycle under valgrind (load-independent; minutes)",
    )
    ap.add_argument(
        "--bytecodes",
        type=int,
        default=0,
        metavar="N",
        help="instead: bytecodes and Python calls per driven cycle, and the N largest functions",
    )
    ap.add_argument("--json-round", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json-bytecodes", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--driven-cycles", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.repeats < 1 or args.rounds < 1:
        ap.error("--repeats and --rounds must be >= 1")
    if args.driven_cycles is not None:
        driven_us(args.driven_cycles)
        return
    if args.json_round:
        print(json.dumps(measure(args.repeats)))
        return
    if args.json_bytecodes:
        print(json.dumps(bytecodes_per_cycle()[:2]))
        return
    if args.against is not None and not (args.against / "sim_backend").is_dir():
        ap.error(f"--against {args.against}: not a source tree (no sim_backend/ in it)")
    if args.bytecodes:
        ops, n_calls, rows = bytecodes_per_cycle()
        print(f"driven bench, per cycle: {ops:.0f} bytecodes, {n_calls:.0f} Python calls (this tree)")
        if args.against is not None:
            env = dict(os.environ, PYTHONPATH=str(args.against))
            cmd = [sys.executable, str(Path(__file__).resolve()), "--json-bytecodes"]
            done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True, cwd=tempfile.gettempdir())
            their_ops, their_calls = json.loads(done.stdout.strip().splitlines()[-1])
            print(
                f"  {args.against}: {their_ops:.0f} bytecodes, {their_calls:.0f} calls; "
                f"this / that = {ops / their_ops:.3f} bytecodes, {n_calls / their_calls:.3f} calls"
            )
        print("bytecodes  calls  function")
        for key, n_ops, n in rows[: args.bytecodes]:
            print(f"{n_ops:9.1f} {n:6.2f}  {key}")
        return
    if args.instructions:
        if shutil.which("valgrind") is None:
            ap.error("--instructions needs valgrind on the PATH")
        ours_i = instructions_per_cycle(None)
        print(f"driven bench, machine instructions per cycle (valgrind): this tree {ours_i:,.0f}")
        if args.against is not None:
            theirs_i = instructions_per_cycle(args.against)
            print(f"  {args.against}: {theirs_i:,.0f}; this / that = {ours_i / theirs_i:.3f}")
        return
    import sim_backend

    here = str(Path(sim_backend.__file__ or ".").resolve().parent.parent)
    print(f"bench CPU per cycle, µs (median of {args.repeats}); this tree: {here}")
    ours: list[dict[str, float]] = []
    theirs: list[dict[str, float]] = []
    for r in range(args.rounds if args.against else 1):
        if args.against is not None:
            theirs.append(_other(args.against, args.repeats))
        ours.append(measure(args.repeats))
        line = "  ".join(f"{k[:-3]} {ours[-1][k]:6.1f}" for k in FIGURES)
        if theirs:
            line += "   against: " + "  ".join(f"{k[:-3]} {theirs[-1][k]:6.1f}" for k in FIGURES)
        print(f"round {r + 1}: {line}   load {os.getloadavg()[0]:.1f}", flush=True)
    if theirs:
        print(f"this / {args.against} (geometric mean of the rounds' ratios):")
        for k in FIGURES:
            ratios = [a[k] / b[k] for a, b in zip(ours, theirs, strict=True)]
            print(f"  {k[:-3]:9s} {_geo(ratios):5.2f}   (rounds: {', '.join(f'{x:.2f}' for x in ratios)})")


if __name__ == "__main__":
    main()
