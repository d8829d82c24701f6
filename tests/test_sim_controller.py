"""sim_backend.controller: the firmware's state machine, watchdog, current limit, parameters
and heartbeats, driven frame by frame in virtual time (no bus, no threads)."""

from __future__ import annotations

import math

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmadrive import protocol as P
from dmadrive.errors import UserError
from dmadrive.protocol import ControllerState as S
from dmadrive.protocol import Fault, FeedbackStatus, Param, StateRequestKind
from sim_backend.axis import FreeAxis
from sim_backend.controller import ControllerParams, SimController

PERIOD_S = 0.001


class Bench:
    """One controller on a free axis, and a host that speaks through protocol.encode."""

    def __init__(self, role: str = "sun", node_id: int = 1, **params: float) -> None:
        self.axis = FreeAxis(inertia_kgm2=1.85e-5, coulomb_nm=0.0, viscous_nms=0.0)
        self.ctl = SimController(node_id, role, self.axis, ControllerParams(**params))  # type: ignore[arg-type]
        self.node = node_id
        self.now = 0.0
        self.cycle = -1
        self.out: list[P.Message] = []

    def _take(self, frames: list[can.Message]) -> list[P.Message]:
        msgs = [P.decode(f) for f in frames]
        self.out += msgs
        return msgs

    def send(self, msg: P.Message) -> list[P.Message]:
        return self._take(self.ctl.handle(P.encode(msg), self.now))

    def poll(self) -> list[P.Message]:
        return self._take(self.ctl.poll(self.now))

    def sync(self) -> list[P.Message]:
        """Advance one period, SYNC, return the controller's frames (FEEDBACK first)."""
        self.now += PERIOD_S
        self.axis.step(PERIOD_S)
        self.cycle = (self.cycle + 1) % P.CYCLE_MODULUS
        sync = self.ctl.make_sync(self.cycle)
        assert P.decode(sync) == P.Sync(self.cycle)
        return self._take(self.ctl.on_sync(self.cycle, self.now))

    def step(self, tau_sun: float = 0.0, tau_ring: float = 0.0, command: bool = True) -> list[P.Message]:
        msgs = self.sync()
        if command:
            msgs += self.send(P.Command(self.cycle, tau_sun, tau_ring))
        return msgs

    def boot(self) -> None:
        self.poll()
        while self.ctl.state is S.BOOT:
            self.step()
            self.poll()

    def enable(self) -> None:
        self.boot()
        self.step()
        self.send(P.StateRequest(self.node, StateRequestKind.ENABLE))
        assert self.ctl.state is S.ENABLED

    def heartbeats(self, msgs: list[P.Message] | None = None) -> list[P.Heartbeat]:
        return [m for m in (self.out if msgs is None else msgs) if isinstance(m, P.Heartbeat)]


def feedback_of(msgs: list[P.Message]) -> P.Feedback:
    fbs = [m for m in msgs if isinstance(m, P.Feedback)]
    assert len(fbs) == 1
    return fbs[0]


# --------------------------------------------------------------------------- boot, heartbeats


def test_boot_heartbeat_then_idle_after_boot_time() -> None:
    b = Bench(boot_time_s=0.05)
    first = b.poll()
    assert b.heartbeats(first) == [P.Heartbeat(1, S.BOOT, Fault(0), P.PROTOCOL_VERSION)]
    while True:
        msgs = b.step()
        if b.ctl.state is not S.BOOT:
            break
        assert b.now < 0.05
    assert b.ctl.state is S.IDLE and b.now == pytest.approx(0.05, abs=PERIOD_S / 2)
    assert b.heartbeats(msgs)[-1].state is S.IDLE  # immediately on the change


def test_a_controller_powered_before_is_idle_at_the_first_call_with_its_heartbeat() -> None:
    b = Bench(boot_time_s=0.05)
    b.ctl.powered_before()
    first = b.poll()
    # no BOOT heartbeat (it went out before anyone listened): IDLE at once, and said so
    assert b.heartbeats(first) == [P.Heartbeat(1, S.IDLE, Fault(0), P.PROTOCOL_VERSION)]
    assert b.ctl.state is S.IDLE and b.now == 0.0
    b.step()
    b.send(P.StateRequest(1, StateRequestKind.ENABLE))
    assert b.ctl.state is S.ENABLED  # requests are taken at once, not refused as in BOOT


def test_a_fault_latched_before_the_first_call_ends_the_boot_in_fault() -> None:
    b = Bench(boot_time_s=0.05)
    b.ctl.powered_before()
    b.ctl.inject_fault(Fault.ENCODER)
    b.poll()
    assert b.ctl.state is S.FAULT and b.heartbeats()[-1].faults & Fault.ENCODER


