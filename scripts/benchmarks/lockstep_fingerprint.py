"""Fingerprints of lockstep run folders: a check that a speed-up left the runs unchanged.

Runs the SDA-sun trial and the DMA trial at gamma = 0.2, T = 1 ms on the lockstep bench and
prints a SHA-256 of each run folder's can.log, cycles.csv, force.csv and events.jsonl, and
of trial.mcap's messages without their wall-clock part (topic, log time and body of each, in
file order; the publish times are the host's wall clock, and the folder names carry a time
stamp, so they are left out). Run it on two versions of the code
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
from dmadrive.mcap_log import read_mcap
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
        content = read_mcap(run / "trial.mcap")
        h = hashlib.sha256(b"complete" if content.complete else b"truncated")
        for m in content.messages:
            h.update(f"{content.channels[m.channel_id].topic} {m.log_time} ".encode() + m.data + b"\n")
        lines.append(f"  {h.hexdigest()[:32]} {mode.value}/trial.mcap (device view, {len(content.messages)} messages)")
    return lines


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for line in fingerprints(Path(tmp)):
            print(line)


if __name__ == "__main__":
    main()
