"""Configuration of the bench, the actuator, the target and the experiment (pydantic v2).

Loaded from TOML with :func:`load_config`. Every physical field states its unit in its name
and description; defaults are the bench parameters of MODEL.md §3. An invalid file raises
:class:`~dmadrive.errors.UserError` with one line per problem, naming the field, the rule
and the value: ``bench.link_length_m: must be > 0, got -0.3``.

Sections (each a model below): ``[bench]``, ``[actuator.sun]``, ``[actuator.ring]``,
``[actuator]``, ``[target]``, ``[controller]``, ``[can]``, ``[prms]``, ``[backend]``,
``[sim]``, ``[observer]``, ``[experiment]``.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from .errors import UserError
from .model.params import ActuatorParams, LinkParams, Mode, MotorParams, TargetParams


class _Section(BaseModel):
    # Unknown keys are typos in a lab config: refuse them rather than silently ignore.
    # No float field of any section takes NaN or ±inf (TOML writes them as nan and inf):
    # a NaN passes every `gt`/`le` bound unnoticed and turns up later as a NaN torque or
    # force, an inf as a limit that never binds.
    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


class BenchConfig(_Section):
    """The link and what it carries."""

    link_length_m: float = Field(0.34, gt=0, description="l: joint to contact point, m")
    link_inertia_kgm2: float = Field(0.087, gt=0, description="J_L: link inertia about the joint, kg·m²")
    link_mass_kg: float = Field(2.26, ge=0, description="link mass, kg (for gravity torque)")
    link_com_m: float = Field(0.17, ge=0, description="joint to link centre of mass, m")
    payload_kg: float = Field(0.0, ge=0, description="M_pl: payload at the tip, kg")
    tilt_deg: float = Field(
        0.0,
        ge=0,
        le=90,
        description="tilt of the link's plane of rotation from horizontal, degrees; "
        "0 = horizontal rotary bench (no gravity torque)",
    )
    contact_angle_rad: float = Field(0.0, description="link angle θ_L at which the tip first touches the target, rad")
    start_angle_rad: float = Field(
        -0.6, description="link angle θ_L at the start of the approach, rad (before contact)"
    )

    def link(self) -> LinkParams:
        return LinkParams(self.link_length_m, self.link_inertia_kgm2, self.payload_kg)


class MotorConfig(_Section):
    """One motor, its drive train and its controller's limits."""

    inertia_kgm2: float = Field(gt=0, description="motor + gear inertia at the motor shaft, kg·m²")
    reduction: float = Field(gt=0, description="N: motor turns per output turn through this path")
    coulomb_nm: float = Field(ge=0, description="Coulomb friction at the motor shaft, N·m")
    viscous_nms: float = Field(ge=0, description="viscous friction at the motor shaft, N·m·s/rad")
    torque_constant_nm_per_a: float = Field(0.0302, gt=0, description="k_t, N·m/A")
    current_limit_a: float = Field(8.0, gt=0, description="controller current limit, A")
    torque_limit_nm: float = Field(0.2, gt=0, description="host torque limit at the motor shaft, N·m")
    velocity_limit_rad_s: float = Field(1200.0, gt=0, description="motor speed limit, rad/s")
    node_id: int = Field(ge=1, le=15, description="CAN node id of this motor's controller")

    def params(self) -> MotorParams:
        return MotorParams(self.inertia_kgm2, self.reduction, self.coulomb_nm, self.viscous_nms)


def _sun_default() -> MotorConfig:
    return MotorConfig(inertia_kgm2=1.85e-5, reduction=297, coulomb_nm=0.019, viscous_nms=7.5e-5, node_id=1)


def _ring_default() -> MotorConfig:
    return MotorConfig(inertia_kgm2=9.5e-6, reduction=688, coulomb_nm=0.0058, viscous_nms=2.0e-5, node_id=2)


class ActuatorConfig(_Section):
    """The DMA: sun and ring, and the carrier."""

    sun: MotorConfig = Field(default_factory=_sun_default)
    ring: MotorConfig = Field(default_factory=_ring_default)
    carrier_inertia_kgm2: float = Field(0.0, ge=0, description="J_C: carrier inertia at the output, kg·m²")

    @model_validator(mode="after")
    def _distinct_nodes(self) -> ActuatorConfig:
        if self.sun.node_id == self.ring.node_id:
            raise ValueError(f"sun.node_id and ring.node_id must differ, both are {self.sun.node_id}")
        return self

    def params(self) -> ActuatorParams:
        return ActuatorParams(self.sun.params(), self.ring.params(), self.carrier_inertia_kgm2)