def test_feedback_on_every_sync_from_boot_without_a_host() -> None:
    b = Bench()
    for _ in range(80):
        fb = feedback_of(b.sync())
        assert fb.cycle == b.cycle and fb.node_id == 1
        b.poll()
    assert b.ctl.state is S.IDLE  # booted with nobody listening
    assert b.ctl.stats.feedbacks == 80


def test_periodic_heartbeat_follows_the_period_parameter() -> None:
    b = Bench(heartbeat_period_s=0.02)
    b.boot()
    b.out.clear()
    for _ in range(200):  # 0.2 s
        b.step()
        b.poll()
    assert 9 <= len(b.heartbeats()) <= 11
    b.send(P.ParamSet(1, Param.HEARTBEAT_PERIOD_MS, 50))
    b.out.clear()
    for _ in range(200):
        b.step()
        b.poll()
    assert 3 <= len(b.heartbeats()) <= 5


# --------------------------------------------------------------------------- state machine


def test_enable_disable_and_torque() -> None:
    b = Bench(role="ring", node_id=2)
    b.boot()
    b.step(0.0, 0.1)
    assert b.ctl.torque_nm == 0.0  # IDLE: a COMMAND does not act
    answer = b.send(P.StateRequest(2, StateRequestKind.ENABLE))
    assert b.heartbeats(answer)[-1].state is S.ENABLED
    b.step(0.3, -0.1)  # the ring controller takes the ring torque only
    assert b.ctl.torque_nm == pytest.approx(-0.1, abs=1e-9)
    assert b.axis.current_a == pytest.approx(-0.1 / 0.0302)
    fb = feedback_of(b.step(0.0, -0.1))
    assert fb.status & FeedbackStatus.ENABLED and not fb.status & FeedbackStatus.COMMAND_MISSED
    assert fb.current_a == pytest.approx(-0.1 / 0.0302, abs=0.002)
    assert fb.velocity_rad_s < 0
    answer = b.send(P.StateRequest(2, StateRequestKind.DISABLE))
    assert b.ctl.state is S.IDLE and b.ctl.torque_nm == 0.0 and b.axis.current_a == 0.0
    assert b.heartbeats(answer)[-1].state is S.IDLE


def test_requests_for_other_nodes_are_ignored_and_broadcast_is_obeyed() -> None:
    b = Bench(node_id=1)
    b.boot()
    b.step()
    assert b.send(P.StateRequest(2, StateRequestKind.ENABLE)) == []
    assert b.ctl.state is S.IDLE
    b.send(P.StateRequest(P.BROADCAST_NODE_ID, StateRequestKind.ENABLE))
    assert b.ctl.state is S.ENABLED


def test_every_request_is_answered_by_a_heartbeat_even_without_change() -> None:
    b = Bench()
    b.boot()
    for kind in (StateRequestKind.DISABLE, StateRequestKind.CLEAR_FAULTS):
        answer = b.send(P.StateRequest(1, kind))
        assert [h.state for h in b.heartbeats(answer)] == [S.IDLE]


def test_requests_in_boot_are_refused() -> None:
    b = Bench()
    b.poll()
    answer = b.send(P.StateRequest(1, StateRequestKind.ENABLE))
    assert b.heartbeats(answer)[-1].state is S.BOOT
    assert b.ctl.stats.requests_refused == 1


def test_fault_zeroes_torque_and_enable_is_refused_until_cleared() -> None:
    b = Bench()
    b.enable()
    b.step(0.1)
    assert b.ctl.torque_nm == pytest.approx(0.1)
    b.ctl.inject_fault(Fault.OVER_TEMPERATURE)
    assert b.ctl.state is S.FAULT and b.ctl.torque_nm == 0.0 and b.axis.current_a == 0.0
    msgs = b.step(0.1)  # the queued heartbeat goes out with the next frames
    assert any(h.state is S.FAULT and h.faults == Fault.OVER_TEMPERATURE for h in b.heartbeats(msgs))
    assert feedback_of(msgs).status & FeedbackStatus.FAULT
    assert b.ctl.torque_nm == 0.0  # COMMAND ignored in FAULT
    b.send(P.StateRequest(1, StateRequestKind.ENABLE))
    assert b.ctl.state is S.FAULT
    b.send(P.StateRequest(1, StateRequestKind.DISABLE))
    assert b.ctl.state is S.FAULT
    answer = b.send(P.StateRequest(1, StateRequestKind.CLEAR_FAULTS))
    assert b.ctl.state is S.IDLE and b.ctl.faults == Fault(0)
    assert b.heartbeats(answer)[-1] == P.Heartbeat(1, S.IDLE, Fault(0), P.PROTOCOL_VERSION)


