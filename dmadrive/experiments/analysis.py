"""Analysis of a trial's force trace, and the model's prediction for the same case (pure).

A figure is only computed from data that can support it: :func:`force_gaps` finds where the
PRMS stream lost samples (from its sequence counter and its own timestamps), and
:func:`validity_flags` names, per figure, the gap or the event that makes it unsupported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..config import Config
from ..model.dynamics import simulate_passive_collision
from ..model.params import Mode
from ..prms import PrmsStatus


class ForceTrace:
    """The PRMS samples of a trial, appended as they arrive (time on the cycle's clock, N).

    :meth:`arrays` and :meth:`device_times` are made once per length of the trace (the
    trial's end asks for them several times) and are read-only: every caller gets the same
    arrays, so none may change them."""

    def __init__(self) -> None:
        self._t: list[float] = []
        self._f: list[float] = []
        self._device: list[float] = []
        self._seq: list[int] = []
        self._status: list[int] = []
        # (samples, arrays) made for that many samples: appending only grows the lists, so a
        # length that still matches means the same contents (remap() forgets them)
        self._arrays: tuple[int, tuple[np.ndarray, np.ndarray]] | None = None
        self._device_arr: tuple[int, np.ndarray] | None = None

    def append(
        self, t_s: float, force_n: float, device_s: float | None = None, seq: int | None = None, status: int = 0
    ) -> None:
        """One sample: trial-clock time s, force N, device timestamp s, the PRMS frame's
        sequence counter and status bits (``seq`` None: counted on from the previous one)."""
        self._t.append(t_s)
        self._f.append(force_n)
        self._device.append(t_s if device_s is None else device_s)
        self._seq.append((self._seq[-1] + 1 if self._seq else 0) & 0xFFFF if seq is None else seq)
        self._status.append(status)

    def device_times(self) -> np.ndarray:
        """The samples' own timestamps (device clock), s (read-only)."""
        n = len(self._device)
        if self._device_arr is None or self._device_arr[0] != n:
            self._device_arr = (n, _read_only(np.asarray(self._device, dtype=float)))
        return self._device_arr[1]

    def seqs(self) -> np.ndarray:
        """The samples' 16-bit sequence counters."""
        return np.asarray(self._seq, dtype=np.int64)

    def statuses(self) -> np.ndarray:
        """The samples' PRMS status bits (:class:`dmadrive.prms.PrmsStatus`)."""
        return np.asarray(self._status, dtype=np.int64)

    def remap(self, t_s: np.ndarray) -> None:
        """Replace the times (the backend's final clock mapping)."""
        self._t = list(map(float, t_s))
        self._arrays = None

    def last_force_n(self) -> float:
        return self._f[-1] if self._f else 0.0

    def last_time_s(self) -> float:
        return self._t[-1] if self._t else -math.inf

    def __len__(self) -> int:
        return len(self._t)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(times s, forces N) as arrays (read-only)."""
        n = len(self._t)
        if self._arrays is None or self._arrays[0] != n:
            t = _read_only(np.asarray(self._t, dtype=float))
            self._arrays = (n, (t, _read_only(np.asarray(self._f, dtype=float))))
        return self._arrays[1]


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def first_contact_s(t_s: np.ndarray, force_n: np.ndarray, threshold_n: float) -> float | None:
    """The instant the force starts its first rise above ``threshold_n``.

    The threshold keeps noise from counting as contact; from the first sample above it we
    walk back to the last sample at the resting level (within 10 % of the threshold of the
    pre-contact baseline) and interpolate to where the force left it.
    """
    above = np.flatnonzero(force_n > threshold_n)
    if above.size == 0:
        return None
    i = int(above[0])
    baseline = float(np.median(force_n[: max(i - 10, 1)])) if i > 10 else 0.0
    rest = baseline + 0.1 * threshold_n
    j = i
    while j > 0 and force_n[j - 1] > rest:
        j -= 1
    if j == 0:
        return float(t_s[0])
    # Interpolate between sample j-1 (at rest) and j (rising).
    f0, f1 = force_n[j - 1], force_n[j]
    frac = 0.0 if f1 == f0 else (rest - f0) / (f1 - f0)
    frac = min(max(frac, 0.0), 1.0)
    return float(t_s[j - 1] + frac * (t_s[j] - t_s[j - 1]))


def peak_after(t_s: np.ndarray, force_n: np.ndarray, t0_s: float) -> tuple[float, float]:
    """The largest force at or after ``t0_s`` and its time."""
    mask = t_s >= t0_s
    if not mask.any():
        return math.nan, math.nan
    idx = np.flatnonzero(mask)
    k = idx[int(np.argmax(force_n[idx]))]
    return float(force_n[k]), float(t_s[k])


def model_peak_force_n(cfg: Config, mode: Mode, gamma: float, contact_speed_m_s: float) -> tuple[float, float]:
    """What :mod:`dmadrive.model` predicts for this bench, mode and γ at this contact speed:
    (peak force N, time to peak s). The passive collision of the motor-side model (2)."""
    return _predict(
        cfg.actuator.model_dump_json(),
        cfg.bench.model_dump_json(),
        cfg.target.model_dump_json(),
        Mode(mode).value,
        round(float(gamma), 9),
        round(float(contact_speed_m_s), 6),
    )


@lru_cache(maxsize=256)
def _predict(
    act_json: str, bench_json: str, target_json: str, mode: str, gamma: float, v0: float
) -> tuple[float, float]:
    from ..config import ActuatorConfig, BenchConfig, TargetConfig

    act = ActuatorConfig.model_validate_json(act_json)
    bench = BenchConfig.model_validate_json(bench_json)
    target = TargetConfig.model_validate_json(target_json)
    res = simulate_passive_collision(
        act.params(),
        bench.link(),
        target.params(),
        mode=Mode(mode),
        v0_m_s=v0,
        gamma0=gamma if mode == Mode.DMA.value else None,
        gravity=False,
    )
    return float(res.peak_force_n), float(res.time_to_peak_s)


# ------------------------------------------------------------------- validity of the figures

#: PRMS status bits that make a sample's force untrustworthy (OVERLOAD: clipped at the ADC's
#: range; SENSOR_FAULT: bridge or wiring fault).
UNTRUSTED_STATUS = int(PrmsStatus.OVERLOAD | PrmsStatus.SENSOR_FAULT)

#: a sample with a (device) time step this many nominal periods past the previous one is a gap
#: even when the counter says nothing was lost (a stalled or restarted device)
GAP_PERIODS = 1.5

#: a gap of this many lost samples is tolerated: it is the stream's own resolution (0.5 ms at
#: 2 kHz; a peak read next to it is off by ~0.01 N on the bench's 57 ms rise, a contact
#: instant by less than a sample). Every longer gap makes the figures it touches unsupported.
TOLERATED_LOST_SAMPLES = 1


@dataclass(frozen=True, slots=True)
class ForceGap:
    """Samples missing from the force trace between two received samples.

    ``start_s``, ``end_s``: trial-clock times of the last sample before and the first after
    (``end_s`` is inf for a trace that stops early: see :func:`force_gaps`); ``missing``:
    samples lost, from the counter or the device clock, whichever says more.
    """

    start_s: float
    end_s: float
    missing: int

    def describe(self) -> str:
        if math.isinf(self.end_s):
            return f"the force stream ended at t = {self.start_s:.4f} s, before the trial did"
        return (
            f"force stream gap of {(self.end_s - self.start_s) * 1e3:.1f} ms "
            f"({self.missing} samples lost, t = {self.start_s:.4f} to {self.end_s:.4f} s)"
        )

    @property
    def significant(self) -> bool:
        """More than :data:`TOLERATED_LOST_SAMPLES` lost, or a stream that never came back."""
        return self.missing > TOLERATED_LOST_SAMPLES or math.isinf(self.end_s)


def force_gaps(
    t_s: np.ndarray,
    device_s: np.ndarray,
    seq: np.ndarray,
    *,
    until_s: float | None = None,
    period_s: float | None = None,
) -> list[ForceGap]:
    """Where the force trace lost samples, in time order.

    Between consecutive samples, the counter's step (mod 2**16) minus one is the number
    lost; the device clock's step over the nominal period tells too (a counter that wraps
    all the way round, a device restart). The nominal period is ``period_s`` or the median
    device step. ``until_s``: the trial's last cycle; a trace that stops more than a few
    periods before it ends in a gap to infinity (a disconnect that lasted to the end).
    An empty trace is one gap from -inf.
    """
    n = len(t_s)
    if n == 0:
        return [ForceGap(-math.inf, math.inf, 0)]
    gaps: list[ForceGap] = []
    steps = np.diff(device_s)
    if period_s is None:
        period_s = float(np.median(steps)) if steps.size else 0.0
    if n > 1:
        lost_seq = (np.diff(seq) - 1) % 65536
        lost_clock = np.zeros_like(lost_seq)
        if period_s > 0:
            lost_clock = np.where(steps > GAP_PERIODS * period_s, np.rint(steps / period_s) - 1, 0).astype(np.int64)
        lost = np.maximum(lost_seq, lost_clock)
        for i in np.flatnonzero(lost > 0):
            gaps.append(ForceGap(float(t_s[i]), float(t_s[i + 1]), int(lost[i])))
    if until_s is not None and period_s > 0 and until_s - float(t_s[-1]) > 10 * period_s:
        gaps.append(ForceGap(float(t_s[-1]), math.inf, int((until_s - float(t_s[-1])) / period_s)))
    return gaps


@dataclass(frozen=True, slots=True)
class TrialFigures:
    """The instants the figures of a trial rest on (trial clock, s; None where absent)."""

    contact_s: float | None
    rise_s: float | None  # the first sample above the contact threshold
    peak_s: float | None
    detected_s: float | None
    speed_sample_s: float | None  # the complete control cycle the contact speed is read at
    period_s: float  # the control period, s


def validity_flags(fig: TrialFigures, gaps: list[ForceGap], untrusted_s: list[float]) -> dict[str, str]:
    """Per figure of :class:`~dmadrive.experiments.trial.TrialResult`, why the data cannot
    support it (a sentence); figures not named are supported.

    Only significant gaps count (:attr:`ForceGap.significant`: more than one lost sample).

    - ``contact``: a gap between the resting level before the rise and the first sample
      above the threshold (the contact may have begun in it); then every figure measured
      from the contact instant is flagged too.
    - ``peak_force_n``: a gap after contact (the peak may have been in it), a trace that
      stops early (a later bounce can peak higher), or an overloaded/faulty sample after
      contact.
    - ``detection_delay_s``: a detection before contact is a false detection, not a
      negative delay. ``force_at_detection_n``: a gap over the detection instant.
    - ``contact_speed_m_s``: no complete control cycle within three periods before contact.
    """
    flags: dict[str, str] = {}
    t_c = fig.contact_s
    if t_c is None:
        return flags
    gaps = [g for g in gaps if g.significant]
    rise = fig.rise_s if fig.rise_s is not None else t_c
    for g in gaps:
        if g.end_s >= t_c - 0.002 and g.start_s <= rise:
            flags["contact"] = f"first contact not measured: {g.describe()} over the rise of the force"
            break
    for g in gaps:
        if g.end_s > t_c:
            flags["peak_force_n"] = f"peak not measured: {g.describe()} after contact"
            break
    else:
        bad = [t for t in untrusted_s if t >= t_c]
        if bad:
            flags["peak_force_n"] = (
                f"peak not measured: {len(bad)} force samples after contact flagged "
                f"overload or sensor fault by the PRMS (first at t = {bad[0]:.4f} s)"
            )
    if "contact" in flags:
        flags.setdefault("peak_force_n", flags["contact"])
    if "contact" in flags or "peak_force_n" in flags:
        flags["time_to_peak_s"] = flags.get("contact", flags.get("peak_force_n", ""))
    if fig.detected_s is not None:
        if fig.detected_s < t_c and "contact" not in flags:
            flags["detection_delay_s"] = (
                f"false detection: the observer fired {(t_c - fig.detected_s) * 1e3:.1f} ms "
                f"before contact (t = {fig.detected_s:.4f} s)"
            )
            flags["force_at_detection_n"] = flags["detection_delay_s"]
        elif "contact" in flags:
            flags["detection_delay_s"] = flags["force_at_detection_n"] = flags["contact"]
        else:
            for g in gaps:
                if g.start_s < fig.detected_s < g.end_s:
                    flags["force_at_detection_n"] = f"force at detection not measured: {g.describe()}"
                    break
    if "force_at_detection_n" in flags or "peak_force_n" in flags:
        flags["share_of_peak_at_detection"] = flags.get("force_at_detection_n", flags.get("peak_force_n", ""))
    if "contact" in flags:
        flags["contact_speed_m_s"] = flags["contact"]
    elif fig.speed_sample_s is None or t_c - fig.speed_sample_s > 3 * fig.period_s:
        at = "none" if fig.speed_sample_s is None else f"the last at t = {fig.speed_sample_s:.4f} s"
        flags["contact_speed_m_s"] = (
            f"contact speed not measured: no complete control cycle within "
            f"{3 * fig.period_s * 1e3:g} ms before contact ({at})"
        )
    if "contact_speed_m_s" in flags:
        flags["model_peak_force_n"] = flags["model_time_to_peak_s"] = flags["contact_speed_m_s"]
    return flags
