"""The virtual bench: two simulated controllers and the simulated PRMS wired to one plant.

:class:`SimBench` builds the pieces from a :class:`dmadrive.config.Config` and offers them
on either clock:

- **lockstep** — :meth:`SimBench.lockstep_bus` gives a :class:`LockstepBus` (virtual time,
  deterministic for a seed, faster than real time); the PRMS bytes of each period go into
  an :class:`asyncio.StreamReader` that the host's PRMS reader consumes;
- **real time** — :meth:`SimBench.start_realtime` runs the bench in a thread on any
  python-can bus (python-can ``virtual`` in-process, vcan0, a real adapter) and serves the
  PRMS stream on a 127.0.0.1 TCP port (a pyserial ``socket://`` URL).

Fault injection goes through :attr:`SimBench.faults` (a :class:`FaultPlan`).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import can

from dmadrive.config import Config, SimFaultsConfig
from dmadrive.model.params import Mode
from dmadrive.protocol import Fault, FunctionCode, frame_id

from .axis import FreeAxis
from .controller import ControllerParams, SimController
from .core import BenchCore
from .faults import WireFaults
from .lockstep import LockstepBus
from .prms_device import PrmsFaults, PrmsFrameSource, PrmsTcpDevice
from .runner import RealtimeRunner

Locked = Literal["sun", "ring"] | None


def locked_for_mode(mode: Mode | str) -> Locked:
    """SDA-sun locks the ring drive train, SDA-ring the sun; DMA locks nothing."""
    mode = Mode(mode)
    locked: dict[str, Locked] = {"sda-sun": "ring", "sda-ring": "sun"}
    return locked.get(mode.value)


def controller_params(cfg: Config, role: str) -> ControllerParams:
    m = getattr(cfg.actuator, role)
    return ControllerParams(
        # None: the host derives it from watchdog_ms and writes it at start; until then the factory value
        watchdog_cycles=cfg.controller.watchdog_cycles or ControllerParams.watchdog_cycles,
        current_limit_a=m.current_limit_a,
        torque_constant_nm_per_a=m.torque_constant_nm_per_a,
        velocity_limit_rad_s=m.velocity_limit_rad_s,
        heartbeat_period_s=cfg.controller.heartbeat_period_s,
    )


@dataclass
class FaultPlan:
    """Every fault the simulated bench can inject, in one place."""

    wire: WireFaults
    prms: PrmsFaults
    controllers: dict[str, SimController]

    def controller(self, role: str) -> SimController:
        """The simulated controller of ``role`` ("sun"/"ring"): ``inject_fault``, ``set_silent``."""
        return self.controllers[role]

    def apply_config(self, f: SimFaultsConfig, core: BenchCore) -> None:
        """Arm the faults of a ``[sim.faults]`` section on this bench."""
        w = self.wire
        w.drop_rate = f.can_drop_rate
        w.error_frame_every = f.can_error_frame_every
        w.duplicate_every = f.can_duplicate_every
        w.reorder_every = f.can_reorder_every
        w.cycle_ids = {frame_id(FunctionCode.FEEDBACK, c.node_id) for c in self.controllers.values()}
        if f.feedback_delay_s > 0:
            for c in self.controllers.values():
                w.delay_s[frame_id(FunctionCode.FEEDBACK, c.node_id)] = f.feedback_delay_s
        if f.can_error_burst_at_s is not None:
            burst = f.can_error_burst_frames
            core.at(f.can_error_burst_at_s, lambda: w.error_burst(burst))
        if f.bus_off_at_s is not None:
            core.at(f.bus_off_at_s, lambda: w.set_bus_off(True))
        if f.silent is not None:
            silent = self.controllers[f.silent]
            core.at(f.silent_at_s, lambda: silent.set_silent(True))
        if f.controller_fault is not None:
            target = self.controllers[f.fault_role]
            fault = _FAULTS[f.controller_fault]
            core.at(f.fault_at_s, lambda: target.inject_fault(fault))
        if f.prms_stall_at_s is not None:
            self.prms.add_stall(f.prms_stall_at_s, f.prms_stall_s)
        if f.prms_disconnect_at_s is not None:
            self.prms.add_disconnect(f.prms_disconnect_at_s, f.prms_disconnect_s)


_FAULTS = {
    "over-current": Fault.OVER_CURRENT,
    "over-temperature": Fault.OVER_TEMPERATURE,
    "under-voltage": Fault.UNDER_VOLTAGE,
    "encoder": Fault.ENCODER,
}


class PrmsForceSink:
    """Feeds the plant's force samples into the simulated PRMS device (sans-IO).

    Sample ``k`` of the device is at plant time ``k / rate_hz``; the plant reports the
    spring force at exactly those instants. In lockstep the encoded frames go straight to
    ``on_bytes`` (the host's stream); in real time the paced TCP device takes them on its
    own clock, holding the last value if it runs ahead of the plant.
    """

    RING = 4096

    def __init__(self, source: PrmsFrameSource, on_bytes: Callable[[bytes], None] | None = None) -> None:
        self.source = source
        self.on_bytes = on_bytes
        # A ring buffer rather than a dict: the paced device reads from another thread.
        self._k = [-1] * self.RING
        self._f = [0.0] * self.RING
        # the bound method kept, so that push() recognises it by identity (== builds one)
        self._own_force_fn = source.force_fn = self._force_at

    def sample_times_in(self, t0_s: float, t1_s: float) -> Sequence[float]:
        rate = self.source.rate_hz
        k0 = math.floor(t0_s * rate + 1e-9) + 1
        k1 = math.floor(t1_s * rate + 1e-9)
        # [k / rate for k in ...] without the comprehension's frame: rate.__rtruediv__(k) is k / rate
        return list(map(rate.__rtruediv__, range(max(k0, 0), k1 + 1)))

    def push(self, times_s: Sequence[float], forces_n: Sequence[float]) -> None:
        source = self.source
        rate, ring, ring_k, ring_f = source.rate_hz, self.RING, self._k, self._f
        n = len(times_s)
        # x.__round__() is round(x) (the method round() calls), without its lookup each sample
        k0 = expected = (times_s[0] * rate).__round__() if n else 0
        consecutive = True
        k, f = -1, 0.0
        for t, f in zip(times_s, forces_n, strict=True):
            k = (t * rate).__round__()
            i = k % ring
            ring_f[i] = f
            ring_k[i] = k
            if k != expected:
                consecutive = False
            expected = k + 1
        if not n:
            return
        self._latest_k, self._latest_f = k, f
        if self.on_bytes is None:
            return
        if (
            consecutive
            and n <= ring
            and k0 == source.frames_made
            and source.last_index_until(times_s[-1]) == k
            and (source.force_fn is self._own_force_fn or source.force_fn == self._force_at)
        ):
            # The frames due are exactly the samples just pushed (the bench's case, every
            # period): encode them from these forces rather than read each back via force_fn.
            data = source.frames_of(forces_n)
        else:
            data = source.frames_until(times_s[-1])
        if data:
            self.on_bytes(data)

    def _force_at(self, t_s: float) -> float:
        k = round(t_s * self.source.rate_hz)
        i = k % self.RING
        if self._k[i] == k:
            return self._f[i]
        # The paced device ran ahead of the plant (or fell more than RING samples behind):
        # hold the newest force the plant has produced.
        return self._latest_f

    _latest_k: int = -1
    _latest_f: float = 0.0


@dataclass
class SimBench:
    """The simulated bench for one configuration (and, for the SDA modes, one locked train)."""

    cfg: Config
    mode: Mode = Mode.DMA
    plant: Any = field(init=False)
    sun: SimController = field(init=False)
    ring: SimController = field(init=False)
    core: BenchCore = field(init=False)
    faults: FaultPlan = field(init=False)
    prms_source: PrmsFrameSource = field(init=False)
    prms_sink: PrmsForceSink = field(init=False)

    def __post_init__(self) -> None:
        cfg = self.cfg
        self.mode = Mode(self.mode)
        from .plant import DmaPlant

        self.plant = DmaPlant(cfg, locked=locked_for_mode(self.mode))
        self.sun = SimController(cfg.actuator.sun.node_id, "sun", self.plant.sun_axis, controller_params(cfg, "sun"))
        self.ring = SimController(
            cfg.actuator.ring.node_id, "ring", self.plant.ring_axis, controller_params(cfg, "ring")
        )
        if cfg.sim.clock == "lockstep" and not cfg.sim.cold_start:
            # A lockstep trial builds its bench, but a lab's bench is switched on before its
            # session: the host meets booted controllers. A real-time bench boots as a device
            # switched on (50 ms of SYNCs before the host configures it: its clock settles,
            # and the start-up's period check has them to judge).
            self.sun.powered_before()
            self.ring.powered_before()
        f = cfg.sim.faults
        prms_faults = PrmsFaults(
            seed=cfg.sim.seed, corrupt_probability=f.prms_corrupt_rate, drop_probability=f.prms_drop_rate
        )
        self.prms_source = PrmsFrameSource(
            cfg.sim.prms_rate_hz,
            gain_n_per_count=cfg.prms.gain_n_per_count,
            offset_n=cfg.prms.offset_n,
            faults=prms_faults,
        )
        self.prms_sink = PrmsForceSink(self.prms_source)
        wire = WireFaults(seed=cfg.sim.seed)
        self.core = BenchCore([self.sun, self.ring], cfg.experiment.period_s, self.plant, self.prms_sink, wire)
        self.faults = FaultPlan(wire, prms_faults, {"sun": self.sun, "ring": self.ring})
        self.faults.apply_config(cfg.sim.faults, self.core)

    # -- lockstep ------------------------------------------------------------------------
    def lockstep_bus(self) -> LockstepBus:
        return LockstepBus(self.core)

    def lockstep_prms_stream(self) -> asyncio.StreamReader:
        """A stream the plant's PRMS frames are fed into as virtual time passes.
        Call from inside the running event loop."""
        reader = asyncio.StreamReader(limit=1 << 24)
        self.prms_sink.on_bytes = reader.feed_data
        return reader

    # -- real time -----------------------------------------------------------------------
    def start_realtime(self, bus: can.BusABC, prms_port: int = 0) -> RealtimeHandle:
        """Run the bench on ``bus`` in a thread and serve the PRMS stream on 127.0.0.1.

        The PRMS frames of each period are written by the bench's own thread as its plant
        produces them, stamped with plant time: the device and the plant share one clock,
        as on the real bench, even when a starved runner has to let its clock slip."""
        device = TickedPrmsTcp(PrmsTcpDevice(self.prms_source, port=prms_port))
        self.prms_sink.on_bytes = device.push
        runner = RealtimeRunner(bus, core=self.core)
        handle = RealtimeHandle(runner, device)
        handle.start()
        return handle


class TickedPrmsTcp:
    """The PRMS TCP transport written from the bench's thread instead of its own paced one."""

    def __init__(self, device: PrmsTcpDevice) -> None:
        self.device = device
        self._opened = False

    @property
    def url(self) -> str:
        return self.device.url

    @property
    def port(self) -> int:
        return self.device.port

    def start(self) -> None:
        self.device.open_transport()  # the transport without its pacing thread
        self._opened = True

    def push(self, data: bytes) -> None:
        if self._opened:
            down = self.device.source.faults.link_down(self.device.source.next_time_s)
            self.device.deliver(data, down)

    def stop(self) -> None:
        if self._opened:
            self._opened = False
            self.device.close_transport()


@dataclass
class RealtimeHandle:
    runner: RealtimeRunner
    prms_device: TickedPrmsTcp

    @property
    def prms_url(self) -> str:
        return self.prms_device.url

    def start(self) -> None:
        self.prms_device.start()
        self.runner.start()

    def stop(self) -> None:
        self.runner.stop()
        self.prms_device.stop()


class FreeAxesPlant:
    """Two free motor shafts (no link, no target): the stand-in plant for bus-level tools
    (``dmadrive bus scan``, ``dmadrive timing``) and the CAN tests."""

    def __init__(self, cfg: Config) -> None:
        a = cfg.actuator
        self.sun_axis = FreeAxis.from_motor(a.sun.params(), a.sun.torque_constant_nm_per_a)
        self.ring_axis = FreeAxis.from_motor(a.ring.params(), a.ring.torque_constant_nm_per_a)
        self.t_s = 0.0

    def step(self, dt_s: float, force_sample_times_s: Sequence[float] = ()) -> list[float]:
        self.sun_axis.step(dt_s)
        self.ring_axis.step(dt_s)
        self.t_s += dt_s
        return [0.0] * len(force_sample_times_s)


def make_sim_controllers(cfg: Config | None = None) -> tuple[SimController, SimController, FreeAxesPlant]:
    """The two simulated controllers (sun, ring) on free motor shafts, and that plant.

    Hand all three to :class:`~sim_backend.runner.RealtimeRunner` (``controllers=[sun, ring],
    plant=plant``) or to a :class:`~sim_backend.core.BenchCore` for a lockstep bus."""
    cfg = cfg or Config()
    plant = FreeAxesPlant(cfg)
    sun = SimController(cfg.actuator.sun.node_id, "sun", plant.sun_axis, controller_params(cfg, "sun"))
    ring = SimController(cfg.actuator.ring.node_id, "ring", plant.ring_axis, controller_params(cfg, "ring"))
    return sun, ring, plant


def free_lockstep_bus(cfg: Config | None = None, period_s: float | None = None) -> LockstepBus:
    """A lockstep bus with both controllers on free shafts (no link, no PRMS)."""
    cfg = cfg or Config()
    sun, ring, plant = make_sim_controllers(cfg)
    return LockstepBus(BenchCore([sun, ring], period_s or cfg.experiment.period_s, plant))