def test_clear_faults_keeps_a_fault_whose_cause_persists() -> None:
    b = Bench()
    b.enable()
    b.ctl.inject_fault(Fault.UNDER_VOLTAGE | Fault.ENCODER, persistent=True)
    b.ctl.resolve_fault(Fault.ENCODER)
    answer = b.send(P.StateRequest(1, StateRequestKind.CLEAR_FAULTS))
    assert b.ctl.state is S.FAULT and b.ctl.faults == Fault.UNDER_VOLTAGE
    assert b.heartbeats(answer)[-1].faults == Fault.UNDER_VOLTAGE
    b.ctl.resolve_fault(Fault.UNDER_VOLTAGE)
    b.send(P.StateRequest(1, StateRequestKind.CLEAR_FAULTS))
    assert b.ctl.state is S.IDLE


def test_velocity_limit_fault_clears_only_when_slow_again() -> None:
    b = Bench(velocity_limit_rad_s=50.0)
    b.enable()
    steps = 0
    while b.ctl.state is S.ENABLED:
        b.step(0.2)
        steps += 1
        assert steps < 100
    assert b.ctl.faults == Fault.VELOCITY_LIMIT and b.axis.current_a == 0.0
    b.send(P.StateRequest(1, StateRequestKind.CLEAR_FAULTS))
    assert b.ctl.state is S.FAULT  # still coasting above the limit (no friction)
    b.axis.velocity_rad_s = 10.0
    b.send(P.StateRequest(1, StateRequestKind.CLEAR_FAULTS))
    assert b.ctl.state is S.IDLE


def test_over_current_and_encoder_faults_from_the_measurement() -> None:
    b = Bench(current_limit_a=4.0)
    b.boot()
    b.axis.current_a = 5.5  # above 1.25 x 4 A: the drive's own current went wrong
    b.step()
    assert b.ctl.faults == Fault.OVER_CURRENT
    b.axis.current_a = 0.0
    b.send(P.StateRequest(1, StateRequestKind.CLEAR_FAULTS))
    assert b.ctl.state is S.IDLE
    b.axis.position_rad = math.nan
    fb = feedback_of(b.step())
    assert b.ctl.faults == Fault.ENCODER and fb.position_rad == 0.0 and fb.status & FeedbackStatus.FAULT


def test_current_limit_clips_and_flags() -> None:
    b = Bench(current_limit_a=2.0)
    b.enable()
    b.step(0.3)  # 0.3 / 0.0302 = 9.9 A > 2 A
    assert b.axis.current_a == 2.0 and b.ctl.torque_nm == pytest.approx(2.0 * 0.0302)
    fb = feedback_of(b.step(-0.3))
    assert fb.status & FeedbackStatus.CURRENT_LIMITED
    assert b.axis.current_a == -2.0
    fb = feedback_of(b.step(0.01))  # sampled while the -0.3 N·m command was in force
    assert fb.status & FeedbackStatus.CURRENT_LIMITED
    fb = feedback_of(b.sync())  # sampled under the 0.01 N·m command
    assert not fb.status & FeedbackStatus.CURRENT_LIMITED and fb.current_a == pytest.approx(0.01 / 0.0302, abs=0.002)


# --------------------------------------------------------------------------- commands, watchdog


def test_stale_command_is_counted_and_not_applied() -> None:
    b = Bench()
    b.enable()
    b.step(0.05)
    b.sync()
    b.send(P.Command((b.cycle - 1) % P.CYCLE_MODULUS, 0.2, 0.0))
    assert b.ctl.torque_nm == pytest.approx(0.05)
    assert b.ctl.stats.commands_stale == 1
    fb = feedback_of(b.sync())
    assert fb.status & FeedbackStatus.COMMAND_MISSED  # the stale one does not feed the watchdog
    assert b.ctl.silent_cycles == 1


def test_out_of_range_torque_in_a_raw_frame_faults_command_invalid() -> None:
    b = Bench(role="ring", node_id=2)
    b.enable()
    b.sync()
    raw = bytes([b.cycle]) + (0).to_bytes(2, "little") + (30000).to_bytes(2, "little", signed=True)
    msgs = b._take(b.ctl.handle(can.Message(arbitration_id=0x020, data=raw, is_extended_id=False), b.now))
    assert b.ctl.faults == Fault.COMMAND_INVALID and b.ctl.torque_nm == 0.0
    assert b.heartbeats(msgs)[-1].faults == Fault.COMMAND_INVALID
    assert b.ctl.stats.commands_invalid == 1


