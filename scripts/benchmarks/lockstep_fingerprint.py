"""Fingerprints of lockstep run folders: a check that a speed-up left the runs unchanged.

Runs the SDA-sun trial and the DMA trial at gamma = 0.2, T = 1 ms on the lockstep bench and
prints a SHA-256 of each run folder's can.log, cycles.csv, force.csv and events.jsonl (the
folder names carry a time stamp, so they are left out). Run it on two versions of the code
and compare the output; identical lines mean byte-identical runs. For main against a
worktree:

    git archive main | tar -x -C /tmp/main_src
    PYTHONPATH=/tmp/main_src python /tmp/main_src/scripts/benchmarks/lockstep_fingerprint.py > main.txt
    python scripts/benchmarks/lockstep_fingerprint.py > here.txt
    diff main.txt here.txt && echo identical
"""

from __future__ import annotations

import asyncio
import hashlib
import tempfile
from pathlib import Path

from dmadrive.config import Config
from dmadrive.experiments import TrialSpec, run_trial
from dmadrive.model import Mode

FILES = ("can.log", "cycles.csv", "force.csv", "events.jsonl")


def fingerprints(out: Path) -> list[str]:
    """One line per (trial, file): digest, trial, file name, and the trial's status and cycles."""
    lines = []
    for mode, gamma in ((Mode.SDA_SUN, None), (Mode.DMA, 0.2)):
        trial_dir = out / mode.value
        trial_dir.mkdir()
        res = asyncio.run(run_trial(Config(), TrialSpec(mode, gamma, 0.001), trial_dir))
        lines.append(f"{mode.value}: {res.status}, {res.cycles} cycles")
        (run,) = [p for p in trial_dir.iterdir() if p.is_dir()]
        for name in FILES:
            digest = hashlib.sha256((run / name).read_bytes()).hexdigest()
            lines.append(f"  {digest[:32]} {mode.value}/{name}")
    return lines


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for line in fingerprints(Path(tmp)):
            print(line)


if __name__ == "__main__":
    main()
