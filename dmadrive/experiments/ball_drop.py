"""The drop test: a known mass dropped onto the PRMS target, recorded through the PRMS reader only.

Labs characterise an impact target this way: the force trace of a known mass arriving at a
known speed fixes the target's soft layer and plate (``dmadrive identify`` fits them). No
motor is enabled and no CAN bus is opened. On the simulated bench the falling mass is the
target's plant (:mod:`sim_backend.drop`); on hardware the recording is whatever the target
sees, so the mass is dropped by hand while it waits (up to ``timeout_s``).

The trial records until the force has been above :data:`CONTACT_THRESHOLD_N` for
``[experiment] record_after_contact_s``, and writes a run folder like every trial
(``config.json``, ``status.json``, ``events.jsonl``, ``force.csv`` streamed) plus
``trace.csv``: ``t_s,force_n`` on the device's clock from the first sample, the input of
``dmadrive identify``. Its ``summary.json`` holds the drop (mass, speed, height, k_h),
the measured peak and time to peak, what the model predicts for the configured target,
and on the simulated bench the truth (its exact contact instant and target).
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..backend import ForceOnlyBackend
from ..config import Config, config_to_dict
from ..model import STANDARD_GRAVITY_M_S2, TargetParams
from ..model.collision import closed_form_collision, simulate_collision
from ..record import RunFolder
from .analysis import first_contact_s, peak_after

CONTACT_THRESHOLD_N = 2.0
#: the trace kept in trace.csv starts this long before the first contact, s
LEAD_S = 0.05
#: the simulated device goes on this much longer than the trial needs, s
SIM_MARGIN_S = 0.2
TRACE_COLUMNS = ("t_s", "force_n")
FORCE_COLUMNS = ("t_s", "device_t_s", "force_n", "seq")
_WRAP_S = 2**32 * 1e-6  # the device timestamp wraps at 2**32 µs


@dataclass(frozen=True)
class DropSpec:
    """One drop: the mass (kg) and its speed at contact (m/s); ``height_m`` the free-fall
    height that gives it; ``timeout_s`` how long to wait for contact (device time)."""

    mass_kg: float
    speed_m_s: float
    timeout_s: float = 10.0

    @property
    def height_m(self) -> float:
        return self.speed_m_s**2 / (2.0 * STANDARD_GRAVITY_M_S2)

    @property
    def name(self) -> str:
        return f"ball-drop-m{self.mass_kg:g}kg-v{self.speed_m_s:.3g}ms"


@dataclass
class DropResult:
    """The figures of one drop (SI units; NaN where not measured). ``contact_time_s`` is
    on trace.csv's clock; ``model_*`` the switching model's and the closed form's peak for
    the configured target."""

    status: str
    reason: str | None
    mass_kg: float
    speed_m_s: float
    height_m: float
    k_h_n_per_m: float
    samples: int
    rate_hz: float
    contact_time_s: float
    peak_force_n: float
    time_to_peak_s: float
    model_peak_force_n: float
    model_time_to_peak_s: float
    closed_form_peak_force_n: float
    run_dir: str
    trace_csv: str
    truth: dict[str, float] | None = None
    prms: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _unwrap(t_s: np.ndarray) -> np.ndarray:
    """Device timestamps without their 2**32 µs wrap-around."""
    steps = np.concatenate([[0.0], np.cumsum(np.diff(t_s) < -0.5 * _WRAP_S) * _WRAP_S])
    return t_s + steps


async def _record(
    backend: ForceOnlyBackend, spec: DropSpec, after_s: float, stream: Any, times: list[float], forces: list[float]
) -> str | None:
    """Read samples until ``after_s`` past the first contact; the reason if it never came."""
    assert backend.force is not None
    first: float | None = None
    end: float | None = None
    async for s in backend.force.samples():
        t = s.timestamp_us * 1e-6
        times.append(t)
        forces.append(s.force_n)
        stream.write((f"{t:.6f}", f"{t:.6f}", f"{s.force_n:.4f}", s.seq))
        first = t if first is None else first
        if end is None and s.force_n > CONTACT_THRESHOLD_N:
            end = t + after_s
        if end is not None and t >= end:
            return None
        if end is None and t - first > spec.timeout_s:
            return f"no contact: the force never rose above {CONTACT_THRESHOLD_N} N within {spec.timeout_s:g} s"
    return None if end is not None else "no contact: the force stream ended first"


def _model(cfg: Config, spec: DropSpec) -> tuple[float, float, float]:
    target: TargetParams = cfg.target.params()
    sim = simulate_collision(spec.mass_kg, target, spec.speed_m_s, gravity=True)
    closed = closed_form_collision(spec.mass_kg, target, spec.speed_m_s, gravity=True)
    return sim.peak_force_n, sim.time_to_peak_s, closed.peak_force_n


async def run_ball_drop(
    cfg: Config,
    spec: DropSpec,
    out_dir: Path,
    *,
    backend_kind: str | None = None,
    noise_n: float = 0.0,
) -> DropResult:
    """Record one drop into a new run folder under ``out_dir`` and return its figures.

    ``noise_n``: the simulated load cell's noise, N (the simulated bench only)."""
    if not (spec.mass_kg > 0 and spec.speed_m_s > 0 and spec.timeout_s > 0):
        raise ValueError(f"drop: mass, speed and timeout must be > 0, got {spec}")
    run = RunFolder.create(out_dir, spec.name)
    run.write_config(config_to_dict(cfg))
    after = cfg.experiment.record_after_contact_s
    # the simulated device: from release to contact, then the recording, then a margin
    record_s = spec.speed_m_s / STANDARD_GRAVITY_M_S2 + after + SIM_MARGIN_S + 0.05
    backend = ForceOnlyBackend(
        cfg, backend_kind, mass_kg=spec.mass_kg, speed_m_s=spec.speed_m_s, record_s=record_s, noise_n=noise_n
    )
    force_csv = run.stream("force", FORCE_COLUMNS)
    times: list[float] = []
    forces: list[float] = []
    status, reason = "completed", None
    prms: dict[str, int] = {}
    truth: dict[str, float] | None = None
    try:
        async with backend:
            run.event("started", backend=backend.describe(), mass_kg=spec.mass_kg, speed_m_s=spec.speed_m_s)
            reason = await _record(backend, spec, after, force_csv, times, forces)
            assert backend.force is not None
            prms = backend.force.stats.as_dict()
            truth = backend.ground_truth()
    except (KeyboardInterrupt, asyncio.CancelledError):
        run.event("aborted", reason="interrupted")
        run.finish("aborted", "interrupted")
        raise
    except BaseException as exc:
        run.finish("failed", f"{type(exc).__name__}: {exc}")
        raise
    if reason is not None:
        status = "aborted"
        run.event("aborted", reason=reason)

    t_dev = _unwrap(np.asarray(times, dtype=float))
    f = np.asarray(forces, dtype=float)
    origin = float(t_dev[0]) if t_dev.size else 0.0
    t = t_dev - origin
    nan = math.nan
    t_c = first_contact_s(t, f, CONTACT_THRESHOLD_N) if t.size else None
    peak = ttp = nan
    if t_c is not None:
        peak, t_peak = peak_after(t, f, t_c)
        ttp = t_peak - t_c
        run.event("contact", t_s=t_c, peak_force_n=peak)
        keep = t >= t_c - LEAD_S
    else:
        keep = np.ones(t.size, dtype=bool)
    trace = run.stream("trace", TRACE_COLUMNS)
    trace.write_many([(f"{a:.6f}", f"{b:.4f}") for a, b in zip(t[keep], f[keep], strict=True)])
    if truth is not None:
        truth = {**truth, "contact_time_s": truth["contact_time_s"] - origin}
    m_peak, m_ttp, cf_peak = _model(cfg, spec)
    rate = float((t.size - 1) / (t[-1] - t[0])) if t.size > 1 and t[-1] > t[0] else nan
    result = DropResult(
        status=status,
        reason=reason,
        mass_kg=spec.mass_kg,
        speed_m_s=spec.speed_m_s,
        height_m=spec.height_m,
        k_h_n_per_m=cfg.target.k_h_n_per_m,
        samples=int(t.size),
        rate_hz=rate,
        contact_time_s=nan if t_c is None else t_c,
        peak_force_n=peak,
        time_to_peak_s=ttp,
        model_peak_force_n=m_peak,
        model_time_to_peak_s=m_ttp,
        closed_form_peak_force_n=cf_peak,
        run_dir=str(run.path),
        trace_csv=str(run.path / "trace.csv"),
        truth=truth,
        prms=prms,
    )
    run.finish(status, reason, result.as_dict())
    return result


def plot_drop(result: DropResult, path: Path) -> Path:
    """The recorded force against time (contact and peak marked), as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..record import read_csv

    cols = read_csv(Path(result.trace_csv))
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(cols.get("t_s", []), cols.get("force_n", []), lw=1.0, label="PRMS force")
    if math.isfinite(result.contact_time_s):
        ax.axvline(result.contact_time_s, color="0.5", ls="--", lw=0.8, label="first contact")
        ax.plot(
            [result.contact_time_s + result.time_to_peak_s],
            [result.peak_force_n],
            "v",
            color="C3",
            label=f"peak {result.peak_force_n:.1f} N",
        )
    ax.set_xlabel("time, s")
    ax.set_ylabel("force F_s, N")
    ax.set_title(f"drop: {result.mass_kg:g} kg at {result.speed_m_s:.3g} m/s, k_h = {result.k_h_n_per_m:g} N/m")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
