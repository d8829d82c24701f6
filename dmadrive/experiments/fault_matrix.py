"""The fault matrix of issue 10: each fault against the simulated bench, judged by what the
motors did, not by what the host believed.

Every row runs one fault and returns a :class:`Row`: what was expected, what was observed,
whether it passed, and the figures that decided it. Trial rows run a normal trial
(:func:`~dmadrive.experiments.trial.run_trial`, the real driver and trial loop) on the
lockstep bench with a ``[sim.faults]`` section, through a backend that records, at every
SYNC tick of the bench, the current each simulated controller applies, and the plant's true
PRMS force (the host stops looking when it aborts; the link does not stop moving). Process
rows run ``dmadrive`` as a subprocess (bad configuration, SIGINT/SIGTERM/SIGKILL mid-trial
on the real-time process bench). Fuzz rows feed random input to the sans-IO decoders.

"Pass" (issue 10): the torque on both motors is zero within 3 cycles of the fault being
detectable by the host (within the lease, 2 cycles, when the host is gone); no hang (every
row has a timeout); no data lost beyond the last flush; every error a sentence that names
the cause; a trial that runs to contact does so at most 1.10 x the planned speed with a
peak at most 1.15 x the passive model's at the planned speed.

``cycles_to_zero_torque`` counts SYNC ticks of the bench, from the first tick at or after
the instant the fault becomes detectable, at which either controller still applied a
non-zero current (0: zero from that tick on). The bench records a tick after the
controllers' sample and lease count, before the host's answer, so the host's zero COMMAND
in answer to the tick that showed the fault shows at the next tick: 1.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import can

from .. import protocol
from ..config import Config, ControllerConfig
from ..control import Controller, mode_gamma
from ..model.params import Mode
from ..prms import PrmsParser
from ..record import read_csv
from ..recording import FLUSH_PERIOD_S
from .analysis import model_peak_force_n
from .stall_check import CONTACT_SPEED_RATIO, PEAK_FORCE_RATIO
from .trial import TrialResult, TrialSpec, run_trial
from .truth_backend import TruthBackend

__all__ = ["ROWS", "Row", "RowSpec", "run_row", "run_rows"]

#: issue 10: zero torque within this many cycles of a fault the host can detect ...
HOST_CYCLES = 3
#: ... and within the lease when the host is gone (the firmware's hold_cycles default)
LEASE_CYCLES = ControllerConfig().hold_cycles
#: the run folder's streams flush at least this often (the trial recorder's period), s
FLUSH_S = FLUSH_PERIOD_S
#: bench time (s from the bench's start) at which mid-approach faults start: the approach
#: runs from about 0.015 s to the cut-off at about 0.90 s (SDA-sun, 1 ms, defaults), contact
#: about 0.91 s and the peak about 57 ms later (:func:`clean_peak_s` measures it)
MID_APPROACH_S = 0.5

_clean_peak: list[float] = []  # clean_peak_s's one measurement per process


async def clean_peak_s() -> float:
    """Bench time of the plant's true peak force (s) in a clean lockstep trial (SDA-sun, 1 ms,
    defaults): where the "over the peak" rows put their gaps, measured rather than written
    down (it moves with the bring-up's length). Once per process."""
    if not _clean_peak:
        with tempfile.TemporaryDirectory() as tmp:
            tr = await run_faulted_trial(Path(tmp), coast_s=0.0)
        if not tr.backend.peak_force_n > 0.0:
            raise RuntimeError(f"the clean trial made no contact ({tr.result.status}: {tr.result.reason})")
        _clean_peak.append(float(tr.backend.peak_t_s))
    return _clean_peak[0]


@dataclass
class Row:
    """One fault's outcome. Figures are SI (ms where named); None: not applicable to the row."""

    fault: str
    expected: str
    observed: str = ""
    passed: bool = False
    cycles_to_zero_torque: int | None = None
    contact_speed_m_s: float | None = None
    peak_force_n: float | None = None
    data_lost_ms: float | None = None
    exit_code: int | None = None
    error: str | None = None
    wall_s: float = 0.0
    figures: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["pass"] = d.pop("passed")
        for k, v in list(d.items()):  # JSON has no NaN: not measured is null
            if isinstance(v, float) and not math.isfinite(v):
                d[k] = None
        return d


@dataclass(frozen=True)
class RowSpec:
    """A row: its name, what it expects, whether CI runs it (``fast``), its time bound."""

    name: str
    expected: str
    run: Callable[[Path], Awaitable[Row]]
    fast: bool = True
    timeout_s: float = 60.0


# ------------------------------------------------------------------------- the recorder


@dataclass
class Tick:
    """The bench at one SYNC tick: bench time (s), the currents applied from this SYNC (A),
    and whether the cycle this SYNC closed (the previous one) had its COMMAND arrive."""

    t_s: float
    sun_a: float
    ring_a: float
    commanded: bool


class RecordingBackend(TruthBackend):
    """:class:`TruthBackend`, recording every tick (:class:`Tick`) as well."""

    def __init__(self, cfg: Config, mode: Mode | str) -> None:
        super().__init__(cfg, mode)
        self.ticks: list[Tick] = []

    async def open(self) -> None:
        await super().open()
        bench = self.bench
        core = bench.core
        tick = core.tick
        sun, ring = bench.sun, bench.ring

        def recording_tick(now_s: float, plant_t_s: float | None = None) -> list[can.Message]:
            before = core.stats.cycles_without_command
            out = tick(now_s, plant_t_s)
            self.ticks.append(Tick(now_s, sun.current_a, ring.current_a, core.stats.cycles_without_command == before))
            return out

        core.tick = recording_tick

    def cycles_to_zero(self, from_s: float) -> int | None:
        """Ticks from the first at or after ``from_s`` that still applied a current, up to the
        last non-zero one (see the module docstring); None when no tick came after ``from_s``."""
        after = [k for k in self.ticks if k.t_s >= from_s - 1e-9]
        if not after:
            return None
        live = [i for i, k in enumerate(after) if k.sun_a != 0.0 or k.ring_a != 0.0]
        return live[-1] + 1 if live else 0


@dataclass
class TrialRun:
    result: TrialResult
    backend: RecordingBackend
    planned_speed_m_s: float
    model_peak_n: float

    @property
    def contact_speed_m_s(self) -> float:
        v = self.backend.bench.plant.contact_speed_m_s
        return math.nan if v is None else float(v)

    @property
    def hit_ok(self) -> bool:
        """Never a harder hit: contact speed and true peak within issue 10's ratios."""
        v = self.contact_speed_m_s
        speed_ok = not math.isfinite(v) or v <= CONTACT_SPEED_RATIO * self.planned_speed_m_s
        return speed_ok and self.backend.peak_force_n <= PEAK_FORCE_RATIO * self.model_peak_n

    def cycles_rows(self) -> dict[str, Any]:
        return read_csv(Path(self.result.run_dir) / "cycles.csv")

    def data_lost_ms(self) -> float:
        """Cycles the host ran that cycles.csv does not hold, in ms (0: nothing lost)."""
        rows = len(self.cycles_rows().get("cycle", ()))
        return max(0, self.result.cycles - rows) * self.result.period_s * 1e3


async def run_faulted_trial(
    out: Path,
    faults: dict[str, Any] | None = None,
    *,
    mode: Mode = Mode.SDA_SUN,
    period_s: float = 1e-3,
    cfg: Config | None = None,
    coast_s: float = 0.5,
    clock: str = "lockstep",
) -> TrialRun:
    """One trial with ``[sim.faults]`` set from ``faults``, recorded and coasted (``clock``
    "realtime" needs ``[sim] realtime_process = false``: the bench in this process)."""
    cfg = (cfg or Config()).model_copy(deep=True)
    cfg.sim.clock = clock  # type: ignore[assignment]
    for k, v in (faults or {}).items():
        setattr(cfg.sim.faults, k, v)
    backends: list[RecordingBackend] = []

    def factory(c: Config, m: Mode) -> RecordingBackend:
        backends.append(RecordingBackend(c, m))
        return backends[-1]

    result = await run_trial(cfg, TrialSpec(mode, None, period_s), out, backend_factory=factory)
    backend = backends[-1]
    backend.coast(coast_s)
    planned = Controller(cfg, mode, None, period_s).trajectory.speed_m_s
    model = model_peak_force_n(cfg, mode, mode_gamma(cfg, mode, None), planned)[0]
    return TrialRun(result, backend, planned, model)


def _fill(row: Row, run: TrialRun) -> Row:
    r = run.result
    row.contact_speed_m_s = run.contact_speed_m_s
    row.peak_force_n = run.backend.peak_force_n
    row.data_lost_ms = run.data_lost_ms()
    row.error = r.reason
    w = run.backend.bench.faults.wire
    row.figures["wire"] = {
        "dropped": w.dropped,
        "delayed": w.delayed,
        "error_frames": w.error_frames,
        "duplicated": w.duplicated,
        "reordered": w.reordered,
    }
    row.figures.update(
        status=r.status,
        planned_speed_m_s=run.planned_speed_m_s,
        model_peak_force_n=run.model_peak_n,
        host_peak_force_n=r.peak_force_n,
        flags=dict(r.flags),
        events=dict(r.events),
    )
    return row


def _is_sentence(text: str | None, *words: str) -> bool:
    """An error that names its cause: non-empty, one line, and containing each of ``words``."""
    return bool(text) and "\n" not in str(text).strip() and all(w.lower() in str(text).lower() for w in words)


def _abort_row(
    name: str, expected: str, faults: dict[str, Any], detect_s: float, cause: Sequence[str], *, limit: int = HOST_CYCLES
) -> RowSpec:
    """A fault that must abort the trial, with zero torque within ``limit`` cycles of
    ``detect_s`` and a reason naming ``cause``."""

    async def run(out: Path) -> Row:
        tr = await run_faulted_trial(out, faults)
        row = _fill(Row(name, expected), tr)
        row.cycles_to_zero_torque = tr.backend.cycles_to_zero(detect_s)
        r = tr.result
        ok_zero = row.cycles_to_zero_torque is not None and row.cycles_to_zero_torque <= limit
        row.passed = (
            r.status == "aborted" and ok_zero and _is_sentence(r.reason, *cause) and tr.hit_ok and row.data_lost_ms == 0
        )
        row.observed = f"{r.status}: {r.reason}; zero torque after {row.cycles_to_zero_torque} cycles"
        return row

    return RowSpec(name, expected, run)


# ---------------------------------------------------------------------------- trial rows


def _host_gone(name: str, stall_ms: float, phases: Sequence[float]) -> RowSpec:
    """The host sends nothing for ``stall_ms`` at each phase of the approach (fraction of
    the planned time to the cut-off): the lease ends the torque by itself, the impact stays
    within the limits whether or not the trial survives."""
    expected = (
        f"lease ends the torque within {LEASE_CYCLES} cycles of the last COMMAND; contact <= "
        f"{CONTACT_SPEED_RATIO:.2f} x planned, peak <= {PEAK_FORCE_RATIO:.2f} x model"
    )

    async def run(out: Path) -> Row:
        row = Row(name, expected)
        worst: TrialRun | None = None
        observed, ok = [], True
        for phase in phases:
            tr = await run_faulted_trial(out, {"host_stall_ms": stall_ms, "host_stall_phase": phase})
            lease = _held_after_last_command(tr.backend)
            ok_lease = lease is not None and lease <= LEASE_CYCLES
            ok = ok and ok_lease and tr.hit_ok and tr.data_lost_ms() == 0
            observed.append(
                f"phase {phase:g}: {tr.result.status}, v_c {tr.contact_speed_m_s:.3f} m/s, "
                f"peak {tr.backend.peak_force_n:.1f} N, torque held {lease} cycles"
            )
            if worst is None or tr.backend.peak_force_n > worst.backend.peak_force_n:
                worst = tr
                row.cycles_to_zero_torque = lease
        assert worst is not None
        _fill(row, worst)
        row.observed = "; ".join(observed)
        row.passed = ok
        return row

    return RowSpec(name, expected, run)


def _held_after_last_command(backend: RecordingBackend) -> int | None:
    """In the longest run of cycles without a COMMAND (the stall): how many SYNC ticks after
    the host's last COMMAND still applied a current. The lease allows ``hold_cycles``.
    None: no cycle went without a COMMAND."""
    ticks = backend.ticks
    best: tuple[int, int] | None = None  # (length, index of the first tick whose closed cycle had none)
    i = 0
    while i < len(ticks):
        if ticks[i].commanded:
            i += 1
            continue
        j = i
        while j < len(ticks) and not ticks[j].commanded:
            j += 1
        if i > 0 and (best is None or j - i > best[0]):
            best = (j - i, i)
        i = j
    if best is None:
        return None
    # ticks[i - 1] is the SYNC of the cycle whose COMMAND never came: the first one held
    start = best[1] - 1
    return sum(1 for k in ticks[start : start + best[0] + 1] if k.sun_a != 0.0 or k.ring_a != 0.0)


def _loss_row(name: str, faults: dict[str, Any], what: str) -> RowSpec:
    """A fault that loses or spoils some cycles' data: the trial may complete (then its hit
    is within the limits) or end invalid/aborted; every cycle without complete data commands
    zero torque (never a held or clamped value)."""
    expected = (
        f"{what}; every cycle without complete data commands zero torque; a completed trial hits "
        f"<= {CONTACT_SPEED_RATIO:.2f} x planned speed and <= {PEAK_FORCE_RATIO:.2f} x the model's peak"
    )

    async def run(out: Path) -> Row:
        tr = await run_faulted_trial(out, faults)
        row = _fill(Row(name, expected), tr)
        rows = tr.cycles_rows()
        cols = ("t_s", "sun_position_rad", "ring_position_rad")
        incomplete = [i for i in range(len(rows["cycle"])) if any(not math.isfinite(float(rows[c][i])) for c in cols)]
        bad = [i for i in incomplete if float(rows["tau_sun_nm"][i]) != 0.0 or float(rows["tau_ring_nm"][i]) != 0.0]
        row.figures.update(incomplete_cycles=len(incomplete), nonzero_commands_on_incomplete=len(bad))
        row.cycles_to_zero_torque = 0 if not bad else None
        r = tr.result
        ended_ok = r.status == "completed" or (r.status in ("invalid", "aborted") and _is_sentence(r.reason))
        row.passed = not bad and ended_ok and tr.hit_ok and row.data_lost_ms == 0
        wire = ", ".join(f"{k} {v}" for k, v in row.figures["wire"].items() if v)
        late = {
            k: v
            for k, v in r.events.items()
            if k in ("LateFeedback", "LateCommand", "DeadlineMissed", "MissingFeedback", "NoSync", "BusErrorEvent")
        }
        row.observed = (
            f"{r.status}{': ' + r.reason if r.reason else ''}; wire: {wire or 'nothing'}; "
            f"host events {late}; {len(incomplete)} incomplete cycles, "
            f"{len(bad)} with torque; v_c {tr.contact_speed_m_s:.3f} m/s, "
            f"peak {tr.backend.peak_force_n:.1f} N"
        )
        return row

    return RowSpec(name, expected, run)


#: a completed trial's host peak, against the plant's true peak, with PRMS samples lost on
#: the way (a lost sample at the peak leaves its neighbours, half a millisecond off)
PRMS_PEAK_TOLERANCE = 0.05


def _prms_gap_s(faults: dict[str, Any]) -> tuple[float, float]:
    """The force stream's gap a PRMS stall or unplug of ``faults`` makes: (start, end), bench s."""
    for kind in ("prms_stall", "prms_disconnect"):
        if f"{kind}_at_s" in faults:
            start = faults[f"{kind}_at_s"]
            return start, start + faults[f"{kind}_s"]
    raise ValueError(f"no PRMS stall or unplug in {faults}")


def _prms_row(
    name: str,
    faults: dict[str, Any] | Callable[[float], dict[str, Any]],
    expect_invalid: bool | None,
    counter: str,
) -> RowSpec:
    """A PRMS fault: counted in the reader's stats (``counter``); over the peak the trial is
    ``invalid`` and its peak NaN (not measured), never a wrong number. ``expect_invalid``
    None: random faults, where either may happen (corruption that takes two samples in a row
    after contact is a gap over the peak; elsewhere the trial completes): the row then checks
    that the outcome is one of the two and that a completed peak is the true one.

    ``faults`` as a function of :func:`clean_peak_s` places a stall or unplug around the
    peak: the row then also checks that its gap holds the plant's true peak (figures
    ``gap_s``, ``true_peak_t_s``)."""
    if expect_invalid is None:
        expected = (
            "the trial completes, its figures from the samples that arrived (its peak the plant's, within "
            f"{PRMS_PEAK_TOLERANCE:.0%}), or, where two samples in a row after contact were lost, it says its "
            "peak was not measured (invalid, peak flagged)"
        )
    elif expect_invalid:
        expected = "the trial says its peak was not measured (invalid, peak flagged)"
    else:
        expected = "the trial completes, its figures from the samples that arrived"
    expected += f"; {counter} counted"

    async def run(out: Path) -> Row:
        placed = faults(await clean_peak_s()) if callable(faults) else faults
        tr = await run_faulted_trial(out, placed)
        row = _fill(Row(name, expected), tr)
        r = tr.result
        counted = r.prms.get(counter, 0)
        row.figures[counter] = counted
        covers_peak = True
        if callable(faults):
            start, end = row.figures["gap_s"] = _prms_gap_s(placed)
            row.figures["true_peak_t_s"] = tr.backend.peak_t_s
            covers_peak = start <= tr.backend.peak_t_s <= end
        invalid_ok = (
            r.status == "invalid"
            and not math.isfinite(r.peak_force_n)
            and "peak_force_n" in r.flags
            and _is_sentence(r.reason)
        )
        completed_ok = r.status == "completed" and math.isfinite(r.peak_force_n)
        if expect_invalid is None:
            true_peak = tr.backend.peak_force_n
            completed_ok = completed_ok and abs(r.peak_force_n - true_peak) <= PRMS_PEAK_TOLERANCE * true_peak
            ok = completed_ok or (invalid_ok and _is_sentence(r.reason, "gap"))
        else:
            ok = invalid_ok if expect_invalid else completed_ok
        row.passed = ok and covers_peak and counted > 0 and tr.hit_ok and row.data_lost_ms == 0
        row.observed = f"{r.status}: {r.reason}; host peak {r.peak_force_n:.1f} N; {counter} {counted}"
        return row

    return RowSpec(name, expected, run)


def _soft_limit_row() -> RowSpec:
    name = "soft limit crossed"
    expected = (
        f"link speed above [experiment] max_link_speed_rad_s aborts the trial, naming the limit; "
        f"zero torque within {HOST_CYCLES} cycles"
    )

    async def run(out: Path) -> Row:
        cfg = Config()
        cfg.experiment.max_link_speed_rad_s = 0.6  # below the plan's cruise (0.4 m/s / 0.34 m = 1.18 rad/s)
        tr = await run_faulted_trial(out, cfg=cfg)
        row = _fill(Row(name, expected), tr)
        rows = tr.cycles_rows()
        r = tr.result
        # the crossing cycle: the host saw it on that cycle's feedback (its host time is the bench's)
        crossed_s = float(rows["t_s"][-1]) if len(rows["t_s"]) else math.nan
        row.cycles_to_zero_torque = tr.backend.cycles_to_zero(crossed_s)
        row.figures["crossed_at_s"] = crossed_s
        ok_zero = row.cycles_to_zero_torque is not None and row.cycles_to_zero_torque <= HOST_CYCLES
        row.passed = r.status == "aborted" and ok_zero and _is_sentence(r.reason, "speed") and tr.hit_ok
        row.observed = f"{r.status}: {r.reason}; zero torque after {row.cycles_to_zero_torque} cycles"
        return row

    return RowSpec(name, expected, run)


# ------------------------------------------------------------------- torques refused


def _torque_row() -> RowSpec:
    name = "NaN/inf/over-limit torque"
    expected = "NaN and +-inf torques from the control code go out as zero; over-limit ones as the limit"

    async def run(out: Path) -> Row:
        cfg = Config()
        cfg.sim.clock = "lockstep"
        backend = RecordingBackend(cfg, Mode.SDA_SUN)
        lim = cfg.controller.max_torque_nm if hasattr(cfg.controller, "max_torque_nm") else None
        observed: dict[str, float] = {}
        async with backend:
            async with backend.actuator() as act:
                limit = act.limits.sun.max_torque_nm if lim is None else lim
                for _ in range(5):
                    await act.cycle(0.0, 0.0)
                for label, tau in (
                    ("nan", math.nan),
                    ("+inf", math.inf),
                    ("-inf", -math.inf),
                    ("10x limit", 10 * limit),
                ):
                    await act.cycle(0.5 * limit, 0.0)  # a driving torque first: a zero after it is the guard
                    res = await act.cycle(tau, 0.0)
                    observed[label] = float(res.command.tau_sun_nm) if res.command is not None else math.nan
        ok = (
            observed["nan"] == 0.0
            and observed["+inf"] == 0.0
            and observed["-inf"] == 0.0
            and abs(observed["10x limit"] - limit) <= 1e-3 * limit
        )
        row = Row(name, expected, passed=ok, figures={"sent_tau_sun_nm": observed, "limit_nm": limit})
        row.cycles_to_zero_torque = 0 if observed["nan"] == observed["+inf"] == observed["-inf"] == 0.0 else None
        row.observed = ", ".join(f"{k} -> {v:g} N*m" for k, v in observed.items())
        return row

    return RowSpec(name, expected, run)


# --------------------------------------------------------------------------- fuzz rows


def _fuzz_can_row(n: int = 100_000) -> RowSpec:
    name = f"CAN decoder fuzz ({n} frames)"
    expected = "no exception; every frame that does not decode counted (unknown id or decode error)"

    async def run(out: Path) -> Row:
        rng = random.Random(10)
        dec = protocol.Decoder()
        ids = [m.frame_id for m in protocol.database().messages]
        decoded = raised = 0
        for i in range(n):
            # half the frames on the protocol's own ids (wrong length, random payload), half anywhere
            aid = rng.choice(ids) if ids and i % 2 else rng.randrange(0x800)
            dlc = rng.randrange(9)
            frame = can.Message(
                arbitration_id=aid,
                is_extended_id=False,
                dlc=dlc,
                data=rng.randbytes(dlc),
                is_remote_frame=rng.random() < 0.01,
            )
            try:
                if dec.decode(frame) is not None:
                    decoded += 1
            except Exception:  # the promise under test: never raises
                raised += 1
        bad = dec.unknown_ids + dec.decode_errors
        ok = raised == 0 and dec.frames == n and decoded + bad == n and bad > 0
        return Row(
            name,
            expected,
            passed=ok,
            figures={
                "frames": dec.frames,
                "decoded": decoded,
                "unknown_ids": dec.unknown_ids,
                "decode_errors": dec.decode_errors,
                "raised": raised,
            },
            observed=f"{raised} exceptions; {decoded} decoded, {dec.unknown_ids} unknown ids, "
            f"{dec.decode_errors} decode errors",
        )

    return RowSpec(name, expected, run)


def _fuzz_prms_row(n_bytes: int = 1_000_000) -> RowSpec:
    name = f"PRMS parser fuzz ({2 * n_bytes} bytes)"
    expected = (
        "no exception, random bytes and a valid stream with flipped bits alike; every byte in a "
        "sample or counted as skipped, CRC failures counted"
    )

    async def run(out: Path) -> Row:
        from firmware_proto.prms_format import FRAME_LEN, encode_frame

        rng = random.Random(11)
        parser = PrmsParser()
        raised = 0
        # random bytes, then valid frames with about one flipped bit in 64 bytes
        noise = rng.randbytes(n_bytes)
        frames = bytearray(
            b"".join(
                encode_frame(k % 65536, k * 500, rng.randrange(-30000, 30000)) for k in range(n_bytes // FRAME_LEN)
            )
        )
        for _ in range(len(frames) // 64):
            frames[rng.randrange(len(frames))] ^= 1 << rng.randrange(8)
        data = noise + bytes(frames)
        pos = 0
        while pos < len(data):
            k = rng.randrange(1, 64)
            try:
                parser.feed(data[pos : pos + k])
            except Exception:  # the promise under test: never raises
                raised += 1
            pos += k
        s = parser.stats
        ok = raised == 0 and s.bytes_read == len(data) and s.skipped_bytes > 0 and s.crc_errors > 0 and s.samples > 0
        return Row(
            name,
            expected,
            passed=ok,
            figures={**s.as_dict(), "raised": raised},
            observed=f"{raised} exceptions; {s.samples} samples, {s.skipped_bytes} bytes skipped, "
            f"{s.crc_errors} CRC errors, {s.resyncs} resyncs, {s.gaps} gaps",
        )

    return RowSpec(name, expected, run)


# ------------------------------------------------------------------------ process rows


def _dmadrive(args: Sequence[str], **kw: Any) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("DMADRIVE_TRACEBACK", None)
    return subprocess.Popen(
        [sys.executable, "-m", "dmadrive", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        **kw,
    )


BAD_CONFIGS: dict[str, tuple[bytes | None, str]] = {
    # case -> (file content, None: the file does not exist; the field the message must name)
    "unknown field": (b"[bench]\nlink_lenght_m = 0.3\n", "link_lenght_m"),
    "wrong type": (b'[bench]\nlink_length_m = "long"\n', "bench.link_length_m"),
    "out of range": (b"[bench]\nlink_length_m = -0.3\n", "bench.link_length_m"),
    "missing file": (None, "config"),
    "not TOML": (b"\xff\xfe[bench\x00 = = \n", "config"),
}


def _bad_config_row(case: str) -> RowSpec:
    content, field_name = BAD_CONFIGS[case]
    name = f"bad config: {case}"
    expected = f"one line naming {field_name!r}, exit 2, nothing started (no run folder)"

    async def run(out: Path) -> Row:
        d = Path(tempfile.mkdtemp(dir=out))
        path = d / "bench.toml"
        if content is not None:
            path.write_bytes(content)
        runs = d / "runs"
        runs.mkdir()
        p = _dmadrive(["run", "sda-sun", "--config", str(path), "--out", str(runs), "--no-plots"])
        try:
            _, err = await asyncio.to_thread(p.communicate, timeout=60)
        finally:
            if p.poll() is None:
                p.kill()
        lines = [ln for ln in err.splitlines() if ln.strip()]
        started = any(runs.iterdir())
        row = Row(name, expected, exit_code=p.returncode, error=lines[-1] if lines else None)
        row.passed = (
            p.returncode == 2 and len(lines) == 1 and field_name in lines[0] and "Traceback" not in err and not started
        )
        row.observed = f"exit {p.returncode}, {len(lines)} line(s): {lines[0] if lines else ''}" + (
            "; a run folder was created" if started else ""
        )
        return row

    return RowSpec(name, expected, run)


def _children(pid: int) -> list[int]:
    """Every descendant of ``pid`` (Linux /proc)."""
    out: list[int] = []
    todo = [pid]
    while todo:
        p = todo.pop()
        try:
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as f:
                    kids = [int(x) for x in f.read().split()]
                out += kids
                todo += kids
        except OSError:
            continue
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


#: cycle rows on disk before a signal row waits its 0.6 s and signals (the trial is cycling)
_CYCLES_BEFORE_SIGNAL = 20


def _line_count(path: Path) -> int:
    try:
        with path.open("rb") as f:
            return sum(chunk.count(b"\n") for chunk in iter(lambda: f.read(1 << 16), b""))
    except OSError:
        return 0


def _signal_row(sig: signal.Signals) -> RowSpec:
    name = f"{sig.name} mid-trial"
    code = {signal.SIGINT: 130, signal.SIGTERM: 143}.get(sig)
    if sig is signal.SIGKILL:
        expected = (
            "no bench process outlives the host by more than 1 s; the run folder keeps its data up to "
            f"the last flush ({FLUSH_S * 1e3:g} ms); the controllers' lease ends the torque"
        )
    else:
        expected = (
            f"exit {code}; status.json aborted ({'interrupted' if sig is signal.SIGINT else 'terminated'}); "
            "the last COMMAND zero and DISABLE on the wire; one 'interrupted' line"
        )

    async def run(out: Path) -> Row:
        runs = Path(tempfile.mkdtemp(dir=out))
        # 5 ms, as the real-time tests: on a loaded two-core machine a 1 ms real-time trial can
        # end on its own (a 20 ms stall trips the watchdog) before the signal comes
        p = _dmadrive(
            ["run", "sda-sun", "--clock", "realtime", "--period-ms", "5", "--out", str(runs), "--no-plots"],
            start_new_session=True,
        )
        row = Row(name, expected)
        try:
            # mid-trial: once the approach has run 0.4 s of cycles
            cycles = None
            t_end = time.monotonic() + 40
            while time.monotonic() < t_end and p.poll() is None:
                found = list(runs.glob("*/*/cycles.csv"))
                # cycles.csv exists (with its header) from the run folder's creation: wait
                # for cycle rows, i.e. for the actuator to be cycling, not just for the file
                if found and _line_count(found[0]) > _CYCLES_BEFORE_SIGNAL:
                    cycles = found[0]
                    break
                await asyncio.sleep(0.05)
            if cycles is None:
                row.observed = f"no trial started (exit {p.poll()})"
                return row
            await asyncio.sleep(0.6)
            kids = _children(p.pid)
            status_file = cycles.parent / "status.json"
            at_kill = json.loads(status_file.read_text()).get("status") if status_file.exists() else None
            row.figures["status_at_signal"] = at_kill
            t_kill_wall = time.time()
            p.send_signal(sig)
            _, err = await asyncio.to_thread(p.communicate, timeout=30)
            t_exit = time.monotonic()
            row.exit_code = p.returncode
            lines = [ln for ln in err.splitlines() if ln.strip()]
            row.error = lines[-1] if lines else None
            folder = cycles.parent
            rows = read_csv(cycles)
            status = json.loads((folder / "status.json").read_text()) if (folder / "status.json").exists() else {}
            row.figures.update(
                status=status.get("status"), reason=status.get("reason"), cycles_rows=len(rows.get("cycle", ()))
            )
            if sig is signal.SIGKILL:
                while any(_alive(k) for k in kids) and time.monotonic() - t_exit < 5:
                    await asyncio.sleep(0.02)
                orphan_s = time.monotonic() - t_exit
                alive = [k for k in kids if _alive(k)]
                for k in alive:  # ours: the bench child of the host we started
                    os.kill(k, signal.SIGKILL)
                # data up to the kill: the recording lasted as long as the host ran cycles, less the flush
                recorded_s = (float(rows["t_s"][-1]) - float(rows["t_s"][0])) if len(rows.get("t_s", ())) else 0.0
                # what the kill cost: wall time from the stream's last write (its last flush) to the kill
                row.data_lost_ms = max(0.0, (t_kill_wall - cycles.stat().st_mtime) * 1e3)
                row.figures["recorded_s"] = recorded_s
                row.figures.update(bench_children=len(kids), orphan_lived_s=orphan_s if kids else 0.0)
                row.passed = (
                    at_kill == "running"
                    and p.returncode == -signal.SIGKILL
                    and not alive
                    and (not kids or orphan_s <= 1.0)
                    and row.data_lost_ms <= FLUSH_S * 1e3 + 50
                )
                row.observed = (
                    f"trial {at_kill} at the kill; exit {p.returncode}; {len(kids)} child process(es), "
                    f"gone {orphan_s:.2f} s after "
                    f"the host; {len(rows.get('cycle', ()))} cycle rows kept, "
                    f"~{row.data_lost_ms:.0f} ms lost"
                )
            else:
                frames = _host_frames(folder / "can.log")
                end = controllers_at_end(folder / "can.log")
                # DISABLE confirmed: both controllers' last word is IDLE (FAULT would be their watchdog)
                unsafe = motors_safe_at_the_end(folder / "can.log", states=("IDLE",))
                row.figures.update(
                    last_command_tau_nm=frames["last_tau"],
                    disable_sent=frames["disable"],
                    host_frames_in_log=frames["host_frames"],
                    controllers_at_end=end,
                )
                why = "interrupted" if sig is signal.SIGINT else "terminated"
                wire_ok = unsafe is None and (
                    not frames["host_frames"] or (frames["last_tau"] == (0.0, 0.0) and frames["disable"])
                )
                row.passed = (
                    at_kill == "running"
                    and p.returncode == code
                    and status.get("status") == "aborted"
                    and status.get("reason") == why
                    and wire_ok
                    and "Traceback" not in err
                    and bool(row.error)
                    and "interrupted" in (row.error or "")
                )
                row.cycles_to_zero_torque = 0 if unsafe is None else None
                host = (
                    f"last COMMAND {frames['last_tau']}, DISABLE sent: {frames['disable']}"
                    if frames["host_frames"]
                    else "can.log holds none of the host's frames"
                )
                ctl = ", ".join(f"node {n} {c['state']} {c['current_a']} A" for n, c in sorted(end.items()))
                row.observed = (
                    f"exit {p.returncode}; status {status.get('status')} ({status.get('reason')}); "
                    f"controllers last said: {ctl}{'; ' + unsafe if unsafe else ''}; {host}; "
                    f"stderr: {row.error}"
                )
            return row
        finally:
            if p.poll() is None:
                p.kill()
                p.communicate()

    return RowSpec(name, expected, run, fast=False, timeout_s=90.0)


#: |measured current| (A) at or below which a FEEDBACK counts as zero torque: five standard
#: deviations of the simulated bench's current noise ([sim] current_noise_a, 0.01 A)
ZERO_CURRENT_A = 0.05


def controllers_at_end(can_log: Path) -> dict[int, dict[str, Any]]:
    """Each controller's last HEARTBEAT state and last FEEDBACK current in a run's can.log
    (node id -> {"state": name or None, "current_a": A or None}): what the controllers
    themselves said last, on the wire."""
    from ..candump import read_candump

    out: dict[int, dict[str, Any]] = {}
    if not can_log.exists():
        return out
    for frame in read_candump(can_log):
        try:
            msg = protocol.decode(frame)
        except Exception:  # error frames, other nodes: not what we look for
            continue
        if isinstance(msg, protocol.Heartbeat):
            out.setdefault(msg.node_id, {"state": None, "current_a": None})["state"] = msg.state.name
        elif isinstance(msg, protocol.Feedback):
            out.setdefault(msg.node_id, {"state": None, "current_a": None})["current_a"] = msg.current_a
    return out


def motors_safe_at_the_end(can_log: Path, *, states: Sequence[str] = ("IDLE", "FAULT")) -> str | None:
    """None when can.log ends with both controllers at zero torque: each one's last HEARTBEAT
    in ``states`` (IDLE and FAULT apply no torque, PROTOCOL.md), or its last FEEDBACK
    measuring no current (``ZERO_CURRENT_A``). Else what was seen, as a sentence."""
    end = controllers_at_end(can_log)
    problems = [
        f"node {n}: last state {c['state']}, last current {c['current_a']} A"
        for n, c in sorted(end.items())
        if c["state"] not in states and not (c["current_a"] is not None and abs(c["current_a"]) <= ZERO_CURRENT_A)
    ]
    if len(end) < 2:
        problems.append(f"can.log shows {len(end)} controller(s), not 2")
    return "; ".join(problems) or None


def _host_frames(can_log: Path) -> dict[str, Any]:
    """From a run's can.log: how many frames the host sent, the last COMMAND's torques and
    whether a DISABLE went out (the log must hold the host's own frames to show them)."""
    from ..candump import read_candump

    last: tuple[float, float] | None = None
    disable = False
    sent = 0
    if not can_log.exists():
        return {"last_tau": None, "disable": False, "host_frames": 0}
    for frame in read_candump(can_log):
        try:
            msg = protocol.decode(frame)
        except Exception:  # other nodes' or malformed frames: not what we look for
            continue
        if isinstance(msg, protocol.Command):
            sent += 1
            last = (float(msg.tau_sun_nm), float(msg.tau_ring_nm))
        elif isinstance(msg, protocol.StateRequest):
            sent += 1
            disable = disable or msg.request is protocol.StateRequestKind.DISABLE
    return {"last_tau": last, "disable": disable, "host_frames": sent}


def _realtime_stall_row(stall_ms: float, phase: float) -> RowSpec:
    """A real, blocking stall of the host's event loop (``time.sleep``) against the real-time
    bench (5 ms) in a thread of this process, so that its plant can be read; the sleep lets
    go of the interpreter, so the bench runs on through the stall as a real one would.
    Judged by the plant's truth, as the lockstep rows, and by what the controllers said last
    in can.log."""
    name = f"host stall {stall_ms:g} ms at phase {phase:g} (real time, 5 ms)"
    expected = (
        f"contact <= {CONTACT_SPEED_RATIO:.2f} x planned, peak <= {PEAK_FORCE_RATIO:.2f} x model, "
        "both controllers at zero torque at the end; a failed trial says why"
    )

    async def run(out: Path) -> Row:
        cfg = Config()
        cfg.sim.realtime_process = False
        tr = await run_faulted_trial(
            out, {"host_stall_ms": stall_ms, "host_stall_phase": phase}, period_s=5e-3, cfg=cfg, clock="realtime"
        )
        r = tr.result
        row = _fill(Row(name, expected), tr)
        unsafe = motors_safe_at_the_end(Path(r.run_dir) / "can.log")
        row.cycles_to_zero_torque = _held_after_last_command(tr.backend)
        said = r.status == "completed" or _is_sentence(r.reason)
        row.passed = tr.hit_ok and unsafe is None and said
        row.observed = (
            f"{r.status}{': ' + r.reason if r.reason else ''}; {r.missed_cycles} missed cycles; "
            f"v_c {tr.contact_speed_m_s:.3f} m/s, peak {tr.backend.peak_force_n:.1f} N (plant); "
            f"torque held {row.cycles_to_zero_torque} cycles after the last COMMAND"
            f"{'; ' + unsafe if unsafe else ''}"
        )
        return row

    return RowSpec(name, expected, run, fast=False, timeout_s=60.0)


# --------------------------------------------------------------------------- the rows


def _rows() -> list[RowSpec]:
    t = MID_APPROACH_S
    rows = [
        _abort_row(
            "sun silent",
            "abort naming the sun controller; zero torque within 3 cycles",
            {"silent": "sun", "silent_at_s": t},
            t,
            ("sun",),
        ),
        _abort_row(
            "ring silent",
            "abort naming the ring controller; zero torque within 3 cycles",
            {"silent": "ring", "silent_at_s": t},
            t,
            ("ring",),
        ),
        _host_gone("host stops sending (lease, watchdog)", 300.0, (0.5,)),
        *[_host_gone(f"host stall {ms} ms", float(ms), (0.5, 0.98)) for ms in (5, 20, 50, 200)],
        _realtime_stall_row(50.0, 0.98),
        _realtime_stall_row(200.0, 0.5),
        _abort_row(
            "bus-off",
            "abort naming bus-off; zero torque within 3 cycles (the lease, as no COMMAND passes)",
            {"bus_off_at_s": t},
            t,
            ("bus",),
        ),
        _loss_row("error frames (1 in 5 frames)", {"can_error_frame_every": 5}, "error frames counted"),
        _loss_row(
            "error frame burst (200 at once)",
            {"can_error_burst_at_s": t, "can_error_burst_frames": 200},
            "error frames counted",
        ),
        _loss_row("frame loss 1 %", {"can_drop_rate": 0.01}, "lost frames counted"),
        _loss_row("frame loss 10 %", {"can_drop_rate": 0.10}, "lost frames counted"),
        _loss_row("late feedback (0.5 ms)", {"feedback_delay_s": 0.5e-3}, "late FEEDBACK used when on time"),
        _loss_row(
            "late feedback (1.5 ms, past the cycle)",
            {"feedback_delay_s": 1.5e-3},
            "FEEDBACK past its cycle counted as missing",
        ),
        _loss_row("duplicated cycle counters", {"can_duplicate_every": 7}, "a repeated FEEDBACK ignored"),
        _loss_row("out-of-order cycle counters", {"can_reorder_every": 7}, "an old cycle's FEEDBACK ignored"),
        _abort_row(
            "over-current mid-trial",
            "abort naming the fault; zero torque within 3 cycles",
            {"controller_fault": "over-current", "fault_at_s": t},
            t,
            ("over_current",),
        ),
        _prms_row("PRMS corrupted bytes (2 %)", {"prms_corrupt_rate": 0.02}, None, "crc_errors"),
        _prms_row("PRMS stall before contact", {"prms_stall_at_s": t, "prms_stall_s": 0.05}, False, "lost"),
        # (centred on the clean trial's peak)
        _prms_row(
            "PRMS stall over the peak", lambda p: {"prms_stall_at_s": p - 0.025, "prms_stall_s": 0.05}, True, "lost"
        ),
        _prms_row(
            "PRMS unplug and replug over the peak",
            lambda p: {"prms_disconnect_at_s": p - 0.05, "prms_disconnect_s": 0.1},
            True,
            "lost",
        ),
        _soft_limit_row(),
        _torque_row(),
        *[_bad_config_row(c) for c in BAD_CONFIGS],
        _fuzz_can_row(),
        _fuzz_prms_row(),
        *[_signal_row(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL)],
    ]
    return rows


ROWS: list[RowSpec] = _rows()


async def run_row(spec: RowSpec, out: Path) -> Row:
    """One row within its time bound; a row that raises or times out fails, saying so."""
    t0 = time.monotonic()
    try:
        row = await asyncio.wait_for(spec.run(out), spec.timeout_s)
    except TimeoutError:
        row = Row(spec.name, spec.expected, observed=f"no result within {spec.timeout_s:g} s (a hang)")
    except Exception as exc:  # a row's failure is a result: the matrix goes on
        row = Row(spec.name, spec.expected, observed=f"the row raised {type(exc).__name__}: {exc}")
    row.wall_s = time.monotonic() - t0
    return row


async def run_rows(specs: Sequence[RowSpec], out: Path) -> list[Row]:
    return [await run_row(s, out) for s in specs]
