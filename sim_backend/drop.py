"""The simulated drop test: a mass falling onto the PRMS target, seen through the PRMS device.

No motors and no CAN bus: the bench of a drop test is the target, its serial bridge and a
mass released above it. The mass is let go at rest at ``release_s`` (device time) from
the height that gives it ``speed_m_s`` at contact, so it touches the target at
``release_s + v₀/g``; from then on the force on the PRMS spring is the switching contact
model of :mod:`dmadrive.model` (separations, re-contacts, along gravity), evaluated
exactly at the device's sample instants by :func:`dmadrive.model.sweep.sweep_traces`.
Before contact the spring rests at 0 N. The load cell adds seeded Gaussian noise
(``noise_n``, N; 0 by default) and the ADC quantises to the configured gain, as the real
device does.

Two clocks, as for the whole bench: :meth:`DropBench.lockstep_stream` feeds every frame of
the recording into an in-memory stream (virtual time: as fast as the host reads it);
:meth:`DropBench.start_realtime` serves the device on a 127.0.0.1 TCP port paced by the
wall clock (read it as ``socket://``).
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field

import numpy as np

from dmadrive.config import Config
from dmadrive.model import STANDARD_GRAVITY_M_S2, TargetParams
from dmadrive.model.sweep import sweep_traces

from .prms_device import PrmsFaults, PrmsFrameSource, PrmsTcpDevice

#: the mass is let go this long after the device starts sampling, s
RELEASE_S = 0.02
#: frames per chunk fed into a lockstep stream (the reader runs between chunks)
LOCKSTEP_CHUNK_S = 0.01


@dataclass
class FallingMassPlant:
    """F_s(t) of a mass ``mass_kg`` reaching the target at ``speed_m_s`` (> 0) at device
    time ``contact_s``, precomputed at the sample instants k / ``rate_hz`` up to
    ``duration_s`` (the force after that is held at its last value)."""

    target: TargetParams
    mass_kg: float
    speed_m_s: float
    contact_s: float
    rate_hz: float
    duration_s: float
    noise_n: float = 0.0
    seed: int = 0
    force_n: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        t = np.arange(int(self.duration_s * self.rate_hz) + 1) / self.rate_hz
        after = t >= self.contact_s
        force = np.zeros_like(t)
        if after.any():
            tg = self.target
            force[after] = sweep_traces(
                self.mass_kg,
                tg.k_h,
                self.speed_m_s,
                t[after] - self.contact_s,
                m_h_kg=tg.m_h,
                k_d_n_per_m=tg.k_d,
                c_d_n_s_per_m=tg.c_d,
                gravity=True,
            )
        if self.noise_n > 0:
            force += np.random.default_rng(self.seed).normal(0.0, self.noise_n, t.size)
        self.force_n = force

    def force_at(self, t_s: float) -> float:
        """The load cell's force at device time ``t_s`` (a sample instant), N."""
        k = min(max(round(t_s * self.rate_hz), 0), self.force_n.size - 1)
        return float(self.force_n[k])


class DropBench:
    """The drop test's simulated bench for one configuration (``[target]``, ``[prms]``,
    ``[sim]``) and one drop. ``record_s`` is how long the device has something to say
    (device time); the lockstep stream ends there, the real-time device holds the last
    force."""

    def __init__(
        self,
        cfg: Config,
        mass_kg: float,
        speed_m_s: float,
        *,
        record_s: float,
        release_s: float = RELEASE_S,
        noise_n: float = 0.0,
    ) -> None:
        if not (mass_kg > 0 and speed_m_s > 0 and record_s > 0 and noise_n >= 0):
            raise ValueError(
                f"drop: need mass, speed and recording time > 0 and noise >= 0, got "
                f"{mass_kg} kg, {speed_m_s} m/s, {record_s} s, {noise_n} N"
            )
        self.cfg = cfg
        self.contact_s = release_s + speed_m_s / STANDARD_GRAVITY_M_S2
        self.record_s = record_s
        self.plant = FallingMassPlant(
            cfg.target.params(),
            mass_kg,
            speed_m_s,
            self.contact_s,
            cfg.sim.prms_rate_hz,
            record_s,
            noise_n,
            cfg.sim.seed,
        )
        f = cfg.sim.faults
        faults = PrmsFaults(
            seed=cfg.sim.seed, corrupt_probability=f.prms_corrupt_rate, drop_probability=f.prms_drop_rate
        )
        if f.prms_stall_at_s is not None:
            faults.add_stall(f.prms_stall_at_s, f.prms_stall_s)
        if f.prms_disconnect_at_s is not None:
            faults.add_disconnect(f.prms_disconnect_at_s, f.prms_disconnect_s)
        self.source = PrmsFrameSource(
            cfg.sim.prms_rate_hz,
            self.plant.force_at,
            gain_n_per_count=cfg.prms.gain_n_per_count,
            offset_n=cfg.prms.offset_n,
            faults=faults,
        )
        self._device: PrmsTcpDevice | None = None

    # -- lockstep ------------------------------------------------------------------------
    def lockstep_stream(self) -> tuple[asyncio.StreamReader, asyncio.Task[None]]:
        """A stream that gets every frame up to ``record_s``, then EOF, and the task that
        feeds it (cancel it to stop early). Call from inside the running event loop."""
        reader = asyncio.StreamReader(limit=1 << 24)
        return reader, asyncio.get_running_loop().create_task(self._feed(reader))

    async def _feed(self, reader: asyncio.StreamReader) -> None:
        t = 0.0
        while t < self.record_s:
            t = min(t + LOCKSTEP_CHUNK_S, self.record_s)
            data = self.source.frames_until(t)
            if data:
                reader.feed_data(data)
            await asyncio.sleep(0)  # let the reader keep up: virtual time, not wall time
        reader.feed_eof()

    # -- real time -----------------------------------------------------------------------
    def start_realtime(self, port: int = 0) -> str:
        """Serve the device on 127.0.0.1, paced by the wall clock from now; its URL."""
        device = PrmsTcpDevice(self.source, port=port)
        device.start()
        self._device = device
        return device.url

    def stop(self) -> None:
        if self._device is not None:
            self._device.stop()
            self._device = None

    def truth(self) -> dict[str, float]:
        """What the simulated drop really was (SI units; contact on the device clock)."""
        tg = self.plant.target
        return {
            "contact_time_s": self.contact_s,
            "mass_kg": self.plant.mass_kg,
            "speed_m_s": self.plant.speed_m_s,
            "k_h_n_per_m": tg.k_h,
            "k_d_n_per_m": tg.k_d,
            "c_d_n_s_per_m": tg.c_d,
            "m_h_kg": tg.m_h,
            "noise_n": self.plant.noise_n,
        }
