"""Run folders: one per trial, readable even when the trial was aborted or killed.

A run folder holds::

    config.json      the resolved configuration of the trial
    status.json      "running" from the start, then "completed" / "aborted" / "failed" + why
    events.jsonl     one JSON object per event (typed cycle events, aborts, detection)
    cycles.csv       one row per control cycle (streamed, flushed at least every 100 ms)
    force.csv        one row per PRMS sample (streamed likewise)
    can.log          every CAN frame, both directions and error frames, in candump -L format
    trial.mcap       all of it as typed channels (MCAP, JSON Schema; see dmadrive.channels)
    summary.json     the trial's result (peak force, detection delay, ...) when it ended
    *.png            plots

A trial records through a :class:`~dmadrive.recording.TrialRecorder` attached to its
folder (:meth:`RunFolder.attach`): the cycle only queues and sends batches, a writer
process writes them and flushes by time; a killed trial's writer still writes what it
received, so a killed process loses at most its last batch (about 10 ms), the CSV reader
drops a truncated last line instead of failing, and a truncated MCAP is read without its
summary (``dmadrive runs recover`` makes it whole).
"""

from __future__ import annotations

import asyncio
import csv
import json
import math
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

FLUSH_PERIOD_S = 0.1
#: the summary's figures repeated in the recording's closing "result" event
_RESULT_FIELDS = (
    "peak_force_n",
    "model_peak_force_n",
    "time_to_peak_s",
    "detection_delay_s",
    "force_at_detection_n",
    "contact_speed_m_s",
)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if hasattr(obj, "value") and not isinstance(obj, (int, float, str)):  # enums
        return obj.value
    return obj


