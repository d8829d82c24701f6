"""Bringing the two controllers up, as the actuator starts: what the wire can carry, the
parameters written, the state requests until the heartbeats confirm them.

Runs while the actuator streams zero-torque COMMANDs (the stream feeds the firmware
watchdog; a state change never pauses it): these coroutines only send requests and wait
for replies that the motor proxies see on the link. Every wait ends by the start-up
deadline. Errors are :class:`ActuatorError`, a :class:`~dmadrive.errors.DmadriveError`
whose message is one line naming the cause (the command line prints it and exits 2).
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

from . import protocol
from .errors import DmadriveError, UserError
from .limits import ActuatorLimits, MotorLimits
from .motor import MotorController, MotorError
from .protocol import ControllerState, Param, StateRequestKind

__all__ = ["ActuatorError", "ControllerSettings", "PeriodMismatch", "check_against_protocol", "configure_both"]


class ActuatorError(DmadriveError):
    """The actuator could not start or stop as asked; raised only after making it safe.
    Its message is one line naming the cause (the command line prints it, exit 2)."""


class PeriodMismatch(ActuatorError):
    """The SYNCs on the bus come at another period than the actuator was built for."""


@dataclass(frozen=True, slots=True)
class ControllerSettings:
    """What is written to both controllers besides their limits: the firmware watchdog
    (cycles without a valid COMMAND before zero torque and a fault), the heartbeat
    period, ms, and the torque lease (SYNCs a COMMAND's torque holds for: PROTOCOL.md,
    "Envelope")."""

    watchdog_cycles: int
    heartbeat_period_ms: int
    hold_cycles: int = 2


def check_against_protocol(limits: ActuatorLimits, settings: ControllerSettings) -> None:
    """Refuse limits and settings the wire cannot carry now, not at the first cycle; the
    :class:`~dmadrive.errors.UserError` names the config field."""
    for role, lim in (("sun", limits.sun), ("ring", limits.ring)):
        field_name = "TauSun" if role == "sun" else "TauRing"
        tau = lim.max_torque_nm
        probe = protocol.Command(0, tau, 0.0) if role == "sun" else protocol.Command(0, 0.0, tau)
        try:
            protocol.check_range(probe)
        except protocol.OutOfRange as exc:
            raise UserError(
                f"actuator.{role}.torque_limit_nm: {lim.max_torque_nm:g} N·m exceeds COMMAND.{field_name} "
                f"range [{exc.minimum:g}, {exc.maximum:g}] N·m"
            ) from None
        for param, value, name in (
            (Param.CURRENT_LIMIT_A, lim.current_a, "current_limit_a"),
            (Param.TORQUE_CONSTANT_NM_PER_A, lim.torque_constant_nm_per_a, "torque_constant_nm_per_a"),
            (Param.VELOCITY_LIMIT_RAD_S, lim.velocity_rad_s, "velocity_limit_rad_s"),
        ):
            _check_param(param, value, f"actuator.{role}.{name}")
    _check_param(Param.WATCHDOG_CYCLES, settings.watchdog_cycles, "controller.watchdog_cycles")
    _check_param(Param.HOLD_CYCLES, settings.hold_cycles, "controller.hold_cycles")
    if settings.hold_cycles >= settings.watchdog_cycles:
        raise UserError(
            f"controller.hold_cycles: must be below the watchdog's {settings.watchdog_cycles} cycles, "
            f"got {settings.hold_cycles}"
        )
    _check_param(Param.HEARTBEAT_PERIOD_MS, settings.heartbeat_period_ms, "controller.heartbeat_period_s (in ms)")


def _check_param(param: Param, value: float, name: str) -> None:
    lo, hi, unit = protocol.param_range(param)
    if not lo <= value <= hi:
        raise UserError(f"{name}: must be in [{lo:g}, {hi:g}] {unit} for the controller, got {value!r}")


async def configure_both(
    motors: tuple[tuple[MotorController, MotorLimits], tuple[MotorController, MotorLimits]],
    settings: ControllerSettings,
    *,
    period_s: float,
    param_timeout_s: float,
    deadline: float,
) -> None:
    """Both controllers at once, each: wait for its first heartbeat, check its protocol
    version, clear a fault, write its parameters, enable it. The first failure stops the
    other and is raised as is. ``deadline`` is on the motors' link clock."""
    tasks = [
        asyncio.ensure_future(_configure_one(motor, lim, settings, period_s, param_timeout_s, deadline))
        for motor, lim in motors
    ]
    try:
        await asyncio.gather(*tasks)
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)


async def _configure_one(
    motor: MotorController,
    lim: MotorLimits,
    settings: ControllerSettings,
    period_s: float,
    param_timeout_s: float,
    deadline: float,
) -> None:
    now = motor.link.clock.now
    try:
        if motor.state is None:
            await motor.wait_state(*ControllerState, timeout_s=max(deadline - now(), 0.0))
        if motor.protocol_version != protocol.PROTOCOL_VERSION:
            raise ActuatorError(
                f"{motor.name} speaks protocol version {motor.protocol_version}, this host "
                f"version {protocol.PROTOCOL_VERSION}: update the firmware or dmadrive"
            )
        if motor.state is ControllerState.BOOT:
            await motor.wait_state(ControllerState.IDLE, ControllerState.FAULT, timeout_s=max(deadline - now(), 0.0))
        if motor.state is ControllerState.FAULT:
            await request_state(motor, StateRequestKind.CLEAR_FAULTS, ControllerState.IDLE, period_s, deadline)
        for param, value in (
            (Param.WATCHDOG_CYCLES, settings.watchdog_cycles),
            (Param.HOLD_CYCLES, settings.hold_cycles),  # after the watchdog: the lease must stay shorter
            (Param.HEARTBEAT_PERIOD_MS, settings.heartbeat_period_ms),
            (Param.TORQUE_CONSTANT_NM_PER_A, lim.torque_constant_nm_per_a),
            (Param.CURRENT_LIMIT_A, lim.current_a),
            (Param.VELOCITY_LIMIT_RAD_S, lim.velocity_rad_s),
        ):
            await motor.set_param(param, value, timeout_s=min(param_timeout_s, max(deadline - now(), 0.0)))
        await request_state(motor, StateRequestKind.ENABLE, ControllerState.ENABLED, period_s, deadline)
    except MotorError as exc:
        raise ActuatorError(f"start-up failed: {exc}") from None


async def request_state(
    motor: MotorController, kind: StateRequestKind, state: ControllerState, period_s: float, deadline: float
) -> None:
    """Send a state request until the heartbeat shows ``state`` (it answers at once; a lost
    request is sent again every few periods) or the deadline passes (``MotorError``)."""
    now = motor.link.clock.now
    retry_s = max(5 * period_s, 0.02)
    while True:
        motor.request(kind)
        remaining = deadline - now()
        try:
            await motor.wait_state(state, timeout_s=max(min(retry_s, remaining), 0.0))
            return
        except MotorError:
            if now() >= deadline:
                raise