class TargetConfig(_Section):
    """The PRMS impact target."""

    k_h_n_per_m: float = Field(10_000.0, gt=0, description="k_h: PRMS spring stiffness, N/m")
    m_h_kg: float = Field(0.46, gt=0, description="m_h: moving plate mass with damper, kg")
    k_d_n_per_m: float = Field(330_000.0, gt=0, description="k_d: soft layer (damper) stiffness, N/m")
    c_d_n_s_per_m: float = Field(34.0, ge=0, description="c_d: soft layer damping, N·s/m")

    def params(self) -> TargetParams:
        return TargetParams(self.k_h_n_per_m, self.m_h_kg, self.k_d_n_per_m, self.c_d_n_s_per_m)


class ControllerConfig(_Section):
    """Parameters the host writes to both motor controllers at start."""

    watchdog_cycles: int | None = Field(
        None,
        ge=3,
        le=255,
        description="cycles without a valid COMMAND before the firmware faults; None = from watchdog_ms (the default)",
    )
    watchdog_ms: float = Field(
        20.0,
        gt=0,
        allow_inf_nan=False,
        description="firmware watchdog, ms; written as ceil(watchdog_ms / T) cycles, at least hold_cycles + 1",
    )
    hold_cycles: int = Field(
        2, ge=1, le=254, description="torque lease: SYNCs a COMMAND's torque holds for in the firmware"
    )
    speed_envelope_ratio: float = Field(
        1.2,
        gt=1,
        allow_inf_nan=False,
        description="per-trial firmware speed limit = this x the planned peak motor speed",
    )
    heartbeat_period_s: float = Field(0.1, gt=0, description="controller heartbeat period, s")
    heartbeat_timeout_s: float = Field(0.5, gt=0, description="host declares a controller lost after this silence, s")


class CanConfig(_Section):
    """The python-can bus of the hardware backend (and of `sim serve` on a real channel)."""

    interface: str = Field(
        "socketcan", description="python-can interface name: socketcan, pcan, kvaser, slcan, socketcand, virtual, ..."
    )
    channel: str = Field("can0", description="python-can channel")
    bitrate: int = Field(1_000_000, gt=0, description="bit rate, bit/s")
    options: dict[str, Any] = Field(
        default_factory=dict,
        description=(
            "extra keyword arguments for can.Bus (host, port, ...); socketcand: tcp_tune defaults to true "
            "(TCP_NODELAY and TCP_QUICKACK, so that a frame never waits for the ACK of the last)"
        ),
    )


class PrmsConfig(_Section):
    """The PRMS force stream."""

    url: str = Field("/dev/ttyUSB0", description="pyserial URL: a device path, socket://host:port, rfc2217://...")
    baudrate: int = Field(921_600, gt=0, description="serial baud rate, bit/s")
    gain_n_per_count: float = Field(0.01, description="calibration gain, N per raw count")
    offset_n: float = Field(0.0, description="calibration offset, N (added after gain)")
    stall_timeout_s: float = Field(0.05, gt=0, description="no byte for this long is a stall event, s")
    tare_n: float = Field(0.0, description="calibration tare, N (subtracted after gain and offset)")
    backoff_initial_s: float = Field(
        0.05, gt=0, description="first wait before reconnecting a lost port, s (doubles each failure)"
    )
    backoff_max_s: float = Field(2.0, gt=0, description="longest wait between reconnection attempts, s")


class BackendConfig(_Section):
    kind: Literal["sim", "hardware"] = Field("sim", description="which bench an experiment runs on")


