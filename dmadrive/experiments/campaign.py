"""The campaign of the study: every mode at 1 ms, the DMA over γ, and the sampling-rate trials.

SDA-sun, SDA-ring and DMA at γ = 0, 0.2, 0.5, 0.8, 1.0 at T = 1 ms with the cut-off before
contact (passive impacts); then the sampling-rate trials, each mode at T = 1, 2 and 5 ms with
the reaction on detection. Sixteen trials, one folder. A ``reaction`` in the config applies
to both parts (with ``cutoff`` the sampling-rate part's 1 ms rows repeat the first part's).

Lockstep trials are independent and deterministic (each trial's seed comes from its
spec), so the campaign can run them in parallel processes (``jobs``; forkserver or spawn,
never a plain fork): one trial per process at a time, results gathered in the
campaign's order. Every trial folder is named
from the campaign folder's stamp and the trial's spec, never from when the trial
happened to start, so ``jobs = N`` writes the same folders, byte for byte where the
content does not hold a wall-clock time, as ``jobs = 1``. A real-time clock or the
hardware backend runs one trial at a time: trials there share one bench and one
machine's timing.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path

from .. import rt
from ..backend import SIM_PRELOAD_MODULES
from ..config import Config, Reaction, config_to_dict
from ..errors import UserError
from ..model.params import Mode
from ..record import write_json
from .common import (
    ExperimentResult,
    OnFolder,
    Progress,
    experiment_dir,
    experiment_status,
    repeat_specs,
    run_trials,
    write_experiment_status,
)
from .dma import CAMPAIGN_GAMMAS
from .reaction import reaction_for
from .sampling_rate import DEFAULT_REACTION, DMA_GAMMA, PERIODS_S
from .trial import TrialResult, TrialSpec, run_trial

__all__ = ["campaign_specs", "default_jobs", "run_campaign", "serial_reason"]


def campaign_specs(
    modes_reaction: Reaction = "cutoff",
    sampling_reaction: Reaction = DEFAULT_REACTION,
) -> list[TrialSpec]:
    t1 = PERIODS_S[0]
    r = modes_reaction
    specs = [TrialSpec(Mode.SDA_SUN, None, t1, reaction=r), TrialSpec(Mode.SDA_RING, None, t1, reaction=r)]
    specs += [TrialSpec(Mode.DMA, g, t1, reaction=r) for g in CAMPAIGN_GAMMAS]
    for period in PERIODS_S:
        specs += [
            TrialSpec(m, DMA_GAMMA if m is Mode.DMA else None, period, reaction=sampling_reaction)
            for m in (Mode.SDA_SUN, Mode.SDA_RING, Mode.DMA)
        ]
    return specs


def default_jobs() -> int:
    """The cores this process may run on (its CPU affinity where the system has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def serial_reason(cfg: Config, backend_kind: str | None = None) -> str | None:
    """Why this configuration must run one trial at a time, or None if it may run in parallel."""
    kind = backend_kind or cfg.backend.kind
    if kind == "hardware":
        return "the hardware backend drives one bench"
    if cfg.sim.clock != "lockstep":
        return f"the {cfg.sim.clock} clock needs the machine's timing to itself"
    return None


async def run_campaign(
    cfg: Config,
    out_dir: Path,
    *,
    repeats: int = 1,
    backend_kind: str | None = None,
    progress: Progress | None = None,
    jobs: int = 1,
    specs: Sequence[TrialSpec] | None = None,
    on_folder: OnFolder | None = None,
) -> ExperimentResult:
    """Run the campaign (or ``specs``) into one new folder, ``jobs`` lockstep trials at a time.

    ``jobs`` > 1 needs the lockstep clock on the simulated bench (see :func:`serial_reason`;
    a caller that wants the fallback asks it first). ``progress`` is called once per
    finished trial, in the order they finish; the result lists the trials in spec order.
    As with any multiprocessing pool, a script that calls this with ``jobs`` > 1 needs
    the ``if __name__ == "__main__":`` guard (the workers import the main module).
    """
    if jobs < 1:
        raise UserError(f"--jobs: must be >= 1, got {jobs}")
    if specs is None:
        specs = campaign_specs(reaction_for(cfg, "cutoff"), reaction_for(cfg, DEFAULT_REACTION))
    specs = repeat_specs(specs, repeats)
    if jobs > 1:
        reason = serial_reason(cfg, backend_kind)
        if reason is not None:
            raise UserError(f"--jobs {jobs}: trials run one at a time here: {reason}")
    folder = experiment_dir(out_dir, "campaign")
    stamp = folder.name.split("-", 1)[0]
    specs = [replace(s, run_stamp=stamp) for s in specs]
    if len({s.name for s in specs}) != len(specs):
        raise UserError("campaign: two trials with the same name would share a run folder")
    if jobs == 1:
        return await run_trials(
            cfg,
            "campaign",
            specs,
            out_dir,
            backend_kind=backend_kind,
            progress=progress,
            folder=folder,
            on_folder=on_folder,
        )
    if on_folder:
        on_folder(folder)
    return await _run_parallel(cfg, specs, folder, backend_kind, progress, min(jobs, len(specs)))


#: what a worker needs, imported once by the fork server instead of once per worker (~1 s of CPU each)
_PRELOAD = ["dmadrive.experiments.trial", "dmadrive.backend", *SIM_PRELOAD_MODULES]


def _worker_context() -> multiprocessing.context.BaseContext:
    """forkserver where the system has it, else spawn: either way a worker starts from a
    fresh interpreter and inherits nothing of this process's event loop, threads or open
    bus (plain fork would copy them mid-flight)."""
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(_PRELOAD)
        return ctx
    return multiprocessing.get_context("spawn")


#: set in a worker once a trial there was interrupted (Ctrl-C reaches every process of the
#: group): the worker then starts no further trial of the campaign
_interrupted = False


def _trial_in_process(cfg: Config, spec: TrialSpec, folder: Path, backend_kind: str | None) -> TrialResult:
    """One trial in a worker process (its own event loop, its own bench)."""
    global _interrupted
    if _interrupted:
        raise KeyboardInterrupt("the campaign was interrupted")
    try:
        return rt.run(run_trial(cfg, spec, folder, backend_kind=backend_kind))
    except KeyboardInterrupt:  # the trial has made its motors safe and marked its folder aborted
        _interrupted = True
        raise


async def _run_parallel(
    cfg: Config,
    specs: list[TrialSpec],
    folder: Path,
    backend_kind: str | None,
    progress: Progress | None,
    jobs: int,
) -> ExperimentResult:
    write_json(folder / "config.json", config_to_dict(cfg))
    started_at = datetime.now(UTC)
    write_experiment_status(folder, started_at, "running", None, [], len(specs))
    results: list[TrialResult | None] = [None] * len(specs)
    status: tuple[str, str | None] = ("failed", "the campaign stopped before its end")
    if progress:
        progress(0, len(specs), specs[0], None)
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=_worker_context())
    submitted = [pool.submit(_trial_in_process, cfg, spec, folder, backend_kind) for spec in specs]
    pending = {asyncio.wrap_future(f): i for i, f in enumerate(submitted)}
    try:
        done_count = 0
        while pending:
            done, _ = await asyncio.wait(pending, return_when=asyncio.FIRST_COMPLETED)
            for fut in done:
                i = pending.pop(fut)
                results[i] = fut.result()  # a failed trial stops the campaign, as with jobs = 1
                done_count += 1
                if progress:
                    progress(done_count, len(specs), specs[i], results[i])
        status = experiment_status([r for r in results if r is not None])
    except (KeyboardInterrupt, asyncio.CancelledError):
        status = ("aborted", "interrupted")
        raise
    finally:
        # Stopping (Ctrl-C, a failed trial): no new trial starts, the running ones end (an
        # interrupted one aborts, motors safe), and every trial that completed is in the summary.
        for fut in pending:
            fut.cancel()
        pool.shutdown(wait=True, cancel_futures=True)
        for i, f in enumerate(submitted):
            if results[i] is None and f.done() and not f.cancelled() and f.exception() is None:
                results[i] = f.result()
        trials = [r for r in results if r is not None]
        write_json(folder / "summary.json", ExperimentResult("campaign", trials, folder).as_dict())
        write_experiment_status(folder, started_at, status[0], status[1], trials, len(specs))
    return ExperimentResult("campaign", trials, folder)
