"""The Actuator: start-up, the cycle, its events and deadlines, limits, and safe exit.

Parametrised over the bus kinds of test_canbus_benches (lockstep, python-can virtual with
the real-time runner, vcan0 where it exists). Timing-dependent facts are checked on the
lockstep bus, whose time is virtual and deterministic; nothing here asserts wall time.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import signal

import can
import pytest

from dmadrive import protocol
from dmadrive.actuator import (
    Actuator,
    ActuatorError,
    ActuatorLimits,
    BusErrorEvent,
    BusOff,
    ControllerFaulted,
    CycleResult,
    DeadlineMissed,
    HeartbeatLost,
    LateCommand,
    LateFeedback,
    LimitClipped,
    MissingFeedback,
    MotorLimits,
    NoSync,
    VelocityLimitExceeded,
)
from dmadrive.canbus import CanLink
from dmadrive.config import Config
from dmadrive.protocol import ControllerState, FunctionCode, StateRequestKind
from sim_backend.bench import make_sim_controllers
from sim_backend.core import BenchCore
from sim_backend.faults import WireFaults
from sim_backend.lockstep import LockstepBus

from .test_canbus_benches import Bench, bus_kind, open_bench

ENABLED = ControllerState.ENABLED


def default_config() -> Config:
    """The default bench at the default safety settings (watchdog 20 ms), in real time too."""
    return Config()


async def assert_made_safe(bench: Bench) -> None:
    """Zero torque and DISABLE went out last, and the controllers are off."""
    await bench.eventually(
        lambda: bench.sun.state is not ENABLED and bench.ring.state is not ENABLED, "both controllers disabled"
    )
    assert bench.sun.torque_nm == 0.0 and bench.ring.torque_nm == 0.0
    sent = bench.sent_messages()
    last_command = max(i for i, m in enumerate(sent) if isinstance(m, protocol.Command))
    final = sent[last_command]
    assert final.tau_sun_nm == 0.0 and final.tau_ring_nm == 0.0  # type: ignore[union-attr]
    disables = {
        m.node_id
        for m in sent[last_command:]
        if isinstance(m, protocol.StateRequest) and m.request is StateRequestKind.DISABLE
    }
    assert disables == {bench.sun.node_id, bench.ring.node_id}


# --------------------------------------------------------------------------- start-up


@bus_kind
async def test_start_writes_parameters_and_enables_both(kind: str) -> None:
    cfg = default_config()
    cfg.actuator.sun.current_limit_a = 6.5
    cfg.actuator.ring.velocity_limit_rad_s = 900.0
    async with open_bench(kind, cfg) as bench:
        async with bench.actuator() as act:
            assert bench.sun.state is ENABLED and bench.ring.state is ENABLED
            # the default 20 ms, in cycles of this bench's period (1 ms lockstep, 2 ms real time)
            assert bench.sun.params.watchdog_cycles == act.watchdog_cycles == round(0.020 / bench.period_s)
            assert bench.sun.params.current_limit_a == pytest.approx(6.5)
            assert bench.ring.params.velocity_limit_rad_s == pytest.approx(900.0)
            assert act.last.sun is not None and act.last.ring is not None
            res = await act.cycle(0.0, 0.0)
            assert protocol.cycle_delta(res.cycle, act.last.cycle) == 0
        await assert_made_safe(bench)


async def test_start_up_streams_a_command_for_every_cycle() -> None:
    async with open_bench("lockstep") as bench:
        async with bench.actuator():
            pass
        first = next(i for i, r in enumerate(bench.core.timing_log) if r.received_s is not None)
        log = list(bench.core.timing_log)[first:]
        assert len(log) > 10  # boot, parameters and enable took a number of cycles
        assert all(r.on_time for r in log[:-1]), "a cycle of start-up went without its COMMAND"
        assert bench.sun.stats.commands_stale == 0


@pytest.mark.parametrize("seed", [1, 2, 3])
async def test_start_rides_through_lost_frames(seed: int) -> None:
    # 5 % of all frames lost, both ways: requests and replies are sent again
    async with open_bench("lockstep", faults=WireFaults(seed=seed, drop_rate=0.05)) as bench:
        async with bench.actuator():
            assert bench.sun.state is ENABLED and bench.ring.state is ENABLED
        assert bench.core.faults.dropped > 0


async def test_start_fails_clearly_when_a_controller_is_silent() -> None:
    async with open_bench("lockstep") as bench:
        bench.ring.set_silent(True)
        act = bench.actuator(startup_timeout_s=0.2)
        with pytest.raises(ActuatorError, match=r"node 2 \(ring\)"):
            async with act:
                pytest.fail("the body must not run")
        assert bench.sun.state is not ENABLED and bench.ring.state is not ENABLED
        assert bench.link.clock.now() < 0.3  # gave up at its timeout (virtual time)


async def test_start_fails_clearly_without_sync() -> None:
    async with open_bench("lockstep") as bench:
        bench.core.faults.drop_ids.add(protocol.frame_id(FunctionCode.SYNC))
        with pytest.raises(ActuatorError, match=r"no SYNC from the sun controller \(node 1 \(sun\)\)"):
            async with bench.actuator(startup_timeout_s=0.2):
                pass


async def test_start_refuses_a_bus_faster_than_its_period() -> None:
    async with open_bench("lockstep", period_s=0.001) as bench:
        with pytest.raises(ActuatorError, match=r"SYNC period on the bus is 1 ms .* set up for 2 ms"):
            async with Actuator.from_config(bench.link, bench.cfg, period_s=0.002):
                pass
        assert bench.sun.state is not ENABLED and bench.ring.state is not ENABLED


async def test_start_reports_a_bus_slower_than_its_period(caplog: pytest.LogCaptureFixture) -> None:
    async with open_bench("lockstep", period_s=0.002) as bench:
        async with Actuator.from_config(bench.link, bench.cfg, period_s=0.001) as act:
            assert act.measured_period_s == pytest.approx(0.002)
    assert "SYNCs came every 2 ms during start-up, the actuator was set up for 1 ms" in caplog.text


async def test_cycle_outside_the_context_is_refused() -> None:
    async with open_bench("lockstep") as bench:
        act = bench.actuator()
        with pytest.raises(ActuatorError, match="async with"):
            await act.cycle(0.0, 0.0)
        async with act:
            pass
        with pytest.raises(ActuatorError):
            await act.cycle(0.0, 0.0)


def test_limits_beyond_the_wire_are_refused_naming_the_field() -> None:
    cfg = Config()
    cfg.actuator.sun.torque_limit_nm = 0.7  # COMMAND.TauSun carries ±0.5 N·m
    cfg.actuator.sun.torque_constant_nm_per_a = 0.06  # 16 A · 0.06 N·m/A would allow 0.96 N·m
    cfg.actuator.sun.current_limit_a = 16.0
    bus = LockstepBus(BenchCore(list(make_sim_controllers(Config())[:2]), 0.001))
    link = CanLink(bus, own_bus=True)
    with pytest.raises(ValueError, match=r"actuator\.sun\.torque_limit_nm: 0\.7 N·m exceeds COMMAND\.TauSun"):
        Actuator.from_config(link, cfg)
    link.close()


# --------------------------------------------------------------------------- the cycle


async def test_one_command_per_cycle_carries_both_torques() -> None:
    async with open_bench("lockstep") as bench:
        async with bench.actuator() as act:
            before = len(bench.sent)
            prev = act.last
            res = await act.cycle(0.05, -0.03)
            sent = bench.sent_messages()[before:]
            wire = protocol.decode(protocol.encode(protocol.Command(prev.cycle, 0.05, -0.03)))
            assert sent == [wire]
            assert bench.sun.torque_nm == pytest.approx(0.05, abs=1e-4)
            assert bench.ring.torque_nm == pytest.approx(-0.03, abs=1e-4)
            assert res.cycle == (prev.cycle + 1) % protocol.CYCLE_MODULUS
            assert res.command == act.last.command and res.command.cycle == prev.cycle  # type: ignore[union-attr]
            assert res.ok and res.sun.cycle == res.ring.cycle == res.cycle  # type: ignore[union-attr]
            t = res.timing
            assert t.command_s <= t.sync_s <= t.feedback_s <= t.returned_s <= t.deadline_s


async def test_cycles_run_across_the_counter_wrap_and_positions_unwrap() -> None:
    async with open_bench("lockstep") as bench:
        async with bench.actuator() as act:
            cycles, positions, truth = [], [], []
            for i in range(1300):
                tau = 0.15 if i < 130 else 0.0  # spin the sun up to ~900 rad/s, then let it coast
                res = await act.cycle(tau, 0.0)
                assert res.ok, res.events
                cycles.append(res.cycle)
                positions.append(res.sun.position_rad)  # type: ignore[union-attr]
                truth.append(bench.sun.axis.position_rad)
    assert all((b - a) % protocol.CYCLE_MODULUS == 1 for a, b in itertools.pairwise(cycles))
    assert positions[-1] > protocol.POSITION_PERIOD_RAD / 2  # the wire's value wrapped
    assert all(b >= a - 1e-3 for a, b in itertools.pairwise(positions))
    # the sample of cycle k is the shaft at SYNC k; truth is read one plant step later
    assert positions[-1] == pytest.approx(truth[-1], abs=0.5)


@bus_kind
async def test_a_silent_controller_gives_missing_feedback_by_the_deadline(kind: str) -> None:
    async with open_bench(kind, default_config()) as bench:
        async with bench.actuator() as act:
            bench.ring.set_silent(True)
            missing: list[CycleResult] = []
            for _ in range(50):
                res = await asyncio.wait_for(act.cycle(0.0, 0.0), 5.0)  # a hang guard only
                if res.events_of(MissingFeedback):
                    missing.append(res)
                    if len(missing) == 3:
                        break
            assert len(missing) == 3
            for res in missing:
                assert res.ring is None and not res.ok
                ev = [e for e in res.events if isinstance(e, MissingFeedback)]
                assert ev == [MissingFeedback(bench.ring.node_id, "ring", res.cycle)]
                if not bench.realtime:
                    assert res.sun is not None
                    assert res.timing.returned_s <= res.timing.deadline_s + 1e-9
                    assert res.timing.deadline_s == pytest.approx(res.timing.sync_s + 0.6 * bench.period_s)
        await assert_made_safe(bench)


async def test_no_sync_returns_by_its_deadline() -> None:
    async with open_bench("lockstep") as bench:
        async with bench.actuator() as act:
            prev = act.last
            due = prev.timing.sync_s + bench.period_s
            # the sun's timer stops: no SYNC, and no FEEDBACK either
            bench.core.faults.drop_ids.update(
                {
                    protocol.frame_id(FunctionCode.SYNC),
                    protocol.frame_id(FunctionCode.FEEDBACK, 1),
                    protocol.frame_id(FunctionCode.FEEDBACK, 2),
                }
            )
            res = await act.cycle(0.0, 0.0)
            assert NoSync((prev.cycle + 1) % protocol.CYCLE_MODULUS) in res.events
            assert res.timing.returned_s <= due + act.sync_timeout_s + 1e-9
            assert act.sync_timeout_s == bench.period_s
            assert res.sun is None and res.ring is None
            assert res.cycle == prev.cycle  # no new cycle began: the next COMMAND answers the same SYNC


async def test_late_feedback_is_missing_then_late() -> None:
    faults = WireFaults()
    async with open_bench("lockstep", faults=faults) as bench:
        async with bench.actuator() as act:
            fb_ring = protocol.frame_id(FunctionCode.FEEDBACK, bench.ring.node_id)
            faults.delay_s[fb_ring] = 0.8 * bench.period_s
            res1 = await act.cycle(0.0, 0.0)
            res2 = await act.cycle(0.0, 0.0)
            faults.delay_s.clear()
    assert MissingFeedback(2, "ring", res1.cycle) in res1.events
    assert LateFeedback(2, "ring", res1.cycle) in res2.events


async def test_a_late_host_gets_deadline_missed_and_late_command() -> None:
    async with open_bench("lockstep") as bench:
        async with bench.actuator() as act:
            never: asyncio.Future[None] = asyncio.get_running_loop().create_future()
            # the host is busy for 1.5 periods: SYNC k+1 arrives before its COMMAND for k
            await bench.link.wait(never, 1.5 * bench.period_s)
            prev = act.last
            late = await act.cycle(0.0, 0.0)
            assert any(isinstance(e, LateCommand) and e.cycle == prev.cycle for e in late.events)
            # and busy for 3.5 periods: cycles are skipped, the newest one is answered
            await bench.link.wait(never, 3.5 * bench.period_s)
            prev = act.last
            skipped = await act.cycle(0.0, 0.0)
            misses = skipped.events_of(DeadlineMissed)
            assert len(misses) == 1 and misses[0].expected_cycle == (prev.cycle + 1) % 256
            assert misses[0].skipped >= 2 and misses[0].cycle == skipped.cycle
            assert skipped.ok is False and skipped.sun is not None and skipped.ring is not None
            nxt = await act.cycle(0.0, 0.0)
            assert nxt.ok, nxt.events  # back in step


async def test_heartbeat_loss_is_an_event() -> None:
    async with open_bench("lockstep") as bench:
        async with bench.actuator() as act:
            fb_ring = protocol.frame_id(FunctionCode.HEARTBEAT, bench.ring.node_id)
            bench.core.faults.drop_ids.add(fb_ring)
            lost = []
            for _ in range(800):
                res = await act.cycle(0.0, 0.0)
                lost += res.events_of(HeartbeatLost)
            assert [(e.node_id, e.role) for e in lost] == [(2, "ring")]  # once per silence
            assert lost[0].silent_s > bench.cfg.controller.heartbeat_timeout_s


async def test_controller_fault_is_an_event() -> None:
    async with open_bench("lockstep") as bench:
        async with bench.actuator() as act:
            bench.ring.inject_fault(protocol.Fault.OVER_TEMPERATURE)
            events = []
            for _ in range(3):
                events += (await act.cycle(0.0, 0.0)).events
            faulted = [e for e in events if isinstance(e, ControllerFaulted)]
            assert faulted and faulted[0].node_id == 2
            assert any(e.faults & protocol.Fault.OVER_TEMPERATURE for e in faulted)


async def test_error_frames_and_bus_off_surface_as_events() -> None:
    faults = WireFaults()
    async with open_bench("lockstep", faults=faults) as bench:
        async with bench.actuator() as act:
            faults.error_frame_every = 4
            events = []
            for _ in range(5):
                events += (await act.cycle(0.0, 0.0)).events
            assert any(isinstance(e, BusErrorEvent) and "protocol violation" in e.description for e in events)
            faults.error_frame_every = 0
            faults.set_bus_off(True)
            res = [await act.cycle(0.0, 0.0) for _ in range(3)]
            faults.set_bus_off(False)
        offs = [e for r in res for e in r.events if isinstance(e, BusOff)]
        assert offs, [r.events for r in res]
        assert any(r.events_of(NoSync) for r in res)  # nothing passes while bus-off


# --------------------------------------------------------------------------- limits


async def test_torque_is_clipped_and_reported() -> None:
    async with open_bench("lockstep") as bench:
        async with bench.actuator() as act:
            limit = min(bench.cfg.actuator.sun.torque_limit_nm, 8.0 * 0.0302)
            ring_limit = bench.cfg.actuator.ring.torque_limit_nm
            res = await act.cycle(1.0, -5.0)
            assert LimitClipped("tau_sun_nm", 1.0, limit) in res.events
            assert LimitClipped("tau_ring_nm", -5.0, -ring_limit) in res.events
            assert res.command.tau_sun_nm == limit  # type: ignore[union-attr]
            assert bench.sun.torque_nm == pytest.approx(limit, abs=1e-4)
            assert bench.ring.torque_nm == pytest.approx(-ring_limit, abs=1e-4)
            # Not a finite number: zero torque, never the limit (issue 10, section 0.1).
            res = await act.cycle(math.inf, -math.inf)
            assert LimitClipped("tau_sun_nm", math.inf, 0.0) in res.events
            assert LimitClipped("tau_ring_nm", -math.inf, 0.0) in res.events
            assert res.command.tau_sun_nm == 0.0 and res.command.tau_ring_nm == 0.0  # type: ignore[union-attr]
            res = await act.cycle(math.nan, 0.01)
            clipped = res.events_of(LimitClipped)
            assert len(clipped) == 1 and clipped[0].signal == "tau_sun_nm" and math.isnan(clipped[0].requested)
            assert res.command.tau_sun_nm == 0.0 and res.command.tau_ring_nm == 0.01  # type: ignore[union-attr]


async def test_overspeed_zeroes_both_torques() -> None:
    async with open_bench("lockstep") as bench:
        limits = ActuatorLimits(MotorLimits(0.2, 8.0, 50.0, 0.0302), MotorLimits(0.2, 8.0, 1200.0, 0.0302))
        from dmadrive.motor import MotorController

        sun = MotorController(bench.link, 1, "sun")
        ring = MotorController(bench.link, 2, "ring")
        act = Actuator(bench.link, sun, ring, limits, bench.period_s)
        async with act:
            bench.sun.axis.velocity_rad_s = 60.0  # pushed from outside, past 50 rad/s
            await act.cycle(0.0, 0.0)  # the sample shows it
            res = await act.cycle(0.1, 0.1)
            over = res.events_of(VelocityLimitExceeded)
            assert over and over[0].node_id == 1 and over[0].limit_rad_s == 50.0
            assert res.command.tau_sun_nm == 0.0 and res.command.tau_ring_nm == 0.0  # type: ignore[union-attr]
            assert LimitClipped("tau_ring_nm", 0.1, 0.0) in res.events


# --------------------------------------------------------------------------- robustness


class MalformedLockstep(LockstepBus):
    """A lockstep bus that slips a malformed FEEDBACK and a foreign frame into the stream."""

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self.calls = getattr(self, "calls", 0) + 1
        if self.calls % 7 == 0:
            return can.Message(arbitration_id=0x032, data=b"\x01\x02\x03", is_extended_id=False)
        if self.calls % 11 == 0:
            return can.Message(arbitration_id=0x7FF, data=b"\x00", is_extended_id=False)
        return super().recv(timeout)


async def test_malformed_frames_are_counted_never_raised() -> None:
    cfg = Config()
    sun, ring, plant = make_sim_controllers(cfg)
    bus = MalformedLockstep(BenchCore([sun, ring], 0.001, plant))
    link = CanLink(bus, own_bus=True)
    async with Actuator.from_config(link, cfg, period_s=0.001) as act:
        results = [await act.cycle(0.0, 0.0) for _ in range(100)]
    link.close()
    assert link.stats.decode_errors > 0
    assert act.stats.foreign_frames > 0
    assert sum(r.sun is not None and r.ring is not None for r in results) >= 95


async def test_subscribers_see_every_result_and_cannot_break_the_cycle() -> None:
    async with open_bench("lockstep") as bench:
        act = bench.actuator()
        seen: list[CycleResult] = []
        act.subscribe(seen.append)

        def broken(res: CycleResult) -> None:
            raise RuntimeError("subscriber bug")

        act.subscribe(broken)
        async with act:
            start = len(seen)
            results = [await act.cycle(0.0, 0.0) for _ in range(5)]
        assert seen[start:] == results
        assert act.stats.subscriber_errors == len(seen)


# --------------------------------------------------------------------------- exit paths


@bus_kind
async def test_exit_on_return_zeroes_and_disables(kind: str) -> None:
    async with open_bench(kind, default_config()) as bench:
        async with bench.actuator() as act:
            for _ in range(3):
                await act.cycle(0.05, 0.05)
        await assert_made_safe(bench)


@bus_kind
async def test_exit_on_exception_zeroes_and_disables(kind: str) -> None:
    async with open_bench(kind, default_config()) as bench:
        with pytest.raises(RuntimeError, match="experiment bug"):
            async with bench.actuator() as act:
                await act.cycle(0.05, 0.05)
                raise RuntimeError("experiment bug")
        await assert_made_safe(bench)


@bus_kind
async def test_cancellation_mid_cycle_zeroes_and_disables(kind: str) -> None:
    async with open_bench(kind, default_config()) as bench:
        act = bench.actuator()
        cycles = 0

        async def experiment() -> None:
            nonlocal cycles
            async with act:
                while True:
                    await act.cycle(0.05, -0.05)
                    cycles += 1

        task = asyncio.create_task(experiment())

        def cancel_in_the_middle(res: CycleResult) -> None:
            # Called inside the 6th cycle(), which still returns; the cancellation lands at
            # the next await that suspends, in the middle of a later cycle() (the 7th, or
            # later if frames were already queued), after its COMMAND went out.
            if cycles == 5:
                task.cancel()

        act.subscribe(cancel_in_the_middle)
        with pytest.raises(asyncio.CancelledError):
            await asyncio.wait_for(task, 10.0)
        assert cycles >= 6
        assert cycles == 6 or bench.realtime
        await assert_made_safe(bench)


def run_until_keyboard_interrupt(raise_it) -> Bench:  # type: ignore[no-untyped-def]
    """Run a lockstep experiment in its own event loop until ``raise_it()`` interrupts it."""
    box: list[Bench] = []

    async def main() -> None:
        async with open_bench("lockstep") as bench:
            box.append(bench)
            async with bench.actuator() as act:
                await act.cycle(0.05, 0.05)
                raise_it()
                await act.cycle(0.05, 0.05)
                pytest.fail("not interrupted")

    with pytest.raises(KeyboardInterrupt):
        asyncio.run(main())
    return box[0]


def test_keyboard_interrupt_zeroes_and_disables() -> None:
    def interrupt() -> None:
        raise KeyboardInterrupt

    bench = run_until_keyboard_interrupt(interrupt)
    asyncio.run(assert_made_safe(bench))


def test_ctrl_c_signal_zeroes_and_disables() -> None:
    # SIGINT as the terminal sends it: asyncio.run cancels the main task, then re-raises
    # KeyboardInterrupt (or, without asyncio's handler, Python raises it at once).
    bench = run_until_keyboard_interrupt(lambda: signal.raise_signal(signal.SIGINT))
    asyncio.run(assert_made_safe(bench))


# --------------------------------------------------------------------------- DISABLE confirmed


async def test_disable_is_confirmed_on_an_error_exit_too() -> None:
    async with open_bench("lockstep") as bench:
        act = bench.actuator()
        with pytest.raises(RuntimeError, match="experiment bug"):
            async with act:
                await act.cycle(0.05, 0.05)
                raise RuntimeError("experiment bug")
        # the host saw both heartbeats say "not enabled" before __aexit__ returned
        assert act.sun.state is not ENABLED and act.ring.state is not ENABLED
        assert act.stop_unconfirmed == []


async def test_an_unconfirmed_disable_is_retried_then_reported_plainly(caplog: pytest.LogCaptureFixture) -> None:
    cfg = Config()
    cfg.controller.watchdog_cycles = 255  # longer than the confirmation: it must not end it
    async with open_bench("lockstep", cfg) as bench:
        act = bench.actuator()
        ring_requests = protocol.frame_id(FunctionCode.STATE_REQUEST, bench.ring.node_id)
        with pytest.raises(asyncio.CancelledError):
            async with act:
                await act.cycle(0.05, 0.05)
                # the ring stops hearing state requests: its DISABLE can never be confirmed
                bench.core.faults.drop_ids.add(ring_requests)
                sent_before_stop = len(bench.sent_messages())  # start-up's DISABLE is not a retry
                raise asyncio.CancelledError
        disables = [
            m
            for m in bench.sent_messages()[sent_before_stop:]
            if isinstance(m, protocol.StateRequest)
            and m.request is StateRequestKind.DISABLE
            and m.node_id == bench.ring.node_id
        ]
    from dmadrive.actuator import STOP_ATTEMPTS

    # make_safe's, then one more per attempt after the first
    assert len(disables) == 1 + (STOP_ATTEMPTS - 1), len(disables)
    assert len(act.stop_unconfirmed) == 1 and "node 2 (ring): DISABLE not confirmed" in act.stop_unconfirmed[0]
    assert "watchdog zeroes the torque" in act.stop_unconfirmed[0]
    assert "DISABLE not confirmed" in caplog.text
