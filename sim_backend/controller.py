"""The simulated motor controller firmware: firmware_proto/PROTOCOL.md in Python, sans-IO.

Frames in, frames out, time passed in; no threads, no sockets, no clock of its own. A
runner (the lockstep bus, the real-time runner, a python-can Notifier) delivers every
frame seen on the bus to :meth:`SimController.handle`, a SYNC to :meth:`on_sync` (directly
or through ``handle``) and calls :meth:`poll` now and then for heartbeats and timeouts; it
puts whatever comes back on the bus. The sun controller builds the SYNC frames
(:meth:`make_sync`) on its precise timer; the runner then delivers each SYNC to every
controller, the sun included.

The first call that passes a time powers the controller on at that time (a BOOT heartbeat,
then IDLE after ``boot_time_s``), unless :meth:`SimController.powered_before` said it was
on and booted already (then that first call enters IDLE). Behind the controller sits a
:class:`MotorAxis`: the current loop and the plant.

The safety envelope of protocol 2 (PROTOCOL.md, "Envelope") lives here too: the torque
lease (``hold_cycles``), the per-trial speed envelope and the armed cut-off. Each of them
only ever sets the current to zero. ``ControllerParams.envelope = False`` builds the
firmware without them (torque held until the watchdog, ARM answered but not enforced):
only so that tests can show what the envelope prevents.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal, Protocol

import can

from dmadrive import protocol as proto
from dmadrive.errors import UserError
from dmadrive.protocol import ControllerState, Fault, FeedbackStatus, Param, StateRequestKind

_ENABLED, _FAULT = int(FeedbackStatus.ENABLED), int(FeedbackStatus.FAULT)
# The states as module names: an enum member read from its class costs ~0.2 µs (a metaclass
# lookup), a global ~15 ns, and the firmware compares its state a dozen times every SYNC.
_BOOT, _IDLE = ControllerState.BOOT, ControllerState.IDLE
_ENABLED_STATE, _FAULT_STATE = ControllerState.ENABLED, ControllerState.FAULT
_CURRENT_LIMITED, _COMMAND_MISSED = int(FeedbackStatus.CURRENT_LIMITED), int(FeedbackStatus.COMMAND_MISSED)
#: every FEEDBACK status, indexed by its bits
_FEEDBACK_STATUS = tuple(FeedbackStatus(i) for i in range(16))
_CYCLE_MODULUS = proto.CYCLE_MODULUS
#: proto.cycle_delta(newer, older) indexed by (newer - older) mod the counter's period, from
#: cycle_delta itself: the same int for integer counters, a tuple index instead of a call
#: every SYNC ((n - o + M/2) % M == ((n - o) % M + M/2) % M).
_CYCLE_DELTA = tuple(proto.cycle_delta(d, 0) for d in range(_CYCLE_MODULUS))

#: OVER_CURRENT when the measured current exceeds this multiple of the current limit: the
#: current loop may overshoot a little, a short or a runaway loop overshoots a lot.
OVER_CURRENT_RATIO = 1.25
#: Before two SYNCs have been seen the SYNC period is unknown; assume the slowest period a
#: bench runs at (20 ms) for the SYNC_LOST timeout.
FALLBACK_SYNC_PERIOD_S = 0.020
#: Faults whose cause is an event, gone as soon as it happened: CLEAR_FAULTS always clears them.
EVENT_FAULTS = Fault.WATCHDOG | Fault.COMMAND_INVALID | Fault.SYNC_LOST
#: An ARM's reference cycle may be at most this many SYNCs old (PROTOCOL.md, "Armed cut-off"):
#: beyond half the counter's period an 8-bit cycle cannot be placed.
ARM_MAX_AGE_CYCLES = proto.CYCLE_MODULUS // 2 - 1

Role = Literal["sun", "ring"]


class MotorAxis(Protocol):
    """The drive behind one controller: current loop, motor, encoder."""

    def measure(self) -> tuple[float, float, float]:
        """(position_rad, velocity_rad_s, current_a) at the motor shaft, sampled now."""
        ...

    def command_current(self, current_a: float) -> None:
        """Current setpoint, A; the plant applies it from now on."""
        ...


#: the largest per-trial speed envelope the wire can carry (the DBC's), rad/s: the firmware's
#: default, which leaves the envelope off until the host writes the trial's own
_TRIAL_SPEED_WIRE_MAX_RAD_S = proto.param_range(Param.TRIAL_SPEED_LIMIT_RAD_S)[1]


@dataclass
class ControllerParams:
    """The firmware's parameters (PARAM_SET / PARAM_GET); ranges from the DBC."""

    watchdog_cycles: int = 20
    current_limit_a: float = 8.0
    torque_constant_nm_per_a: float = 0.0302
    velocity_limit_rad_s: float = 1200.0
    heartbeat_period_s: float = 0.1
    #: the torque lease: SYNCs a COMMAND's torque holds for, below watchdog_cycles
    hold_cycles: int = 2
    #: per-trial speed envelope, rad/s; the default (the wire maximum) is off until the host writes it
    trial_speed_limit_rad_s: float = _TRIAL_SPEED_WIRE_MAX_RAD_S
    #: time from power-on to IDLE, s (not a wire parameter)
    boot_time_s: float = 0.05
    #: build option, not a wire parameter: False = protocol-1 behaviour (no lease, no speed
    #: envelope, ARM stored but not enforced), for tests that show what the envelope prevents
    envelope: bool = True

    def __post_init__(self) -> None:
        for param in Param:
            value = self.get(param)
            lo, hi, unit = proto.param_range(param)
            if not lo <= value <= hi:
                name = _PARAM_FIELD[param]
                shown = getattr(self, name)
                raise UserError(f"{name}: must be in [{lo:g}, {hi:g}] {unit} on the wire, got {shown!r}")
        if not self.boot_time_s >= 0:
            raise UserError(f"boot_time_s: must be >= 0, got {self.boot_time_s!r}")
        if self.hold_cycles >= self.watchdog_cycles:
            raise UserError(
                f"hold_cycles: must be below watchdog_cycles ({self.watchdog_cycles}), got {self.hold_cycles!r}"
            )

    def allows(self, param: Param, wire_value: float) -> bool:
        """Whether ``wire_value`` (in range) keeps the lease shorter than the watchdog."""
        if param is Param.HOLD_CYCLES:
            return wire_value < self.watchdog_cycles
        if param is Param.WATCHDOG_CYCLES:
            return wire_value > self.hold_cycles
        return True

    def get(self, param: Param) -> float:
        """The parameter in its wire unit (heartbeat period in ms)."""
        value = getattr(self, _PARAM_FIELD[param])
        return value * 1000.0 if param is Param.HEARTBEAT_PERIOD_MS else float(value)

    def set(self, param: Param, wire_value: float) -> None:
        """Store a (validated) wire value."""
        if param is Param.HEARTBEAT_PERIOD_MS:
            self.heartbeat_period_s = wire_value / 1000.0
        elif param is Param.WATCHDOG_CYCLES:
            self.watchdog_cycles = int(wire_value)
        elif param is Param.HOLD_CYCLES:
            self.hold_cycles = int(wire_value)
        else:
            setattr(self, _PARAM_FIELD[param], wire_value)


