"""What every experiment shares: running a list of trials into one folder, with progress."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from ..config import Config, config_to_dict
from ..record import write_json
from .trial import TrialResult, TrialSpec, run_trial

#: progress(done, total, spec, result) after each trial (result None before the first)
Progress = Callable[[int, int, TrialSpec, TrialResult | None], None]


@dataclass
class ExperimentResult:
    """The trials of one experiment and the folder that holds them."""

    kind: str
    trials: list[TrialResult]
    run_dir: Path
    plots: list[Path] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "trials": [t.as_dict() for t in self.trials],
                "run_dir": str(self.run_dir), "plots": [str(p) for p in self.plots]}


def experiment_dir(out_dir: Path, kind: str) -> Path:
    """A fresh folder ``<out>/<UTC stamp>-<kind>`` for one experiment."""
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S")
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
) -> ExperimentResult:
    """Run ``specs`` one after the other into a new experiment folder (or ``folder``, made
    by :func:`experiment_dir`).

    An aborted trial (soft limit, no contact) is recorded and the next one runs; Ctrl-C
    stops the experiment, and the folder keeps everything done so far."""
    folder = experiment_dir(out_dir, kind) if folder is None else folder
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
    finally:
        write_json(folder / "summary.json", result.as_dict())
    return result


def repeat_specs(specs: Sequence[TrialSpec], repeats: int) -> list[TrialSpec]:
    return [replace(s, repeat=r) for s in specs for r in range(repeats)]
