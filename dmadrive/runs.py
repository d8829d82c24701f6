"""Working with past runs: find, describe, compare, recover and export trial folders.

A *trial folder* is one with a ``status.json`` (see :mod:`dmadrive.record`); an
experiment folder holds several. Everything here returns plain data (for ``--json``) and
raises :class:`~dmadrive.errors.UserError` with one line naming the problem; the command
line (``dmadrive runs ...``) only prints.
"""

from __future__ import annotations

import json
import math
import os
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from .errors import UserError
from .mcap_log import read_mcap, recover_mcap
from .record import load_run, read_csv, write_json

__all__ = ["compare_runs", "export_run", "find_runs", "recover_run", "resolve_runs", "run_row", "show_run"]

_TEXT_STREAMS = ("cycles.csv", "force.csv", "can.log", "events.jsonl")


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _num(x: Any) -> float:
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else math.nan


def find_runs(out_dir: Path) -> list[Path]:
    """Every trial folder under ``out_dir`` (at any depth), oldest first. An experiment
    folder has a ``status.json`` of its own too (its trials by status): it is not a trial."""
    if not out_dir.is_dir():
        raise UserError(f"--out: no such folder: {out_dir}")
    folders = [p.parent for p in out_dir.rglob("status.json") if _is_trial_status(p)]
    return sorted(folders, key=lambda p: ((_read_json(p / "status.json") or {}).get("started_at", ""), str(p)))


def _is_trial_status(path: Path) -> bool:
    status = _read_json(path) or {}
    return "trials_planned" not in status  # an experiment folder's status (experiments/common.py)


def resolve_runs(names: list[str], out_dir: Path) -> list[Path]:
    """Trial folders from the command line: a path to a trial folder, a path to an
    experiment folder (all its trials), or a folder name (or unique prefix) under ``out_dir``."""
    found: list[Path] = []
    for name in names:
        p = Path(name)
        if (p / "status.json").is_file() and _is_trial_status(p / "status.json"):
            found.append(p)
            continue
        if p.is_dir():
            inner = find_runs(p)
            if inner:
                found.extend(inner)
                continue
            raise UserError(f"{name}: not a run folder (no status.json in it or below it)")
        if not out_dir.is_dir():
            raise UserError(f"{name}: no such run folder (and --out {out_dir} does not exist)")
        matches = [r for r in find_runs(out_dir) if r.name == name] or [
            r for r in find_runs(out_dir) if r.name.startswith(name)
        ]
        if not matches:
            raise UserError(f"{name}: no run of that name under {out_dir}")
        if len(matches) > 1:
            raise UserError(f"{name}: {len(matches)} runs match under {out_dir}; give more of the name or a path")
        found.append(matches[0])
    return found


def run_row(path: Path) -> dict[str, Any]:
    """One line of ``runs list``: when, experiment, mode, γ, T, status, peak, detection delay."""
    status = _read_json(path / "status.json") or {}
    config = _read_json(path / "config.json") or {}
    summary = _read_json(path / "summary.json") or {}
    exp = config.get("experiment", {}) if isinstance(config.get("experiment"), dict) else {}
    period_ms = _num(exp.get("period_ms"))
    return {
        "run": path.name,
        "path": str(path),
        "when": status.get("started_at"),
        "experiment": path.parent.name.split("-", 1)[-1] if (path.parent / "summary.json").exists() else None,
        "mode": summary.get("mode", exp.get("mode")),
        "gamma": summary.get("gamma", exp.get("gamma")),
        "period_ms": period_ms,
        "status": status.get("status", "unknown"),
        "reason": status.get("reason"),
        "peak_force_n": _num(summary.get("peak_force_n")),
        "model_peak_force_n": _num(summary.get("model_peak_force_n")),
        "detection_delay_s": _num(summary.get("detection_delay_s")),
    }


def show_run(path: Path) -> dict[str, Any]:
    """A trial in full: its row, the summary beside the model, the plots, the recording."""
    row = run_row(path)
    summary = _read_json(path / "summary.json") or {}
    peak, model = row["peak_force_n"], row["model_peak_force_n"]
    out: dict[str, Any] = {
        **row,
        "summary": summary,
        "model": {
            "peak_force_n": model,
            "time_to_peak_s": _num(summary.get("model_time_to_peak_s")),
            "peak_error": (peak - model) / model if math.isfinite(peak) and model > 0 else math.nan,
        },
        "plots": sorted(str(p) for p in path.glob("*.png")) + sorted(str(p) for p in path.parent.glob("*.png")),
        "files": sorted(p.name for p in path.iterdir() if p.is_file()),
    }
    mcap_path = path / "trial.mcap"
    if mcap_path.exists():
        content = read_mcap(mcap_path)
        out["mcap"] = {
            "complete": content.complete,
            "error": content.error,
            "messages": len(content.messages),
            "channels": content.topic_counts(),
        }
    else:
        out["mcap"] = None
    out["recording"] = (_read_json(path / "status.json") or {}).get("recording")
    return out