class SimFaultsConfig(_Section):
    """Faults the simulated bench injects (``[sim.faults]``); times are bench seconds from
    power-on. All off by default."""

    can_drop_rate: float = Field(0.0, ge=0, le=1, description="probability that any CAN frame is lost")
    can_error_frame_every: int = Field(0, ge=0, description="an error frame after every N frames (0 = never)")
    feedback_delay_s: float = Field(0.0, ge=0, description="extra delay of both FEEDBACK frames toward the host, s")
    bus_off_at_s: float | None = Field(None, ge=0, description="the bus goes bus-off at this time, s")
    can_error_burst_at_s: float | None = Field(None, ge=0, description="a burst of error frames at this time, s")
    can_error_burst_frames: int = Field(100, ge=1, description="how many error frames the burst puts on the wire")
    can_duplicate_every: int = Field(
        0, ge=0, description="every N-th FEEDBACK is sent again one cycle late: a repeated cycle counter (0 = never)"
    )
    can_reorder_every: int = Field(
        0, ge=0, description="every N-th FEEDBACK is held back one cycle, after the next cycle's (0 = never)"
    )
    silent: Literal["sun", "ring"] | None = Field(None, description="this controller stops sending")
    silent_at_s: float = Field(0.0, ge=0, description="from this time, s")
    controller_fault: Literal["over-current", "over-temperature", "under-voltage", "encoder"] | None = Field(
        None, description="a controller fault to raise"
    )
    fault_role: Literal["sun", "ring"] = Field("sun", description="the controller that faults")
    fault_at_s: float = Field(0.0, ge=0, description="when it faults, s")
    prms_corrupt_rate: float = Field(0.0, ge=0, le=1, description="probability that a PRMS frame has a flipped bit")
    prms_drop_rate: float = Field(0.0, ge=0, le=1, description="probability that a PRMS frame is lost")
    prms_stall_at_s: float | None = Field(None, ge=0, description="the PRMS stream goes silent at this time, s")
    prms_stall_s: float = Field(0.05, gt=0, description="for this long, s")
    prms_disconnect_at_s: float | None = Field(None, ge=0, description="the PRMS port disappears at this time, s")
    prms_disconnect_s: float = Field(0.5, gt=0, description="for this long, s")
    host_stall_ms: float = Field(
        0.0,
        ge=0,
        allow_inf_nan=False,
        description="the host's trial loop sleeps this long once during the approach, ms (0 = never); "
        "in lockstep the bench's virtual time runs on meanwhile",
    )
    host_stall_at_s: float | None = Field(
        None, ge=0, allow_inf_nan=False, description="when: seconds after the start of the approach"
    )
    host_stall_phase: float | None = Field(
        None,
        ge=0,
        le=1,
        allow_inf_nan=False,
        description="when, instead: this fraction of the planned time from the start to the cut-off",
    )


class SimConfig(_Section):
    """The simulated bench."""

    clock: Literal["lockstep", "realtime"] = Field("lockstep", description="virtual time (deterministic) or wall clock")
    seed: int = Field(0, description="seed of every random source of the simulated bench")
    substeps: int = Field(10, ge=1, le=1000, description="plant integration steps per control period")
    current_loop_tau_s: float = Field(1.0e-4, ge=0, description="current loop time constant (first-order lag), s")
    current_noise_a: float = Field(0.01, ge=0, description="standard deviation of measured current noise, A")
    encoder_counts_per_rev: int = Field(16384, ge=0, description="motor encoder resolution; 0 = ideal")
    prms_rate_hz: float = Field(2000.0, gt=0, description="PRMS sample rate of the simulated device, Hz")
    can_interface: str | None = Field(
        None,
        description="real-time clock only: python-can interface the bench and host share "
        "(None = in-process 'virtual'; 'socketcan' with can_channel 'vcan0' on Linux)",
    )
    can_channel: str | None = Field(None, description="channel for can_interface (None = a private in-process channel)")
    realtime_process: bool = Field(
        True,
        description="real-time clock: run the bench in its own process (it then never competes "
        "with the host for the interpreter); False runs it in a thread of the host's process",
    )
    cold_start: bool = Field(
        False,
        description="lockstep clock: true powers the controllers on as the bench starts (a BOOT heartbeat, "
        "IDLE after the firmware's 50 ms boot), as after switching the bench on; false: they were on and "
        "booted before, as in a lab session, and are IDLE at the first SYNC. A real-time bench always boots",
    )
    faults: SimFaultsConfig = Field(default_factory=SimFaultsConfig)
    # -- fidelity: the bench is not its own model (sim_backend/truth.py says where each default
    # comes from). Only the simulated bench reads these; the host keeps the nominal values.
    ideal: bool = Field(
        False,
        description="true: the plant integrates exactly the nominal parameters "
        "(no draw, no cogging, no current offset), the bench as it was before these fields",
    )
    truth_seed: int = Field(
        0, description="which bench unit is drawn within the tolerances (repeats keep it; noise follows seed)"
    )
    inertia_tolerance: float = Field(
        0.10, ge=0, lt=1, allow_inf_nan=False, description="true motor+gear inertia within ± this fraction of nominal"
    )
    coulomb_tolerance: float = Field(
        0.20, ge=0, lt=1, allow_inf_nan=False, description="true Coulomb friction within ± this fraction of nominal"
    )
    viscous_tolerance: float = Field(
        0.20, ge=0, lt=1, allow_inf_nan=False, description="true viscous friction within ± this fraction of nominal"
    )
    torque_constant_tolerance: float = Field(
        0.10, ge=0, lt=1, allow_inf_nan=False, description="true k_t within ± this fraction of nominal"
    )
    cogging_torque_nm: float = Field(
        1.6e-3, ge=0, allow_inf_nan=False, description="cogging torque amplitude at each motor shaft, N·m"
    )
    cogging_periods_per_rev: int = Field(24, ge=1, description="cogging periods per motor revolution")
    current_offset_a: float = Field(
        0.03, ge=0, allow_inf_nan=False, description="current-sensor offset of each drive within ± this, A"
    )
    velocity_window_s: float = Field(
        1.0e-3,
        ge=0,
        le=0.02,
        allow_inf_nan=False,
        description="the drive reports speed as the difference of two quantised "
        "encoder readings this far apart, s (0 = the true speed)",
    )


