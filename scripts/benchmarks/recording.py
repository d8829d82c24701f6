"""What recording costs the cycle: the producer calls, a lockstep trial, a real-time trial.

Baselines measured in the same run, interleaved with the measured case (and first, the
recorder's start-up: its constructor, and when its writer process runs):

* producer calls (``TrialRecorder.cycle`` / ``tap`` / ``force``, what the cycle's thread
  pays), and a cycle's calls with the batches to the writer process sent (and of that, the
  batches' pickling and sending), against formatting and writing the same cycle row inline
  with ``csv.writer``, as the trial did before the recorder;
* a lockstep trial with recording against the same trial with the recorder's producer
  calls made no-ops (nothing queued, nothing written): wall time, median;
* a real-time trial (T = 1 ms) likewise: missed cycles and late COMMANDs, and the p99
  of the host's reaction time (from the recorded ``/cycle/timing``).

    python scripts/benchmarks/recording.py [--repeats 5] [--realtime-repeats 3]
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import io
import statistics
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import can
import numpy as np

from dmadrive.config import Config
from dmadrive.experiments import TrialSpec, run_trial
from dmadrive.model import Mode
from dmadrive.prms import PrmsSample
from dmadrive.record import load_run
from dmadrive.recording import TrialRecorder


def startup_costs(n: int = 8) -> dict[str, float]:
    """The recorder's start, ms: what its constructor costs the trial, and when its writer
    process runs (the first of a process also starts the writers' helper), median of the
    others. Call it before any other recorder of the process."""
    inits, ready = [], []
    for _ in range(n):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            rec = TrialRecorder(Path(tmp))
            inits.append(time.perf_counter() - t0)
            rec.wait_started(60)
            ready.append(time.perf_counter() - t0)
            rec.close()
    return {
        "constructor, first of the process": inits[0] * 1e3,
        "writer running after, first (helper start)": ready[0] * 1e3,
        "constructor, later ones": statistics.median(inits[1:]) * 1e3,
        "writer running after, later ones": statistics.median(ready[1:]) * 1e3,
    }


def producer_costs(n: int = 20000) -> dict[str, float]:
    """What the cycle's thread pays per call (batches held back), and per cycle (one cycle
    row, four frames, two PRMS samples) with the batches to the writer process sent, and of
    that the time in pickling and sending them."""
    fb = SimpleNamespace(cycle=1, position_rad=0.1, velocity_rad_s=1.0, current_a=0.2, status=0, received_s=0.1)
    timing = SimpleNamespace(sync_s=0.1, feedback_s=0.1, command_s=0.1, latency_s=1e-4, deadline_s=0.1, returned_s=0.1)
    cmd = SimpleNamespace(cycle=1, tau_sun_nm=0.1, tau_ring_nm=0.2, sent_s=0.1, sent=True)
    res = SimpleNamespace(cycle=1, sun=fb, ring=fb, command=cmd, timing=timing, events=())
    frame = can.Message(arbitration_id=0x20, data=bytes(5), is_extended_id=False, timestamp=0.1)
    sample = PrmsSample(1000, 1, 1.0, 1, 0)
    out: dict[str, float] = {}

    def one_cycle(rec: TrialRecorder) -> None:
        rec.tap(frame, False)
        rec.tap(frame, False)
        rec.tap(frame, False)
        rec.force(0.1, sample)
        rec.force(0.1, sample)
        rec.cycle(res, fb, fb, (0.1, 0.2), 0.3, 1.2, 0.5)
        rec.tap(frame, True)  # the COMMAND: a batch that is due leaves here

    with tempfile.TemporaryDirectory() as tmp:
        rec = TrialRecorder(Path(tmp), queue_limit=100 * n)
        rec.wait_started(60)
        held = rec._q
        for name, call in (
            ("cycle", lambda: rec.cycle(res, fb, fb, (0.1, 0.2), 0.3, 1.2, 0.5)),
            ("tap", lambda: rec.tap(frame, False)),
            ("force", lambda: rec.force(0.1, sample)),
        ):
            runs = []
            for _ in range(5):
                rec._send_lock.acquire()  # batches held back: the call alone
                t0 = time.perf_counter()
                for _ in range(n):
                    call()
                runs.append((time.perf_counter() - t0) / n * 1e6)
                held.clear()
                rec._send_lock.release()
            out[name] = statistics.median(runs)
        in_send = [0.0]
        send = rec._send

        def timed_send(wait_s: float, *, final: bool = False) -> None:
            t0 = time.perf_counter()
            send(wait_s, final=final)
            in_send[0] += time.perf_counter() - t0

        rec._send = timed_send  # type: ignore[method-assign]
        total, batches = [], []
        for _ in range(5):
            in_send[0] = 0.0
            t0 = time.perf_counter()
            for _ in range(n // 4):
                one_cycle(rec)
            total.append((time.perf_counter() - t0) / (n // 4) * 1e6)
            batches.append(in_send[0] / (n // 4) * 1e6)
            time.sleep(0.2)  # the writer catches up: each round starts with an empty pipe
        out["per cycle (1 row, 4 frames, 2 samples)"] = statistics.median(total)
        out["  of which pickling and sending"] = statistics.median(batches)
        stats = rec.close()
        if stats["error"] or stats["dropped"]:
            raise SystemExit(f"error: the recorder lost data in the benchmark: {stats}")
    buf = io.StringIO()
    w = csv.writer(buf)
    runs = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            t = 0.1
            w.writerow(
                (
                    f"{t:.6f}",
                    1,
                    fb.position_rad,
                    fb.velocity_rad_s,
                    fb.current_a,
                    fb.position_rad,
                    fb.velocity_rad_s,
                    fb.current_a,
                    0.1,
                    0.2,
                    0.3,
                    1.2,
                    f"{0.5:.3f}",
                    0,
                )
            )
        runs.append((time.perf_counter() - t0) / n * 1e6)
        buf.seek(0)
        buf.truncate()
    out["inline csv row (before)"] = statistics.median(runs)
    return out


class _RecordingOff:
    """The recorder's producer calls as no-ops, for the baseline (files made, nothing written)."""

    def __enter__(self) -> None:
        self.saved = {k: getattr(TrialRecorder, k) for k in ("cycle", "force", "tap", "event")}
        for k in self.saved:
            setattr(TrialRecorder, k, lambda *a, **kw: None)

    def __exit__(self, *exc: object) -> None:
        for k, v in self.saved.items():
            setattr(TrialRecorder, k, v)


