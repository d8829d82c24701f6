"""What every experiment shares: running a list of trials into one folder, with progress."""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from .. import stop_signals
from ..config import Config, config_to_dict
from ..record import write_json
from .trial import TrialResult, TrialSpec, run_trial

#: progress(done, total, spec, result) after each trial (result None before the first)
Progress = Callable[[int, int, TrialSpec, TrialResult | None], None]
#: on_folder(path) once the experiment's folder exists
OnFolder = Callable[[Path], None]


@dataclass
class ExperimentResult:
    """The trials of one experiment and the folder that holds them."""

    kind: str
    trials: list[TrialResult]
    run_dir: Path
    plots: list[Path] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "trials": [t.as_dict() for t in self.trials],
            "run_dir": str(self.run_dir),
            "plots": [str(p) for p in self.plots],
        }


def experiment_dir(out_dir: Path, kind: str) -> Path:
    """A fresh folder ``<out>/<UTC stamp>-<kind>`` for one experiment."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
    base = out_dir / f"{stamp}-{kind}"
    path, n = base, 1
    while path.exists():
        n += 1
        path = Path(f"{base}-{n}")
    path.mkdir(parents=True)
    return path


async def run_trials(
    cfg: Config,
    kind: str,
    specs: Sequence[TrialSpec],
    out_dir: Path,
    *,
    backend_kind: str | None = None,
    progress: Progress | None = None,
    folder: Path | None = None,
    on_folder: OnFolder | None = None,
) -> ExperimentResult:
    """Run ``specs`` one after the other into a new experiment folder (or ``folder``, made
    by :func:`experiment_dir`).

    An aborted trial (soft limit, no contact) is recorded and the next one runs; Ctrl-C
    stops the experiment, and the folder keeps everything done so far. ``on_folder`` is
    called with the folder as soon as it exists (so a caller can name it if stopped).
    The folder's own ``status.json`` says "running", then how the experiment ended (see
    :func:`experiment_status`)."""
    folder = experiment_dir(out_dir, kind) if folder is None else folder
    started_at = datetime.now(UTC)
    write_experiment_status(folder, started_at, "running", None, [], len(specs))
    if on_folder:
        on_folder(folder)
    write_json(folder / "config.json", config_to_dict(cfg))
    result = ExperimentResult(kind, [], folder)
    if progress:
        progress(0, len(specs), specs[0], None)
    try:
        for i, spec in enumerate(specs):
            trial = await run_trial(cfg, spec, folder, backend_kind=backend_kind)
            result.trials.append(trial)
            if progress:
                progress(i + 1, len(specs), spec, trial)
    except (KeyboardInterrupt, asyncio.CancelledError):
        write_experiment_status(folder, started_at, "aborted", stop_signals.stop_reason(), result.trials, len(specs))
        raise
    except BaseException as exc:
        write_experiment_status(folder, started_at, "failed", f"{type(exc).__name__}: {exc}", result.trials, len(specs))
        raise
    finally:
        write_json(folder / "summary.json", result.as_dict())
    write_experiment_status(folder, started_at, *experiment_status(result.trials), result.trials, len(specs))
    return result


def experiment_status(trials: Sequence[TrialResult]) -> tuple[str, str | None]:
    """An experiment that ran to its end: "completed" when every trial completed, else
    "aborted" with the trials that did not, by name and status."""
    bad = [t for t in trials if t.status != "completed"]
    if not bad:
        return "completed", None
    names = ", ".join(f"{Path(t.run_dir).name}: {t.status}" for t in bad)
    return "aborted", f"{len(bad)} of {len(trials)} trials not completed ({names})"


def write_experiment_status(
    folder: Path, started_at: datetime, status: str, reason: str | None, trials: Sequence[TrialResult], planned: int
) -> None:
    """The experiment folder's own ``status.json``: status ("running", "completed",
    "aborted", "failed"), why, and how many of the ``planned`` trials ran, by status.
    Any way of running an experiment's trials (one after another, or in parallel) writes it."""
    counts: dict[str, int] = {}
    for t in trials:
        counts[t.status] = counts.get(t.status, 0) + 1
    write_json(
        folder / "status.json",
        {
            "status": status,
            "reason": reason,
            "started_at": started_at.isoformat(),
            "updated_at": datetime.now(UTC).isoformat(),
            "trials_planned": planned,
            "trials_run": len(trials),
            "trials_by_status": counts,
        },
    )


def repeat_specs(specs: Sequence[TrialSpec], repeats: int) -> list[TrialSpec]:
    return [replace(s, repeat=r) for s in specs for r in range(repeats)]