Reaction = Literal["cutoff", "on-detection"]


class TunedObserver(_Section):
    """The observer `dmadrive tune-observer` picked for one control period."""

    period_ms: float = Field(gt=0, le=20, allow_inf_nan=False, description="the control period it is for, ms")
    time_constant_cycles: float = Field(
        gt=0, allow_inf_nan=False, description="residual time constant 1/(K T), in cycles"
    )
    free_motion_band_n: float = Field(
        ge=0, allow_inf_nan=False, description="largest |estimate| seen in free motion with it, N"
    )


class ObserverConfig(_Section):
    """The collision observer (``[observer]``); ``tuned`` is written by ``dmadrive tune-observer``."""

    band_n: float = Field(
        15.0, gt=0, allow_inf_nan=False, description="detection band: |estimate| above it is a collision, N"
    )
    free_motion_limit_n: float = Field(
        10.0,
        gt=0,
        allow_inf_nan=False,
        description="the free-motion estimate must stay within ± this (the study's rule), N",
    )
    tune_margin: float = Field(
        0.2,
        ge=0,
        lt=1,
        allow_inf_nan=False,
        description="tuning keeps the measured free-motion band below (1 − margin) × the limit",
    )
    time_constant_cycles: float = Field(
        10.0, gt=0, allow_inf_nan=False, description="residual time constant, cycles, for a period with no tuned entry"
    )
    tuned: list[TunedObserver] = Field(default_factory=list, description="tuned observers, one per period")

    def time_constant_for(self, period_ms: float) -> float:
        """The tuned time constant (cycles) for this period, else ``time_constant_cycles``."""
        for t in self.tuned:
            if abs(t.period_ms - period_ms) < 1e-9:
                return t.time_constant_cycles
        return self.time_constant_cycles


class ExperimentConfig(_Section):
    """One trial's settings."""

    mode: Mode = Field(Mode.DMA, description="dma, sda-sun or sda-ring")
    gamma: float | None = Field(None, ge=0, le=1, description="internal speed ratio γ for DMA; None = γ_opt")
    speed_m_s: float = Field(0.4, gt=0, le=2.0, description="tip speed at contact, m/s")
    period_ms: float = Field(1.0, gt=0, le=20, description="control sampling period T, ms")
    cutoff_distance_m: float = Field(
        0.002, ge=0, description="torques go to zero this far (tip arc length) before contact, m"
    )
    record_after_contact_s: float = Field(0.25, gt=0, description="how long to keep cycling after first contact, s")
    repeats: int = Field(1, ge=1, description="trials per setting")
    out_dir: Path = Field(Path("runs"), description="parent folder of run folders")
    max_link_speed_rad_s: float = Field(
        4.0, gt=0, description="soft limit on link speed; beyond it the trial aborts, rad/s"
    )
    min_link_angle_rad: float = Field(-1.0, description="soft limit on link angle, rad")
    max_link_angle_rad: float = Field(0.3, description="soft limit on link angle, rad")
    reaction: Reaction | None = Field(
        None,
        description="cutoff: torques zero just before contact (passive impact); on-detection: track "
        "through contact, zero torque from the cycle the observer detects it; None: the experiment's default",
    )
    reaction_backstop_s: float = Field(
        0.05,
        gt=0,
        allow_inf_nan=False,
        description="on-detection: zero torque at the latest this long after the planned contact, detected or not, s",
    )

    @property
    def period_s(self) -> float:
        return self.period_ms * 1e-3