def test_malformed_and_foreign_frames_are_counted_never_raised() -> None:
    b = Bench()
    b.boot()
    assert b.ctl.handle(can.Message(arbitration_id=0x020, data=bytes(3), is_extended_id=False), b.now) == []
    assert b.ctl.handle(can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False), b.now) == []
    other = P.encode(P.Feedback(2, 0, 0.0, 0.0, 0.0, FeedbackStatus(0)))
    assert b.ctl.handle(other, b.now) == []
    assert (b.ctl.stats.decode_errors, b.ctl.stats.unknown_ids) == (1, 1)


def run_silent(watchdog_cycles: int, envelope: bool = True) -> tuple[int, list[P.Message]]:
    """Enable, then SYNCs without COMMAND; returns the SYNC count at the fault and its frames.

    With the envelope the torque's lease (2 SYNCs) ended before the first silent SYNC's
    count could reach the watchdog; without it (protocol 1) the torque holds until then."""
    b = Bench(watchdog_cycles=watchdog_cycles, envelope=envelope)
    b.enable()
    for _ in range(5):
        b.step(0.05)
    b.sync()  # closes the last commanded cycle: not silent; the first SYNC of the lease
    assert b.ctl.state is S.ENABLED and b.ctl.silent_cycles == 0
    assert b.ctl.torque_nm == pytest.approx(0.05)
    silent = 0
    while True:
        msgs = b.sync()
        silent += 1
        if b.ctl.state is not S.ENABLED:
            assert b.ctl.torque_nm == 0.0 and b.axis.current_a == 0.0
            return silent, msgs
        if envelope:
            assert b.ctl.torque_nm == 0.0  # the second SYNC after the COMMAND ended its lease
        else:
            assert b.ctl.torque_nm == pytest.approx(0.05)  # protocol 1: held until the watchdog
        assert silent < 300


@pytest.mark.parametrize("n", [3, 4, 20, 255])
def test_watchdog_fires_after_exactly_n_silent_cycles(n: int) -> None:
    silent, msgs = run_silent(n)
    assert silent == n
    hb = [m for m in msgs if isinstance(m, P.Heartbeat)]
    assert hb == [P.Heartbeat(1, S.FAULT, Fault.WATCHDOG, P.PROTOCOL_VERSION)]
    assert isinstance(msgs[0], P.Feedback) and msgs[0].status & FeedbackStatus.FAULT


def test_without_the_envelope_the_torque_holds_until_the_watchdog() -> None:
    assert run_silent(20, envelope=False)[0] == 20


def test_watchdog_default_is_twenty_cycles() -> None:
    assert ControllerParams().watchdog_cycles == 20
    assert run_silent(ControllerParams().watchdog_cycles)[0] == 20


@settings(max_examples=30, deadline=None)
@given(st.integers(3, 30), st.lists(st.integers(0, 40), min_size=1, max_size=12))
def test_watchdog_counts_only_consecutive_silent_cycles(n: int, gaps: list[int]) -> None:
    b = Bench(watchdog_cycles=n)
    b.enable()
    b.sync()  # closes the cycle enable() commanded
    for gap in gaps:
        for _ in range(gap):
            b.sync()
        if gap >= n:
            assert b.ctl.state is S.FAULT and b.ctl.faults == Fault.WATCHDOG
            return
        assert b.ctl.state is S.ENABLED
        b.send(P.Command(b.cycle, 0.01, 0.0))  # one valid COMMAND resets the count
        b.sync()
        assert b.ctl.silent_cycles == 0


def test_watchdog_length_is_a_parameter() -> None:
    b = Bench()
    b.boot()
    reply = b.send(P.ParamSet(1, Param.WATCHDOG_CYCLES, 3))
    assert reply == [P.ParamReply(1, Param.WATCHDOG_CYCLES, 3.0, True)]
    b.enable()
    b.sync()  # closes the cycle enable() commanded
    for k in range(3):
        assert b.ctl.state is S.ENABLED, k
        b.sync()
    assert b.ctl.faults == Fault.WATCHDOG
    assert b.ctl.stats.watchdog_trips == 1


def test_sync_lost_faults_when_the_cycle_stops() -> None:
    b = Bench(watchdog_cycles=10)
    b.enable()
    for _ in range(5):
        b.step(0.05)
    b.now += 10 * PERIOD_S * 0.9
    b.poll()
    assert b.ctl.state is S.ENABLED
    b.now += 10 * PERIOD_S * 0.2
    msgs = b.poll()
    assert b.ctl.faults == Fault.SYNC_LOST and b.ctl.torque_nm == 0.0
    assert b.heartbeats(msgs)[-1].faults == Fault.SYNC_LOST
    b.send(P.StateRequest(1, StateRequestKind.CLEAR_FAULTS))
    assert b.ctl.state is S.IDLE