_PARAM_FIELD = {
    Param.WATCHDOG_CYCLES: "watchdog_cycles",
    Param.CURRENT_LIMIT_A: "current_limit_a",
    Param.TORQUE_CONSTANT_NM_PER_A: "torque_constant_nm_per_a",
    Param.VELOCITY_LIMIT_RAD_S: "velocity_limit_rad_s",
    Param.HEARTBEAT_PERIOD_MS: "heartbeat_period_s",
    Param.HOLD_CYCLES: "hold_cycles",
    Param.TRIAL_SPEED_LIMIT_RAD_S: "trial_speed_limit_rad_s",
}


@dataclass
class ControllerStats:
    """What the firmware counted since power-on (all counts)."""

    frames_in: int = 0
    frames_out: int = 0
    #: frames not sent because the controller is silent (set_silent)
    frames_suppressed: int = 0
    syncs: int = 0
    feedbacks: int = 0
    heartbeats: int = 0
    #: valid COMMANDs acted on (ENABLED)
    commands_applied: int = 0
    #: valid COMMANDs seen outside ENABLED (they feed the watchdog bookkeeping only)
    commands_ignored: int = 0
    #: COMMANDs whose cycle counter is not the latest SYNC's
    commands_stale: int = 0
    #: COMMANDs for the current cycle with a torque outside its range
    commands_invalid: int = 0
    #: SYNCs without a valid COMMAND since the previous SYNC (any state)
    cycles_without_command: int = 0
    watchdog_trips: int = 0
    decode_errors: int = 0
    unknown_ids: int = 0
    state_requests: int = 0
    requests_refused: int = 0
    param_sets: int = 0
    param_refused: int = 0
    param_gets: int = 0
    #: torque leases that ended (a non-zero torque zeroed for want of a fresh COMMAND)
    lease_expiries: int = 0
    #: armed cut-offs that took effect
    cutoffs: int = 0
    #: valid COMMANDs applied as zero because the armed cut-off had passed
    commands_cut: int = 0
    arms: int = 0
    arms_refused: int = 0
    speed_envelope_trips: int = 0