def write_json(path: Path, obj: Any) -> None:
    """Write JSON atomically (temp file + rename) so a reader never sees half a file."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(_jsonable(obj), indent=2) + "\n", encoding="utf-8")
    tmp.replace(path)


class CsvStream:
    """Append-only CSV with a header, flushed at least every ``flush_period_s``."""

    def __init__(self, path: Path, columns: Sequence[str], flush_period_s: float = FLUSH_PERIOD_S) -> None:
        self.path = path
        self.columns = tuple(columns)
        self._f = path.open("w", encoding="utf-8", newline="")
        self._w = csv.writer(self._f)
        self._w.writerow(self.columns)
        self._flush_period_s = flush_period_s
        self._last_flush = time.monotonic()
        self.rows = 0

    def write(self, row: Sequence[Any]) -> None:
        self._w.writerow(row)
        self.rows += 1
        now = time.monotonic()
        if now - self._last_flush >= self._flush_period_s:
            self._f.flush()
            self._last_flush = now

    def write_many(self, rows: Sequence[Sequence[Any]]) -> None:
        self._w.writerows(rows)
        self.rows += len(rows)
        self._f.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
            self._f.close()


def read_csv(path: Path) -> dict[str, np.ndarray]:
    """Columns of a run CSV as float arrays; a truncated last line (killed writer) is dropped."""
    text = path.read_text(encoding="utf-8")
    if not text.strip():
        return {}
    lines = text.splitlines()
    header = next(csv.reader([lines[0]]))
    rows: list[list[float]] = []
    for line in lines[1:]:
        parts = next(csv.reader([line]), [])
        if len(parts) != len(header):
            continue  # truncated or partial row
        try:
            rows.append([float(p) if p != "" else math.nan for p in parts])
        except ValueError:
            continue
    arr = np.array(rows, dtype=float).reshape(-1, len(header))
    return {name: arr[:, i] for i, name in enumerate(header)}


class RunFolder:
    """A trial's folder. Create with :meth:`create`; always :meth:`finish` it (use ``with``)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._streams: dict[str, CsvStream] = {}
        self._events = (path / "events.jsonl").open("a", encoding="utf-8")
        self.status = "running"
        self.started_at = datetime.now(UTC)
        self._recorder: Any = None
        self.recording: dict[str, Any] | None = None

    @classmethod
    def create(cls, parent: Path, name: str, stamp: str | None = None) -> RunFolder:
        """A new folder ``<stamp>-<name>`` in ``parent`` (``stamp`` None: now, UTC)."""
        parent.mkdir(parents=True, exist_ok=True)
        stamp = stamp or datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
        base = parent / f"{stamp}-{name}"
        path, n = base, 1
        while path.exists():
            n += 1
            path = Path(f"{base}-{n}")
        path.mkdir()
        run = cls(path)
        run._write_status("running")
        return run

    def write_config(self, config: dict[str, Any]) -> None:
        write_json(self.path / "config.json", config)

    def stream(self, name: str, columns: Sequence[str]) -> CsvStream:
        if name not in self._streams:
            self._streams[name] = CsvStream(self.path / f"{name}.csv", columns)
        return self._streams[name]

    def attach(self, recorder: Any) -> None:
        """Route :meth:`event` through ``recorder`` (a :class:`~dmadrive.recording.TrialRecorder`
        writing into this folder) until :meth:`finish` closes it."""
        self._recorder = recorder

    def event(self, kind: str, **data: Any) -> None:
        if self._recorder is not None:
            self._recorder.event(kind, data)  # one writer for events.jsonl while recording
            return
        self._events.write(json.dumps(_jsonable({"kind": kind, **data})) + "\n")
        self._events.flush()

    def _write_status(self, status: str, reason: str | None = None) -> None:
        write_json(
            self.path / "status.json",
            {
                "status": status,
                "reason": reason,
                "started_at": self.started_at.isoformat(),
                "updated_at": datetime.now(UTC).isoformat(),
                **({"recording": self.recording} if self.recording is not None else {}),
            },
        )

    def finish(self, status: str, reason: str | None = None, summary: dict[str, Any] | None = None) -> None:
        """Close the recorder and the streams, write status (and summary). Safe to call twice."""
        if self._recorder is not None:
            recorder, self._recorder = self._recorder, None
            # the result into the recording too (its /events channel): a live console shows it
            result = {k: (summary or {}).get(k) for k in _RESULT_FIELDS}
            recorder.event(
                "result",
                {
                    "status": status,
                    **{k: v for k, v in result.items() if isinstance(v, (int, float)) and math.isfinite(v)},
                },
            )
            self.recording = recorder.close()
        for s in self._streams.values():
            s.close()
        if not self._events.closed:
            self._events.close()
        if summary is not None:
            write_json(self.path / "summary.json", {**summary, "status": status, "reason": reason})
        self.status = status
        self._write_status(status, reason)

    def __enter__(self) -> RunFolder:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        if self.status == "running":
            if exc_type is None:
                self.finish("completed")
            elif issubclass(exc_type, (KeyboardInterrupt, asyncio.CancelledError)):
                self.finish("aborted", "interrupted")
            else:
                self.finish("failed", f"{exc_type.__name__}: {exc}")


def load_run(path: str | Path) -> dict[str, Any]:
    """A run folder as plain data: config, status, summary, events and numpy columns.

    ``out["cycles"]``, ``out["force"]``: the CSV columns. ``out["channels"]``: each
    ``trial.mcap`` topic's fields as numpy arrays (plus ``log_time_s``, ``publish_time_s``),
    read without seeking so a truncated recording gives what it holds, and
    ``out["mcap"]`` says whether the file was whole (``complete``) and where reading
    stopped (``error``). Without a ``trial.mcap`` both are ``None``.
    """
    p = Path(path)
    if not p.is_dir():
        raise FileNotFoundError(f"no run folder at {p}")
    out: dict[str, Any] = {"path": p}
    for name in ("config", "status", "summary"):
        f = p / f"{name}.json"
        out[name] = json.loads(f.read_text(encoding="utf-8")) if f.exists() else None
    ev = p / "events.jsonl"
    events = []
    if ev.exists():
        for line in ev.read_text(encoding="utf-8").splitlines():
            try:
                events.append(json.loads(line))
            except json.JSONDecodeError:
                pass  # a truncated last line
    out["events"] = events
    for f in sorted(p.glob("*.csv")):
        out[f.stem] = read_csv(f)
    out["channels"] = out["mcap"] = None
    mcap_path = p / "trial.mcap"
    if mcap_path.exists():
        from .mcap_log import mcap_arrays, read_mcap

        content = read_mcap(mcap_path)
        out["channels"] = mcap_arrays(content)
        out["mcap"] = {"complete": content.complete, "error": content.error, "messages": len(content.messages)}
    return out