# --------------------------------------------------------------------------- parameters


def test_param_get_and_set_with_validation() -> None:
    b = Bench()
    b.boot()
    defaults = ControllerParams()
    expected = {
        Param.WATCHDOG_CYCLES: defaults.watchdog_cycles,
        Param.CURRENT_LIMIT_A: defaults.current_limit_a,
        Param.TORQUE_CONSTANT_NM_PER_A: defaults.torque_constant_nm_per_a,
        Param.VELOCITY_LIMIT_RAD_S: defaults.velocity_limit_rad_s,
        Param.HEARTBEAT_PERIOD_MS: defaults.heartbeat_period_s * 1000,
    }
    for param, value in expected.items():
        (reply,) = b.send(P.ParamGet(1, param))
        assert isinstance(reply, P.ParamReply) and reply.ok and reply.param is param
        assert reply.value == pytest.approx(value)
    (reply,) = b.send(P.ParamSet(1, Param.TORQUE_CONSTANT_NM_PER_A, 0.05))
    assert reply.ok and b.ctl.params.torque_constant_nm_per_a == pytest.approx(0.05)  # type: ignore[union-attr]
    # a raw frame with an out-of-range value (the host codec would refuse it)
    raw = can.Message(arbitration_id=0x061, data=bytes([1]) + (2).to_bytes(2, "little") + b"\0", is_extended_id=False)
    (reply,) = b._take(b.ctl.handle(raw, b.now))
    assert reply == P.ParamReply(1, Param.WATCHDOG_CYCLES, 20.0, False)
    assert b.ctl.params.watchdog_cycles == 20
    assert b.send(P.ParamGet(2, Param.WATCHDOG_CYCLES)) == []  # not ours


def test_torque_constant_sets_the_current() -> None:
    b = Bench()
    b.send(P.ParamSet(1, Param.TORQUE_CONSTANT_NM_PER_A, 0.05))
    b.enable()
    b.step(0.1)
    assert b.axis.current_a == pytest.approx(2.0)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("watchdog_cycles", 2),
        ("current_limit_a", 20.0),
        ("velocity_limit_rad_s", 0.0),
        ("heartbeat_period_s", 0.001),
        ("boot_time_s", -1.0),
    ],
)
def test_controller_params_are_validated_naming_the_field(field: str, value: float) -> None:
    with pytest.raises(UserError, match=field):
        ControllerParams(**{field: value})


def test_constructor_validates_node_and_role() -> None:
    axis = FreeAxis(1e-5)
    with pytest.raises(UserError, match="node_id"):
        SimController(0, "sun", axis)
    with pytest.raises(UserError, match="role"):
        SimController(1, "carrier", axis)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- hooks


def test_silent_controller_sends_nothing_but_still_acts() -> None:
    b = Bench()
    b.enable()
    b.ctl.set_silent(True)
    assert b.ctl.silent
    assert b.sync() == []
    b.send(P.Command(b.cycle, 0.1, 0.0))
    assert b.ctl.torque_nm == pytest.approx(0.1)
    assert b.ctl.stats.frames_suppressed >= 1
    b.ctl.set_silent(False)
    assert isinstance(b.sync()[0], P.Feedback)


def test_sync_delivered_through_handle_is_the_same_as_on_sync() -> None:
    b = Bench()
    b.boot()
    b.cycle = (b.cycle + 1) % P.CYCLE_MODULUS
    msgs = b._take(b.ctl.handle(b.ctl.make_sync(b.cycle), b.now + PERIOD_S))
    assert feedback_of(msgs).cycle == b.cycle


def test_power_cycle_restores_factory_parameters() -> None:
    b = Bench()
    b.boot()
    b.send(P.ParamSet(1, Param.WATCHDOG_CYCLES, 5))
    b.ctl.power_cycle()
    assert b.ctl.state is S.BOOT
    first = b.poll()
    assert b.heartbeats(first)[0].state is S.BOOT
    assert b.ctl.params.watchdog_cycles == 20


def test_free_axis_friction_sticks_and_viscous_decays() -> None:
    axis = FreeAxis(inertia_kgm2=1e-5, coulomb_nm=0.01, viscous_nms=1e-4)
    axis.command_current(0.2)  # 0.00604 N·m < Coulomb: stays put
    axis.step(0.1, substeps=100)
    assert axis.velocity_rad_s == 0.0 and axis.position_rad == 0.0
    axis.command_current(1.0)  # 0.0302 N·m: accelerates
    axis.step(0.01, substeps=10)
    v = axis.velocity_rad_s
    assert v > 0
    axis.command_current(0.0)
    axis.step(1.0, substeps=1000)
    assert axis.velocity_rad_s == 0.0  # friction stopped it, no chattering
    assert axis.position_rad > 0


