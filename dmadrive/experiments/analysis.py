"""Analysis of a trial's force trace, and the model's prediction for the same case (pure)."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from ..config import Config
from ..model.dynamics import simulate_passive_collision
from ..model.params import Mode


class ForceTrace:
    """The PRMS samples of a trial, appended as they arrive (time on the cycle's clock, N)."""

    def __init__(self) -> None:
        self._t: list[float] = []
        self._f: list[float] = []
        self._device: list[float] = []

    def append(self, t_s: float, force_n: float, device_s: float | None = None) -> None:
        self._t.append(t_s)
        self._f.append(force_n)
        self._device.append(t_s if device_s is None else device_s)

    def device_times(self) -> np.ndarray:
        """The samples' own timestamps (device clock), s."""
        return np.asarray(self._device, dtype=float)

    def remap(self, t_s: np.ndarray) -> None:
        """Replace the times (the backend's final clock mapping)."""
        self._t = list(map(float, t_s))

    def last_force_n(self) -> float:
        return self._f[-1] if self._f else 0.0

    def last_time_s(self) -> float:
        return self._t[-1] if self._t else -math.inf

    def __len__(self) -> int:
        return len(self._t)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(self._t, dtype=float), np.asarray(self._f, dtype=float)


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
        cfg.actuator.model_dump_json(), cfg.bench.model_dump_json(), cfg.target.model_dump_json(),
        Mode(mode).value, round(float(gamma), 9), round(float(contact_speed_m_s), 6),
    )


@lru_cache(maxsize=256)
def _predict(act_json: str, bench_json: str, target_json: str, mode: str, gamma: float, v0: float) -> tuple[float, float]:
    from ..config import ActuatorConfig, BenchConfig, TargetConfig

    act = ActuatorConfig.model_validate_json(act_json)
    bench = BenchConfig.model_validate_json(bench_json)
    target = TargetConfig.model_validate_json(target_json)
    res = simulate_passive_collision(
        act.params(), bench.link(), target.params(), mode=Mode(mode), v0_m_s=v0,
        gamma0=gamma if mode == Mode.DMA.value else None, gravity=False,
    )
    return float(res.peak_force_n), float(res.time_to_peak_s)