class SimController:
    """One simulated controller (node ``node_id``) driving the ``role`` motor."""

    #: when it was switched on, s (None: off; -inf: long before the first call)
    _powered_on_s: float | None

    def __init__(self, node_id: int, role: Role, axis: MotorAxis, params: ControllerParams | None = None) -> None:
        if type(node_id) is not int or not 1 <= node_id <= proto.MAX_NODE_ID:
            raise UserError(f"node_id: must be an integer in [1, {proto.MAX_NODE_ID}], got {node_id!r}")
        if role not in ("sun", "ring"):
            raise UserError(f"role: must be 'sun' or 'ring', got {role!r}")
        self.node_id = node_id
        self.role: Role = role
        self.axis = axis
        self._factory_params = replace(params) if params is not None else ControllerParams()
        self._torque_lo, self._torque_hi, _ = proto.signal_range("COMMAND", "TauSun" if role == "sun" else "TauRing")
        self._vel_lo, self._vel_hi, _ = proto.signal_range("FEEDBACK", "Velocity")
        self._cur_lo, self._cur_hi, _ = proto.signal_range("FEEDBACK", "Current")
        #: the FEEDBACK signals' ranges, in the order _feedback saturates them
        self._feedback_bounds = (self._vel_lo, self._vel_hi, self._cur_lo, self._cur_hi)
        self._silent = False
        self._power_off()

    # -- public state --------------------------------------------------------------
    @property
    def silent(self) -> bool:
        """True while the controller sends nothing (it still receives and acts)."""
        return self._silent

    @property
    def cycle(self) -> int | None:
        """Counter of the latest SYNC seen, None before the first."""
        return self._cycle

    @property
    def cut_off(self) -> bool:
        """True from the armed cut-off SYNC on (torque zero whatever the COMMANDs say)."""
        return self._cut

    @property
    def armed_at_cycle(self) -> int | None:
        """Unwrapped cycle of the armed cut-off, None when not armed."""
        return self._arm_at

    @property
    def unwrapped_cycle(self) -> int | None:
        """The latest SYNC's counter without the 8-bit wrap (None before the first SYNC)."""
        return self._unwrapped

    @property
    def silent_cycles(self) -> int:
        """Consecutive SYNCs while ENABLED without a valid COMMAND (the watchdog's count)."""
        return self._silent_cycles

    # -- fault-injection hooks -----------------------------------------------------
    def inject_fault(self, fault: Fault, persistent: bool = False) -> None:
        """Latch ``fault`` as if the firmware had detected it (torque zero, state FAULT).

        With ``persistent`` its cause stays until :meth:`resolve_fault`, so CLEAR_FAULTS
        cannot clear it; otherwise the cause is gone at once. The heartbeat saying why
        goes out with the next frames the controller returns.
        """
        if persistent:
            self._held_causes |= fault
        self._outbox.extend(self._fault(fault))

    def resolve_fault(self, fault: Fault) -> None:
        """The persistent cause of ``fault`` is gone (CLEAR_FAULTS can now clear it)."""
        self._held_causes &= ~fault

    def set_silent(self, silent: bool) -> None:
        """Mute the transmitter: every frame the controller would send is dropped and counted."""
        self._silent = silent

    def power_cycle(self) -> None:
        """Switch off: the next call powers on again (BOOT, factory parameters, no faults)."""
        self._power_off()

    def powered_before(self) -> None:
        """Powered on and booted long before the first call (a lab's bench is switched on
        before its session): the boot-up heartbeat went out before anyone listened, and the
        first call finds the boot over, entering IDLE (or FAULT) with its heartbeat. Factory
        parameters, as after :meth:`power_cycle`."""
        self._power_off()
        self._powered_on_s = -math.inf

    # -- the runner's calls --------------------------------------------------------
    def make_sync(self, cycle: int) -> can.Message:
        """The SYNC frame of ``cycle`` (the sun controller's timer on hardware). Only builds
        the frame: deliver it to every controller (this one too) with handle/on_sync."""
        return proto.encode(proto.Sync(cycle))

    def handle(self, frame: can.Message, now_s: float, msg: proto.Message | None = None) -> list[can.Message]:
        """Any frame seen on the bus at ``now_s``; returns the frames to send in reply.

        ``msg``: ``frame`` already decoded (the bench decodes a host frame once for all
        its controllers); ``None`` decodes it here.
        """
        out = self._wake(now_s)
        self.stats.frames_in += 1
        if msg is None:
            try:
                msg = proto.decode(frame)
            except proto.UnknownId:
                self.stats.unknown_ids += 1
                return self._emit(out)
            except proto.DecodeError:
                self.stats.decode_errors += 1
                return self._emit(out)
        kind = type(msg)
        if kind is proto.Command:
            out += self._on_command(msg)  # type: ignore[arg-type]
        elif kind is proto.Sync:
            out += self._sync(msg.cycle, now_s)  # type: ignore[union-attr]
        elif kind is proto.StateRequest and msg.node_id in (proto.BROADCAST_NODE_ID, self.node_id):  # type: ignore[union-attr]
            out += self._on_request(msg.request, now_s)  # type: ignore[union-attr]
        elif kind is proto.ParamSet and msg.node_id == self.node_id:  # type: ignore[union-attr]
            out += self._on_param_set(msg, now_s)  # type: ignore[arg-type]
        elif kind is proto.ParamGet and msg.node_id == self.node_id:  # type: ignore[union-attr]
            self.stats.param_gets += 1
            out.append(self._param_reply(msg.param, ok=True))  # type: ignore[union-attr]
        elif kind is proto.Arm and msg.node_id == self.node_id:  # type: ignore[union-attr]
            out.append(self._on_arm(msg))  # type: ignore[arg-type]
        # FEEDBACK, HEARTBEAT, PARAM_REPLY of other controllers and frames for other nodes: not ours.
        return self._emit(out)

    def on_sync(self, cycle: int, now_s: float) -> list[can.Message]:
        """A SYNC of ``cycle`` is on the bus: sample, count the watchdog, return FEEDBACK."""
        out = self._wake(now_s)
        out += self._sync(cycle, now_s)
        return self._emit(out)

    def poll(self, now_s: float) -> list[can.Message]:
        """Heartbeat when due, BOOT -> IDLE after boot, SYNC_LOST when the cycle stopped."""
        out = self._wake(now_s)
        # Right after a SYNC at this very instant (the bench polls in the tick that sent it)
        # no time has passed since it: neither timeout below can fire (0 > a limit >= 0 is
        # false), so the arithmetic is skipped with the same result.
        if self.state is _ENABLED_STATE and now_s != self._last_sync_s:
            last_sync_s = -math.inf if self._last_sync_s is None else self._last_sync_s
            reference = max(last_sync_s, self._enabled_s)
            period = self._sync_period_s or FALLBACK_SYNC_PERIOD_S
            if now_s - reference > self.params.watchdog_cycles * period:
                out += self._fault(Fault.SYNC_LOST)
            elif (
                self.current_a != 0.0 and self.params.envelope and now_s - reference > self.params.hold_cycles * period
            ):
                # the lease in time: no SYNC to count it by (the sun's timer stopped)
                self._end_lease()
        if now_s >= self._next_heartbeat_s:
            out.append(self._heartbeat(now_s))
        return self._emit(out)

    # -- internals -----------------------------------------------------------------
    def _power_off(self) -> None:
        self.params = replace(self._factory_params)
        self.state = _BOOT
        self.faults = Fault(0)
        #: torque applied at the motor shaft, N·m (after the current limit)
        self.torque_nm = 0.0
        #: current setpoint given to the axis, A
        self.current_a = 0.0
        self.current_limited = False
        self.stats = ControllerStats()
        self._held_causes = Fault(0)
        self._outbox: list[can.Message] = []
        self._powered_on_s = None
        self._now_s = 0.0
        self._next_heartbeat_s = math.inf
        self._cycle: int | None = None
        self._command_this_cycle = False
        self._silent_cycles = 0
        self._last_sync_s: float | None = None
        self._sync_period_s: float | None = None
        self._enabled_s = -math.inf
        # the envelope: SYNCs since the last applied COMMAND, the unwrapped counter, the arm
        self._lease_syncs = 0
        self._unwrapped: int | None = None
        self._arm_at: int | None = None
        self._arm_ref = 0
        self._arm_after = 0
        self._cut = False
        #: the SYNC counter at which the latest armed cut-off took effect (None: none yet)
        self.last_cutoff_cycle: int | None = None

    def _wake(self, now_s: float) -> list[can.Message]:
        """Power on at the first call, finish booting when due; returns queued frames."""
        self._now_s = now_s
        if not self._outbox and self.state is not _BOOT and self._powered_on_s is not None:
            return []  # on, booted, nothing queued: every call of a run
        out, self._outbox = self._outbox, []
        if self._powered_on_s is None:
            self._powered_on_s = now_s
            out.append(self._heartbeat(now_s))  # the boot-up heartbeat
        if self.state is _BOOT and now_s - self._powered_on_s >= self.params.boot_time_s:
            out += self._set_state(_FAULT_STATE if self.faults else _IDLE)
        return out

    def _emit(self, frames: list[can.Message]) -> list[can.Message]:
        if self._silent:
            self.stats.frames_suppressed += len(frames)
            return []
        self.stats.frames_out += len(frames)
        return frames

    def _heartbeat(self, now_s: float) -> can.Message:
        self.stats.heartbeats += 1
        self._next_heartbeat_s = now_s + self.params.heartbeat_period_s
        return proto.encode(proto.Heartbeat(self.node_id, self.state, self.faults, proto.PROTOCOL_VERSION))

    def _set_state(self, state: ControllerState) -> list[can.Message]:
        if state is self.state:
            return []
        self.state = state
        if state is not _ENABLED_STATE:
            self._apply_current(0.0)
        # entering or leaving ENABLED: no lease held, no arm (an ENABLE starts unarmed)
        self._lease_syncs = 0
        self._disarm()
        return [self._heartbeat(self._now_s)]

    def _disarm(self) -> None:
        self._arm_at = None
        self._arm_ref = self._arm_after = 0
        self._cut = False

    def _end_lease(self) -> None:
        if self.current_a != 0.0:
            self.stats.lease_expiries += 1
        self._apply_current(0.0)

    def _fault(self, fault: Fault) -> list[can.Message]:
        """Latch ``fault``: torque zero, state FAULT, an immediate heartbeat if anything changed."""
        self._apply_current(0.0)
        if fault & Fault.WATCHDOG and not self.faults & Fault.WATCHDOG:
            self.stats.watchdog_trips += 1
        new_bits = fault & ~self.faults
        self.faults |= fault
        if self.state is _BOOT:
            return [self._heartbeat(self._now_s)] if new_bits else []  # FAULT once booted
        if self.state is not _FAULT_STATE:
            return self._set_state(_FAULT_STATE)
        return [self._heartbeat(self._now_s)] if new_bits else []

    def _apply_current(self, current_a: float) -> None:
        limit = self.params.current_limit_a
        self.current_limited = abs(current_a) > limit
        # max(-limit, min(limit, current_a)) as the comparisons those builtins make (min keeps
        # its first argument unless the second is smaller, max unless it is larger): the same
        # float for every input, NaN (-> limit) and signed zeros included, without two calls.
        current_a = current_a if current_a < limit else limit
        current_a = current_a if current_a > -limit else -limit
        self.current_a = current_a
        self.torque_nm = current_a * self.params.torque_constant_nm_per_a
        self.axis.command_current(current_a)

    def _causes(self, sample: tuple[float, float, float], check_velocity: bool, check_envelope: bool = False) -> Fault:
        """Faults whose cause is present in this sample (and the held injected ones).

        ``check_envelope``: also the per-trial speed envelope (while the torque is live)."""
        position, velocity, current = sample
        causes = self._held_causes
        isfinite = math.isfinite  # spelt out, not all(<genexpr>): this runs every SYNC
        if not (isfinite(position) and isfinite(velocity) and isfinite(current)):
            return causes | Fault.ENCODER
        if abs(current) > OVER_CURRENT_RATIO * self.params.current_limit_a:
            causes |= Fault.OVER_CURRENT
        if check_velocity and abs(velocity) > self.params.velocity_limit_rad_s:
            causes |= Fault.VELOCITY_LIMIT
        if check_envelope and abs(velocity) > self.params.trial_speed_limit_rad_s:
            causes |= Fault.SPEED_ENVELOPE
        return causes

    def _sync(self, cycle: int, now_s: float) -> list[can.Message]:
        out: list[can.Message] = []
        stats = self.stats
        stats.syncs += 1
        sample = self.axis.measure()
        last_sync_s = self._last_sync_s
        if last_sync_s is not None and now_s > last_sync_s:
            self._sync_period_s = now_s - last_sync_s
        self._last_sync_s = now_s
        missed = not self._command_this_cycle
        if missed:
            stats.cycles_without_command += 1
        self._count_cycle(cycle)
        enabled = self.state is _ENABLED_STATE
        envelope = enabled and self.params.envelope
        if envelope:
            self._envelope_on_sync(cycle)
        if enabled:
            self._silent_cycles = silent = self._silent_cycles + 1 if missed else 0
            if silent >= self.params.watchdog_cycles:
                out += self._fault(Fault.WATCHDOG)
        if self.state is not _BOOT:
            # the speed limit guards what the drive does; an idle shaft may be spun from outside.
            # The trial's envelope only while the torque is live: after the armed cut-off the
            # passive impact may spin a motor past its planned share.
            enabled = self.state is _ENABLED_STATE
            causes = self._causes(sample, enabled, envelope and enabled and not self._cut)
            if causes and causes & ~self.faults:  # usually no cause: skip the Flag arithmetic
                if causes & Fault.SPEED_ENVELOPE and not self.faults & Fault.SPEED_ENVELOPE:
                    stats.speed_envelope_trips += 1
                out += self._fault(causes)
        self._cycle = cycle
        self._command_this_cycle = False
        feedback = self._feedback(cycle, sample, missed)
        if out:
            out.insert(0, feedback)
            return out
        return [feedback]

    def _count_cycle(self, cycle: int) -> None:
        """Advance the unwrapped counter by the step from the previous SYNC's counter.

        A repeated or older counter (duplicated, out of order) does not move it back, and
        the next step is taken from it: an error can only bring the cut-off earlier."""
        last = self._cycle
        if self._unwrapped is None or last is None:
            self._unwrapped = cycle
            return
        step = _CYCLE_DELTA[(cycle - last) % _CYCLE_MODULUS]
        if step > 0:
            self._unwrapped += step

    def _envelope_on_sync(self, cycle: int) -> None:
        """ENABLED, on a SYNC: the lease counts, the armed cut-off falls due."""
        self._lease_syncs += 1
        if self._lease_syncs >= self.params.hold_cycles and self.current_a != 0.0:
            self._end_lease()
        if (
            self._arm_at is not None
            and not self._cut
            and self._unwrapped is not None
            and self._unwrapped >= self._arm_at
        ):
            self._cut_off(cycle)

    def _cut_off(self, cycle: int | None) -> None:
        """The armed cut-off takes effect now, at the SYNC counter ``cycle``: zero current,
        and every later COMMAND applied as zero until a new ARM."""
        self._cut = True
        self.stats.cutoffs += 1
        self.last_cutoff_cycle = cycle
        self._apply_current(0.0)

    def _on_arm(self, msg: proto.Arm) -> can.Message:
        self.stats.arms += 1
        age = None if self._cycle is None else proto.cycle_delta(self._cycle, msg.cycle)
        if self.state is not _ENABLED_STATE or age is None or not 0 <= age <= ARM_MAX_AGE_CYCLES:
            self.stats.arms_refused += 1
            return proto.encode(
                proto.ArmReply(self.node_id, msg.cycle, msg.cutoff_after, False, self._arm_at is not None)
            )
        if msg.cutoff_after == 0:
            self._disarm()
        else:
            assert self._unwrapped is not None
            self._arm_at = self._unwrapped - age + msg.cutoff_after
            self._arm_ref, self._arm_after = msg.cycle, msg.cutoff_after
            # a re-arm replaces the previous arm, a cut-off already due applies at once
            self._cut = False
            if self.params.envelope and self._unwrapped >= self._arm_at:
                self._cut_off(self._cycle)
        armed = self._arm_at is not None
        return proto.encode(proto.ArmReply(self.node_id, self._arm_ref, self._arm_after, True, armed))

    def _feedback(self, cycle: int, sample: tuple[float, float, float], missed: bool) -> can.Message:
        self.stats.feedbacks += 1
        position, velocity, current = sample
        isfinite = math.isfinite
        if not (isfinite(position) and isfinite(velocity) and isfinite(current)):
            position = velocity = current = 0.0  # no valid reading; StatusFault says why
        # Bits as plain ints, then one member from a table: an IntFlag ``|`` builds a new
        # member each time, and this runs for every FEEDBACK.
        state = self.state
        bits = _ENABLED if state is _ENABLED_STATE else _FAULT if state is _FAULT_STATE else 0
        if self.current_limited:
            bits |= _CURRENT_LIMITED
        if missed:
            bits |= _COMMAND_MISSED
        status = _FEEDBACK_STATUS[bits]
        # Saturate at the signals' ranges: max(lo, min(hi, v)) spelt as in _apply_current.
        vel_lo, vel_hi, cur_lo, cur_hi = self._feedback_bounds
        velocity = velocity if velocity < vel_hi else vel_hi
        velocity = velocity if velocity > vel_lo else vel_lo
        current = current if current < cur_hi else cur_hi
        current = current if current > cur_lo else cur_lo
        return proto.encode(
            proto.Feedback(
                self.node_id,
                cycle,
                position,  # the encoder wraps it
                velocity,
                current,
                status,
            )
        )

    def _on_command(self, cmd: proto.Command) -> list[can.Message]:
        if self._cycle is None or cmd.cycle != self._cycle:
            self.stats.commands_stale += 1
            return []
        tau_sun, tau_ring = cmd.tau_sun_nm, cmd.tau_ring_nm
        if not (self._torque_lo <= tau_sun <= self._torque_hi and self._torque_lo <= tau_ring <= self._torque_hi):
            try:
                proto.check_range(cmd)  # decimal range edges: defer to the codec's exact rule
            except proto.EncodeError:
                self.stats.commands_invalid += 1
                return self._fault(Fault.COMMAND_INVALID) if self.state is not _BOOT else []
        self._command_this_cycle = True
        if self.state is not _ENABLED_STATE:
            self.stats.commands_ignored += 1
            return []
        self.stats.commands_applied += 1
        self._lease_syncs = 0
        if self._cut and self.params.envelope:
            self.stats.commands_cut += 1
            self._apply_current(0.0)
            return []
        tau = tau_sun if self.role == "sun" else tau_ring
        self._apply_current(tau / self.params.torque_constant_nm_per_a)
        return []

    def _on_request(self, request: StateRequestKind, now_s: float) -> list[can.Message]:
        """Every request is answered by a heartbeat (the state-change one, or an extra one)."""
        self.stats.state_requests += 1
        state = self.state
        out: list[can.Message] = []
        if state is _BOOT:
            self.stats.requests_refused += 1
        elif request is StateRequestKind.ENABLE:
            if state is _IDLE:
                self._silent_cycles = 0
                self._enabled_s = now_s
                out = self._set_state(_ENABLED_STATE)
            elif state is _FAULT_STATE:
                self.stats.requests_refused += 1
        elif request is StateRequestKind.DISABLE:
            if state is _ENABLED_STATE:
                out = self._set_state(_IDLE)
        elif request is StateRequestKind.CLEAR_FAULTS:  # noqa: SIM102 (one branch per request, as above)
            if state is _FAULT_STATE:
                causes = self._causes(self.axis.measure(), check_velocity=True, check_envelope=True)
                remaining = self.faults & causes & ~EVENT_FAULTS
                self.faults = remaining
                if remaining:
                    self.stats.requests_refused += 1
                else:
                    out = self._set_state(_IDLE)
        return out or [self._heartbeat(now_s)]

    def _on_param_set(self, msg: proto.ParamSet, now_s: float) -> list[can.Message]:
        self.stats.param_sets += 1
        try:
            proto.check_range(msg)
        except proto.EncodeError:
            self.stats.param_refused += 1
            return [self._param_reply(msg.param, ok=False)]
        if not self.params.allows(msg.param, msg.value):
            self.stats.param_refused += 1
            return [self._param_reply(msg.param, ok=False)]
        self.params.set(msg.param, msg.value)
        if msg.param is Param.HEARTBEAT_PERIOD_MS and self._next_heartbeat_s != math.inf:
            self._next_heartbeat_s = min(self._next_heartbeat_s, now_s + self.params.heartbeat_period_s)
        return [self._param_reply(msg.param, ok=True)]

    def _param_reply(self, param: Param, ok: bool) -> can.Message:
        return proto.encode(proto.ParamReply(self.node_id, param, self.params.get(param), ok))


__all__ = [
    "ARM_MAX_AGE_CYCLES",
    "EVENT_FAULTS",
    "FALLBACK_SYNC_PERIOD_S",
    "OVER_CURRENT_RATIO",
    "ControllerParams",
    "ControllerStats",
    "MotorAxis",
    "SimController",
]