# --------------------------------------------------------------------------- the envelope (protocol 2)


def arm(b: Bench, cutoff_after: int, reference: int | None = None) -> P.ArmReply:
    msgs = b.send(P.Arm(b.node, b.cycle if reference is None else reference, cutoff_after))
    replies = [m for m in msgs if isinstance(m, P.ArmReply)]
    assert len(replies) == 1
    return replies[0]


def test_lease_ends_after_two_syncs_without_a_command_and_a_new_command_applies_again() -> None:
    b = Bench()
    b.enable()
    b.step(0.05)  # COMMAND(k)
    assert b.ctl.torque_nm == pytest.approx(0.05)
    b.sync()  # SYNC(k+1), no COMMAND for it: the first SYNC of the lease, still held
    assert b.ctl.torque_nm == pytest.approx(0.05)
    b.sync()  # SYNC(k+2): the lease has ended
    assert b.ctl.torque_nm == 0.0 and b.axis.current_a == 0.0
    assert b.ctl.state is S.ENABLED and b.ctl.stats.lease_expiries == 1  # not a fault by itself
    b.send(P.Command(b.cycle, 0.03, 0.0))  # the stream resumes
    assert b.ctl.torque_nm == pytest.approx(0.03)
    for _ in range(50):  # a command every cycle: the lease never ends
        b.step(0.03)
        assert b.ctl.torque_nm == pytest.approx(0.03)
    assert b.ctl.stats.lease_expiries == 1


@pytest.mark.parametrize("hold", [1, 2, 5])
def test_lease_length_is_the_hold_cycles_parameter(hold: int) -> None:
    b = Bench()
    b.enable()
    reply = next(m for m in b.send(P.ParamSet(1, Param.HOLD_CYCLES, hold)) if isinstance(m, P.ParamReply))
    assert reply.ok and reply.value == hold
    b.step(0.05)
    held = 0
    while True:
        b.sync()
        if b.ctl.torque_nm == 0.0:
            break
        held += 1
    assert held == hold - 1  # zero at the hold-th SYNC after the COMMAND


def test_hold_cycles_must_stay_below_the_watchdog() -> None:
    b = Bench(watchdog_cycles=5)
    b.boot()
    for param, value in ((Param.HOLD_CYCLES, 5), (Param.HOLD_CYCLES, 9)):
        reply = next(m for m in b.send(P.ParamSet(1, param, value)) if isinstance(m, P.ParamReply))
        assert not reply.ok and reply.value == 2
    reply = [m for m in b.send(P.ParamSet(1, Param.HOLD_CYCLES, 4)) if isinstance(m, P.ParamReply)]
    assert reply[0].ok
    reply = [m for m in b.send(P.ParamSet(1, Param.WATCHDOG_CYCLES, 4)) if isinstance(m, P.ParamReply)]
    assert not reply[0].ok and b.ctl.params.watchdog_cycles == 5
    with pytest.raises(UserError, match="hold_cycles"):
        ControllerParams(watchdog_cycles=3, hold_cycles=3)


def test_watchdog_faults_after_the_lease_ended() -> None:
    b = Bench(watchdog_cycles=20)
    b.enable()
    b.step(0.05)
    torques = []
    for _ in range(25):
        b.sync()
        torques.append(b.ctl.torque_nm)
        if b.ctl.state is S.FAULT:
            break
    assert torques[0] == pytest.approx(0.05) and set(torques[1:]) == {0.0}
    assert b.ctl.state is S.FAULT and b.ctl.faults == Fault.WATCHDOG
    assert len(torques) == 21  # the first SYNC closed the commanded cycle, then 20 silent ones


def spin_up(b: Bench, limit_rad_s: float) -> tuple[list[float], list[P.Message]]:
    """Write the trial speed limit, then drive the free shaft up with a constant torque."""
    reply = [
        m for m in b.send(P.ParamSet(1, Param.TRIAL_SPEED_LIMIT_RAD_S, limit_rad_s)) if isinstance(m, P.ParamReply)
    ]
    assert reply[0].ok and reply[0].value == pytest.approx(limit_rad_s)
    speeds: list[float] = []
    msgs: list[P.Message] = []
    for _ in range(400):
        msgs = b.step(0.02)
        speeds.append(feedback_of(msgs).velocity_rad_s)
        if b.ctl.state is not S.ENABLED:
            break
    return speeds, msgs


