"""Reproduce the study's figures (MODEL.md §4) from dmadrive.model and the simulated bench.

The study: passive collisions of a robot link against a PRMS impact target. A falling mass
first (peak force and time to peak against mass, target stiffness and speed, the closed
form beside the switching simulation); then the bench, where the DMA (both motors free)
hits softer than either single-drive mode and γ matters only through friction; soft
padding against the skull's 130 N limit; and collision detection, whose delay grows with
the sampling period while the drive keeps pushing until it reacts.

Writes one PNG per figure and ``study.md`` (the table beside MODEL.md §4's values) into
``--out`` (default ``./runs/study``); the sampling-rate trials' run folders go under it.

    python scripts/reproduce_study.py [--out DIR] [--config bench.toml] [--no-bench]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from dmadrive import rt
from dmadrive.config import load_config
from dmadrive.experiments import study
from dmadrive.experiments.study_report import StudyFigures, figure_names, study_table, write_figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/study"), help="folder for the PNGs and study.md")
    parser.add_argument("--config", type=Path, default=None, help="bench config (default: the simulated bench)")
    parser.add_argument("--no-bench", action="store_true", help="skip the sampling-rate trials on the bench")
    args = parser.parse_args()
    cfg = load_config(args.config)
    start = time.perf_counter()

    curves, grid = study.falling_mass_sweeps()
    cases = {m: study.study_case(m) for m in (5.0, 12.0, 20.0)}
    modes = study.bench_modes(cfg)
    gamma = study.gamma_curve(cfg)
    padding = study.padding_curve(cfg)
    sampling = None if args.no_bench else rt.run(study.sampling_period_trials(cfg, args.out / "runs"))

    figures = StudyFigures(curves, grid, cases, modes, gamma, padding, sampling)
    pngs = write_figures(figures, args.out)
    table = study_table(figures)
    (args.out / "study.md").write_text(
        "# The study, reproduced\n\n" + table + "\nFigures:\n\n" + figure_names(pngs) + "\n", encoding="utf-8"
    )
    print(table)
    print(f"{len(pngs)} figures and study.md in {args.out} ({time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
