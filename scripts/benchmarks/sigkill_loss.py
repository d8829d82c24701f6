"""Data lost when a trial is killed with SIGKILL: the kill's wall time minus the newest
message's publish_time (host wall clock) in the truncated trial.mcap, per run and median.

Each run starts a trial in a child process (sda-sun, T = 1 ms, a 5 s record window so the
kill lands mid-trial), waits until its trial.mcap passes 150 kB, waits 0.3 s more and
kills it. A run whose trial ended before the kill (a real-time trial can abort on a loaded
machine) is reported and left out of the figures.

    python scripts/benchmarks/sigkill_loss.py [--clock lockstep|realtime] [--runs 5]
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

from dmadrive.mcap_log import read_mcap

CHILD = textwrap.dedent("""
    import asyncio, sys
    from pathlib import Path
    from dmadrive.config import Config
    from dmadrive.experiments import TrialSpec, run_trial
    from dmadrive.model import Mode

    if __name__ == "__main__":
        cfg = Config()
        cfg.experiment.record_after_contact_s = 5.0
        cfg.sim.clock = sys.argv[2]
        asyncio.run(run_trial(cfg, TrialSpec(Mode.SDA_SUN, None, 0.001), Path(sys.argv[1])))
""")


def one(tmp: Path, clock: str, i: int) -> float | None:
    out = tmp / f"run{i}"
    script = tmp / "child.py"
    script.write_text(CHILD)
    proc = subprocess.Popen([sys.executable, str(script), str(out), clock])
    mcap = None
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        found = list(out.glob("*/trial.mcap"))
        if found and found[0].stat().st_size > 150_000:
            mcap = found[0]
            break
        time.sleep(0.01)
    if mcap is None:
        proc.kill()
        proc.wait()
        print(f"  run {i}: the trial never got going")
        return None
    time.sleep(0.3)
    t_kill = time.time_ns()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    content = read_mcap(mcap)
    if content.complete:
        print(f"  run {i}: the trial had ended before the kill (left out)")
        return None
    lost_ms = (t_kill - max(m.publish_time for m in content.messages)) / 1e6
    print(f"  run {i}: {lost_ms:6.1f} ms lost, {len(content.messages)} messages kept")
    return lost_ms


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    print(f"SIGKILL mid-trial, {args.clock} clock:")
    with tempfile.TemporaryDirectory() as tmp:
        lost = [x for i in range(args.runs) if (x := one(Path(tmp), args.clock, i)) is not None]
    if lost:
        print(f"  median {statistics.median(lost):.1f} ms, max {max(lost):.1f} ms over {len(lost)} kills")


if __name__ == "__main__":
    main()