class TelemetryConfig(_Section):
    """Live telemetry of a running trial (a read-only Foxglove WebSocket server)."""

    mode: Literal["auto", "on", "off"] = Field(
        "auto", description="auto: on for real-time trials (hardware, or [sim] clock = realtime), off in lockstep"
    )
    host: str = Field("127.0.0.1", description="address the server binds to; loopback only")
    port: int = Field(8765, ge=0, le=65535, description="TCP port (0 = any free port); Foxglove's default is 8765")
    rate_hz: float = Field(100.0, gt=0, le=1000, description="most messages per second per channel, Hz")


class Config(_Section):
    """The whole configuration. ``Config()`` is the bench of MODEL.md on the simulated backend."""

    bench: BenchConfig = Field(default_factory=BenchConfig)
    actuator: ActuatorConfig = Field(default_factory=ActuatorConfig)
    target: TargetConfig = Field(default_factory=TargetConfig)
    controller: ControllerConfig = Field(default_factory=ControllerConfig)
    can: CanConfig = Field(default_factory=CanConfig)
    prms: PrmsConfig = Field(default_factory=PrmsConfig)
    backend: BackendConfig = Field(default_factory=BackendConfig)
    sim: SimConfig = Field(default_factory=SimConfig)
    observer: ObserverConfig = Field(default_factory=ObserverConfig)
    experiment: ExperimentConfig = Field(default_factory=ExperimentConfig)
    telemetry: TelemetryConfig = Field(default_factory=TelemetryConfig)

    @model_validator(mode="after")
    def _angles(self) -> Config:
        # Two checks, so the message blames the field that is out of place.
        e, b = self.experiment, self.bench
        if not b.contact_angle_rad > b.start_angle_rad:
            raise ValueError(
                f"bench.contact_angle_rad: must be > bench.start_angle_rad ({b.start_angle_rad:g}, "
                f"the approach runs in +θ_L), got {b.contact_angle_rad!r}"
            )
        if not e.min_link_angle_rad < b.start_angle_rad:
            raise ValueError(
                f"bench.start_angle_rad: must be > experiment.min_link_angle_rad ({e.min_link_angle_rad:g}), "
                f"got {b.start_angle_rad!r}"
            )
        return self


_RULES = {
    "greater_than": "must be > {gt}",
    "greater_than_equal": "must be >= {ge}",
    "less_than": "must be < {lt}",
    "less_than_equal": "must be <= {le}",
    "extra_forbidden": "unknown field",
    "finite_number": "must be a finite number",
    "missing": "is required",
}


def format_validation_error(err: ValidationError, prefix: str = "") -> str:
    """One line per problem: ``section.field: rule, got value``."""
    lines = []
    for e in err.errors():
        loc = ".".join(str(p) for p in (prefix, *e["loc"]) if p != "")
        template = _RULES.get(e["type"])
        ctx = {k: _num(v) for k, v in e.get("ctx", {}).items()}
        rule = template.format(**ctx) if template else e["msg"].removeprefix("Value error, ")
        got = e.get("input")
        if e["type"] in ("missing",) or isinstance(got, dict):
            lines.append(f"{loc}: {rule}" if loc else rule)
        else:
            lines.append(f"{loc}: {rule}, got {got!r}" if loc else f"{rule}, got {got!r}")
    return "\n".join(lines)


def _num(v: Any) -> Any:
    return int(v) if isinstance(v, float) and v.is_integer() else v


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> Config:
    """Load and validate a TOML config; ``None`` gives the defaults (simulated bench).

    ``overrides`` is a nested dict applied over the file (command-line options), e.g.
    ``{"experiment": {"speed_m_s": 0.3}}``. Raises :class:`UserError` naming the field.
    """
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise UserError(f"config file not found: {p}") from None
        except IsADirectoryError:
            raise UserError(f"config file {p} is a directory, not a TOML file") from None
        except UnicodeDecodeError as exc:
            raise UserError(f"{p}: not a text file (not UTF-8 at byte {exc.start}), not a TOML config") from None
        except tomllib.TOMLDecodeError as exc:
            raise UserError(f"{p}: not valid TOML: {exc}") from None
        except OSError as exc:  # permission denied, a device, ...
            raise UserError(f"config file {p}: cannot read: {exc.strerror or exc}") from None
    if overrides:
        data = _merge(data, overrides)
    # Overlay on the defaults so that a partial section ([actuator.sun] reduction = 300)
    # keeps the other fields of that motor; unknown keys still reach validation.
    data = _merge(Config().model_dump(), data)
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        raise UserError(format_validation_error(exc)) from None


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def config_to_dict(cfg: Config) -> dict[str, Any]:
    """JSON-ready dict of the resolved configuration."""
    return cfg.model_dump(mode="json")