def trial(cfg: Config, out: Path, recording: bool) -> tuple[float, Any]:
    t0 = time.perf_counter()
    if recording:
        res = asyncio.run(run_trial(cfg, TrialSpec(Mode.SDA_SUN, None, 0.001), out))
    else:
        with _RecordingOff():
            res = asyncio.run(run_trial(cfg, TrialSpec(Mode.SDA_SUN, None, 0.001), out))
    return time.perf_counter() - t0, res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--realtime-repeats", type=int, default=3)
    args = ap.parse_args()

    print("start-up, ms (off the trial's path but the constructor):")
    for name, ms in startup_costs().items():
        print(f"  {name:44s} {ms:7.1f}")
    print("producer, us (medians of 5):")
    for name, us in producer_costs().items():
        print(f"  {name:40s} {us:6.2f}")

    with tempfile.TemporaryDirectory() as tmp:
        walls: dict[bool, list[float]] = {True: [], False: []}
        cpus: dict[bool, list[float]] = {True: [], False: []}
        writer: list[float] = []
        for _ in range(args.repeats):
            for recording in (False, True):  # interleaved: the machine's load hits both alike
                c0 = time.process_time()
                wall, res = trial(Config(), Path(tmp), recording)
                cpus[recording].append(time.process_time() - c0)
                walls[recording].append(wall)
                if recording:
                    writer.append(load_run(res.run_dir)["status"]["recording"]["writer_cpu_s"])
        on, off = statistics.median(walls[True]), statistics.median(walls[False])
        con, coff = statistics.median(cpus[True]), statistics.median(cpus[False])
        print(f"lockstep trial (sda-sun, T=1 ms, {res.cycles} cycles), median of {args.repeats}:")
        print(f"  wall: recording off {off:.3f} s   on {on:.3f} s   ratio {on / off:.2f}")
        print(
            f"  CPU:  recording off {coff:.3f} s   on {con:.3f} s   ratio {con / coff:.2f}   "
            f"(writer process {statistics.median(writer):.3f} s, not in these)"
        )

        cfg = Config()
        cfg.sim.clock = "realtime"
        print(f"real-time trial (T=1 ms), {args.realtime_repeats} each, interleaved:")
        for _ in range(args.realtime_repeats):
            for recording in (False, True):
                try:
                    _, res = trial(cfg, Path(tmp), recording)
                except Exception as exc:  # the real-time start-up can fail on a loaded machine
                    print(f"  recording {'on ' if recording else 'off'}  failed to start: {exc}")
                    continue
                late = res.events.get("LateCommand", 0)
                line = (
                    f"  recording {'on ' if recording else 'off'}  {res.status:9s} cycles {res.cycles:5d}  "
                    f"missed {res.missed_cycles:3d}  late COMMANDs {late:3d}"
                )
                if recording:
                    lat = load_run(res.run_dir)["channels"]["/cycle/timing"]["latency_s"]
                    lat = lat[np.isfinite(lat)]
                    p50, p99 = np.percentile(lat, 50) * 1e6, np.percentile(lat, 99) * 1e6
                    line += f"  reaction p50 {p50:5.0f} us  p99 {p99:5.0f} us"
                print(line)


if __name__ == "__main__":
    main()