def test_speed_envelope_zeroes_the_torque_and_latches_a_fault() -> None:
    b = Bench()
    b.enable()
    speeds, msgs = spin_up(b, 50.0)
    assert b.ctl.state is S.FAULT and b.ctl.faults & Fault.SPEED_ENVELOPE
    assert b.ctl.torque_nm == 0.0 and b.axis.current_a == 0.0
    assert speeds[-1] > 50.0 and max(speeds[:-1]) <= 50.0  # at the first sample above the limit
    assert b.heartbeats(msgs)[-1] == P.Heartbeat(1, S.FAULT, Fault.SPEED_ENVELOPE, P.PROTOCOL_VERSION)
    assert b.ctl.stats.speed_envelope_trips == 1
    # latched: the COMMANDs that follow do nothing, and CLEAR_FAULTS waits for the speed to drop
    b.step(0.02)
    assert b.ctl.torque_nm == 0.0
    b.send(P.StateRequest(1, StateRequestKind.CLEAR_FAULTS))
    assert b.ctl.state is S.FAULT  # the free shaft still spins above the limit
    b.send(P.ParamSet(1, Param.TRIAL_SPEED_LIMIT_RAD_S, 1300))
    b.send(P.StateRequest(1, StateRequestKind.CLEAR_FAULTS))
    assert b.ctl.state is S.IDLE


def test_speed_envelope_is_off_until_written_and_without_the_envelope() -> None:
    b = Bench()
    b.enable()
    for _ in range(100):
        b.step(0.02)
    assert b.ctl.state is S.ENABLED  # default 1300 rad/s: far away
    nb = Bench(envelope=False)
    nb.enable()
    speeds, _ = spin_up(nb, 50.0)
    assert nb.ctl.state is S.ENABLED and max(speeds) > 50.0


def test_armed_cut_off_at_the_exact_cycle_whatever_the_commands_say() -> None:
    b = Bench()
    b.enable()
    b.step(0.04)
    ref = b.cycle
    reply = arm(b, 5)
    assert reply == P.ArmReply(1, ref, 5, True, True)
    applied = []
    for _ in range(30):
        b.step(0.04)
        applied.append((protocol_delta(b.cycle, ref), b.ctl.torque_nm))
    assert [d for d, tau in applied if tau != 0.0] == [1, 2, 3, 4]
    assert all(tau == 0.0 for d, tau in applied if d >= 5)
    # the zeroed COMMANDs still feed the watchdog: no fault however long it lasts
    assert b.ctl.state is S.ENABLED and b.ctl.cut_off and b.ctl.stats.cutoffs == 1
    assert b.ctl.stats.commands_cut == 26


def protocol_delta(newer: int, older: int) -> int:
    return (newer - older) % P.CYCLE_MODULUS


def test_armed_cut_off_across_the_counter_wrap() -> None:
    b = Bench()
    b.enable()
    while b.cycle != 200:
        b.step(0.0)
    reply = arm(b, 600)  # cycle 200 + 600 = 800 = three wraps later, counter 32
    assert reply.ok and reply.cutoff_after == 600
    for i in range(1, 600):
        b.step(0.004)  # small: the free shaft must stay below the drive's speed limit
        assert b.ctl.torque_nm == pytest.approx(0.004), i  # counter 32 passes twice before
    b.step(0.004)
    assert b.cycle == (200 + 600) % 256 and b.ctl.torque_nm == 0.0 and b.ctl.cut_off


def test_a_lost_sync_still_counts_toward_the_cut_off() -> None:
    b = Bench()
    b.enable()
    b.step(0.04)
    arm(b, 4)
    b.step(0.04)  # ref + 1
    b.cycle = (b.cycle + 1) % P.CYCLE_MODULUS  # SYNC(ref + 2) lost on the way to this controller
    b.step(0.04)  # ref + 3
    assert b.ctl.torque_nm == pytest.approx(0.04)
    b.step(0.04)  # ref + 4
    assert b.ctl.torque_nm == 0.0


def test_re_arm_replaces_the_arm_and_disarm_lifts_it() -> None:
    b = Bench()
    b.enable()
    b.step(0.04)
    arm(b, 1)
    b.step(0.04)
    assert b.ctl.cut_off and b.ctl.torque_nm == 0.0
    reply = arm(b, 3)  # a later cut-off: torque goes through again until then
    assert reply.ok and reply.armed and not b.ctl.cut_off
    b.step(0.04)
    assert b.ctl.torque_nm == pytest.approx(0.04)
    b.step(0.04)
    b.step(0.04)
    assert b.ctl.torque_nm == 0.0 and b.ctl.cut_off
    reply = arm(b, 0)
    assert reply == P.ArmReply(1, 0, 0, True, False)
    b.step(0.04)
    assert b.ctl.torque_nm == pytest.approx(0.04)