def compare_runs(paths: list[Path]) -> list[dict[str, Any]]:
    """The figures of several trials side by side (one row each)."""
    rows = []
    for p in paths:
        row = run_row(p)
        summary = _read_json(p / "summary.json") or {}
        row["time_to_peak_s"] = _num(summary.get("time_to_peak_s"))
        row["force_at_detection_n"] = _num(summary.get("force_at_detection_n"))
        row["contact_speed_m_s"] = _num(summary.get("contact_speed_m_s"))
        rows.append(row)
    return rows


def _trim_partial_line(path: Path) -> int:
    """Cut a half-written last line (no newline: a killed writer's); returns bytes cut."""
    if not path.exists():
        return 0
    data = path.read_bytes()
    if not data or data.endswith(b"\n"):
        return 0
    keep = data.rfind(b"\n") + 1
    with open(path, "r+b") as f:
        f.truncate(keep)
    return len(data) - keep


def recover_run(path: Path) -> dict[str, Any]:
    """Make a killed trial's folder whole: ``trial.mcap`` rewritten with its summary and
    indexes from a non-seeking read (the original kept as ``trial.mcap.truncated``), the
    half-written last line of each text stream cut, and ``status.json`` marked
    ``recovered`` (the status it had is kept as ``previous_status``). A folder with
    nothing to recover is left as it is."""
    status_path = path / "status.json"
    status = _read_json(status_path)
    if status is None:
        raise UserError(f"{path}: not a run folder (no readable status.json)")
    out: dict[str, Any] = {"run": path.name, "path": str(path), "mcap": None, "trimmed_bytes": {}}
    mcap_path = path / "trial.mcap"
    mcap_fixed = False
    if mcap_path.exists():
        report = recover_mcap(mcap_path)
        out["mcap"] = report.as_dict()
        mcap_fixed = not report.was_complete
    for name in _TEXT_STREAMS:
        cut = _trim_partial_line(path / name)
        if cut:
            out["trimmed_bytes"][name] = cut
    changed = mcap_fixed or bool(out["trimmed_bytes"]) or status.get("status") == "running"
    out["changed"] = changed
    if changed:
        previous = status.get("status")
        status.update(
            {
                "status": "recovered",
                "previous_status": status.get("previous_status", previous) if previous == "recovered" else previous,
                "recovered_at": datetime.now(UTC).isoformat(),
                "recovery": {
                    "mcap_messages": out["mcap"]["messages"] if out["mcap"] else None,
                    "trimmed_bytes": out["trimmed_bytes"],
                },
            }
        )
        if previous == "running" and not status.get("reason"):
            status["reason"] = "the process ended without closing the run (killed?)"
        write_json(status_path, status)
    out["status"] = status["status"]
    return out


def export_run(path: Path, dest: Path | None = None) -> dict[str, Any]:
    """One Parquet file per channel (from ``trial.mcap``; the CSV streams when there is
    none) into ``dest`` (default ``<run>/parquet``). Needs the ``[export]`` extra."""
    try:
        import pandas as pd
        import pyarrow  # noqa: F401  (pandas' Parquet engine)
    except ImportError:
        raise UserError("runs export --parquet needs pandas and pyarrow: pip install 'dmadrive[export]'") from None
    dest = dest or path / "parquet"
    dest.mkdir(parents=True, exist_ok=True)
    run = load_run(path)
    tables: dict[str, dict[str, Any]] = {}
    if run["channels"]:
        tables = {topic.strip("/").replace("/", "_"): cols for topic, cols in run["channels"].items()}
    for name in ("cycles", "force"):
        if (path / f"{name}.csv").exists():
            tables[f"{name}_csv"] = read_csv(path / f"{name}.csv")
    files = []
    for name, cols in sorted(tables.items()):
        target = dest / f"{name}.parquet"
        tmp = target.with_name(target.name + ".tmp")
        pd.DataFrame({k: v for k, v in cols.items()}).to_parquet(tmp, index=False)
        os.replace(tmp, target)
        files.append({"table": name, "path": str(target), "rows": len(next(iter(cols.values()), []))})
    return {"run": path.name, "path": str(path), "dest": str(dest), "files": files}