def test_an_arm_already_due_cuts_at_once() -> None:
    b = Bench()
    b.enable()
    for _ in range(10):
        b.step(0.04)
    reply = arm(b, 3, reference=(b.cycle - 5) % P.CYCLE_MODULUS)
    assert reply.ok and b.ctl.cut_off and b.ctl.torque_nm == 0.0


def test_disable_clears_the_arm() -> None:
    b = Bench()
    b.enable()
    b.step(0.04)
    arm(b, 2)
    b.send(P.StateRequest(1, StateRequestKind.DISABLE))
    assert b.ctl.armed_at_cycle is None
    b.step(0.0)
    b.send(P.StateRequest(1, StateRequestKind.ENABLE))
    for _ in range(10):  # well past the old cut-off: not armed any more
        b.step(0.04)
        assert b.ctl.torque_nm == pytest.approx(0.04)


def test_a_fault_clears_the_arm() -> None:
    b = Bench()
    b.enable()
    b.step(0.04)
    arm(b, 50)
    b.ctl.inject_fault(Fault.OVER_TEMPERATURE)
    assert b.ctl.armed_at_cycle is None


def test_arm_refused_outside_enabled_and_for_a_reference_it_cannot_place() -> None:
    b = Bench()
    b.boot()
    b.step()
    assert arm(b, 10) == P.ArmReply(1, b.cycle, 10, False, False)  # IDLE
    b.send(P.StateRequest(1, StateRequestKind.ENABLE))
    future = (b.cycle + 1) % P.CYCLE_MODULUS
    assert not arm(b, 10, reference=future).ok  # a SYNC it has not seen
    too_old = (b.cycle - 128) % P.CYCLE_MODULUS
    assert not arm(b, 10, reference=too_old).ok
    assert arm(b, 10, reference=(b.cycle - 127) % P.CYCLE_MODULUS).ok
    assert b.ctl.stats.arms_refused == 3


def test_speed_envelope_is_not_checked_after_the_cut_off() -> None:
    b = Bench()
    b.enable()
    b.send(P.ParamSet(1, Param.TRIAL_SPEED_LIMIT_RAD_S, 50.0))
    speed = 0.0
    while speed < 45.0:
        speed = feedback_of(b.step(0.02)).velocity_rad_s
    arm(b, 1)
    b.step(0.02)
    assert b.ctl.cut_off
    b.axis.velocity_rad_s = 80.0  # the passive impact spins the shaft past the envelope
    for _ in range(5):
        b.step(0.02)
    assert b.ctl.state is S.ENABLED and not b.ctl.faults


def test_without_the_envelope_arm_is_answered_but_not_enforced() -> None:
    b = Bench(envelope=False)
    b.enable()
    b.step(0.04)
    assert arm(b, 2).ok
    for _ in range(10):
        b.step(0.04)
    assert b.ctl.torque_nm == pytest.approx(0.04)


def test_lease_ends_in_time_when_the_syncs_stop() -> None:
    b = Bench()
    b.enable()
    for _ in range(3):
        b.step(0.05)  # SYNC period measured: 1 ms
    b.now += 1.5 * PERIOD_S
    b.poll()
    assert b.ctl.torque_nm == pytest.approx(0.05)  # one late SYNC is not yet a lost timer
    b.now += 1.0 * PERIOD_S  # 2.5 periods without a SYNC: past the 2-cycle lease
    b.poll()
    assert b.ctl.torque_nm == 0.0 and b.ctl.state is S.ENABLED and b.ctl.stats.lease_expiries == 1
    b.now += 20 * PERIOD_S
    b.poll()
    assert b.ctl.state is S.FAULT and b.ctl.faults == Fault.SYNC_LOST


@pytest.mark.parametrize(
    ("clock", "cold_start", "first_state"),
    [("lockstep", False, S.IDLE), ("lockstep", True, S.BOOT), ("realtime", False, S.BOOT)],
)
def test_a_lockstep_bench_meets_the_host_booted_and_a_real_time_one_boots(
    clock: str, cold_start: bool, first_state: S
) -> None:
    from dmadrive.config import Config
    from dmadrive.model import Mode
    from sim_backend.bench import SimBench

    cfg = Config()
    cfg.sim.clock = clock  # type: ignore[assignment]
    cfg.sim.cold_start = cold_start
    bench = SimBench(cfg, Mode.SDA_SUN)
    for ctl in (bench.sun, bench.ring):
        beats = [m for m in map(P.decode, ctl.poll(0.0)) if isinstance(m, P.Heartbeat)]
        assert [b.state for b in beats] == [first_state]
