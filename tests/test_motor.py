"""MotorController: state from heartbeats, state requests, parameters with timeouts and
clear errors, heartbeat loss. Over every bus kind where the behaviour is not about time."""

from __future__ import annotations

import asyncio

import pytest

from dmadrive import protocol
from dmadrive.motor import ArmRejected, ControllerFaulted, MotorController, MotorError, ParamTimeout, StateChanged
from dmadrive.protocol import ControllerState, Param
from sim_backend.controller import ControllerParams

from .test_canbus_benches import bus_kind, open_bench

IDLE, ENABLED, FAULT = ControllerState.IDLE, ControllerState.ENABLED, ControllerState.FAULT


@bus_kind
async def test_heartbeats_give_state_and_protocol_version(kind: str) -> None:
    async with open_bench(kind) as bench:
        sun = MotorController(bench.link, 1, "sun")
        assert sun.state is None and not sun.online
        assert await sun.wait_state(IDLE, timeout_s=2.0) is IDLE  # boots into IDLE
        assert sun.protocol_version == protocol.PROTOCOL_VERSION
        assert sun.heartbeats >= 1 and sun.online
        changes = [e for e in sun.take_events() if isinstance(e, StateChanged)]
        assert changes[-1].state is IDLE


@bus_kind
async def test_state_requests_enable_and_disable(kind: str) -> None:
    async with open_bench(kind) as bench:
        ring = MotorController(bench.link, 2, "ring")
        await ring.wait_state(IDLE, timeout_s=2.0)
        assert ring.enable()
        assert await ring.wait_state(ENABLED, timeout_s=2.0) is ENABLED
        assert ring.disable()
        assert await ring.wait_state(IDLE, timeout_s=2.0) is IDLE
        await bench.eventually(lambda: bench.ring.state is IDLE, "the simulated ring is IDLE")


@bus_kind
async def test_parameters_round_trip(kind: str) -> None:
    async with open_bench(kind) as bench:
        sun = MotorController(bench.link, 1, "sun", param_timeout_s=1.0)
        await sun.wait_state(IDLE, timeout_s=2.0)
        assert await sun.set_param(Param.WATCHDOG_CYCLES, 7) == 7
        assert await sun.get_param(Param.WATCHDOG_CYCLES) == 7
        held = await sun.set_param(Param.CURRENT_LIMIT_A, 5.0004)
        assert held == pytest.approx(5.0, abs=1e-9)  # quantised by the DBC's 1 mA scaling
        await bench.eventually(lambda: bench.sun.params.watchdog_cycles == 7, "the firmware holds 7")
        assert bench.ring.params.watchdog_cycles == ControllerParams().watchdog_cycles  # the ring's is untouched


async def test_param_timeout_names_node_parameter_and_request() -> None:
    async with open_bench("lockstep") as bench:
        ring = MotorController(bench.link, 2, "ring", param_timeout_s=0.02)
        await ring.wait_state(IDLE, timeout_s=1.0)
        bench.ring.set_silent(True)
        t0 = bench.link.clock.now()
        with pytest.raises(
            ParamTimeout, match=r"node 2 \(ring\): no PARAM_REPLY to PARAM_GET WATCHDOG_CYCLES within 20 ms$"
        ):
            await ring.get_param(Param.WATCHDOG_CYCLES, retries=0)
        assert bench.link.clock.now() - t0 == pytest.approx(0.02, abs=1e-9)  # virtual time
        t0 = bench.link.clock.now()
        with pytest.raises(ParamTimeout, match=r"PARAM_SET VELOCITY_LIMIT_RAD_S within 5 ms \(3 attempts\)"):
            await ring.set_param(Param.VELOCITY_LIMIT_RAD_S, 100.0, timeout_s=0.005)
        assert bench.link.clock.now() - t0 == pytest.approx(0.015, abs=1e-9)
        assert isinstance(ParamTimeout("x"), TimeoutError)


async def test_a_lost_request_is_sent_again() -> None:
    async with open_bench("lockstep") as bench:
        sun = MotorController(bench.link, 1, "sun", param_timeout_s=0.01)
        await sun.wait_state(IDLE, timeout_s=1.0)
        bench.core.faults.drop_next[protocol.frame_id(protocol.FunctionCode.PARAM_SET, 1)] = 2
        assert await sun.set_param(Param.WATCHDOG_CYCLES, 12) == 12
        assert bench.sun.stats.param_sets == 1  # two were lost on the wire
        assert bench.core.faults.dropped == 2


async def test_out_of_range_parameter_is_refused_before_sending() -> None:
    async with open_bench("lockstep") as bench:
        sun = MotorController(bench.link, 1, "sun")
        before = len(bench.sent)
        with pytest.raises(protocol.OutOfRange, match=r"PARAM_SET\.WatchdogCycles: must be in \[3, 255\]"):
            await sun.set_param(Param.WATCHDOG_CYCLES, 2)
        with pytest.raises(protocol.OutOfRange, match=r"PARAM_SET\.CurrentLimit"):
            await sun.set_param(Param.CURRENT_LIMIT_A, float("nan"))
        assert len(bench.sent) == before


async def test_concurrent_requests_to_one_controller_are_serialised() -> None:
    async with open_bench("lockstep") as bench:
        sun = MotorController(bench.link, 1, "sun")
        await sun.wait_state(IDLE, timeout_s=1.0)
        a, b = await asyncio.gather(sun.set_param(Param.WATCHDOG_CYCLES, 9), sun.set_param(Param.WATCHDOG_CYCLES, 11))
        assert (a, b) == (9, 11)
        assert await sun.get_param(Param.WATCHDOG_CYCLES) == 11


async def test_heartbeat_timeout_is_reported_once_per_silence() -> None:
    async with open_bench("lockstep") as bench:
        ring = MotorController(bench.link, 2, "ring", heartbeat_timeout_s=0.25)
        await ring.wait_state(IDLE, timeout_s=1.0)
        bench.ring.set_silent(True)
        never: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        await bench.link.wait(never, 0.2)
        assert ring.check_heartbeat() is None and ring.online
        await bench.link.wait(never, 0.2)
        lost = ring.check_heartbeat()
        assert lost is not None and lost.node_id == 2 and lost.silent_s > 0.25
        assert ring.check_heartbeat() is None  # once
        assert not ring.online
        bench.ring.set_silent(False)
        await bench.link.wait(never, 0.2)  # heartbeats again
        assert ring.online
        with pytest.raises(MotorError, match=r"node 2 \(ring\): not ENABLED within"):
            await ring.wait_state(ENABLED, timeout_s=0.01)


async def test_a_fault_is_reported_with_its_bits() -> None:
    async with open_bench("lockstep") as bench:
        sun = MotorController(bench.link, 1, "sun")
        await sun.wait_state(IDLE, timeout_s=1.0)
        sun.take_events()
        bench.sun.inject_fault(protocol.Fault.ENCODER)
        await sun.wait_state(FAULT, timeout_s=0.1)
        events = sun.take_events()
        assert ControllerFaulted(1, "sun", protocol.Fault.ENCODER) in events
        assert sun.faults == protocol.Fault.ENCODER
        assert sun.clear_faults()
        assert await sun.wait_state(IDLE, timeout_s=0.1) is IDLE


async def test_malformed_heartbeat_is_counted_not_raised() -> None:
    async with open_bench("lockstep") as bench:
        sun = MotorController(bench.link, 1, "sun")
        bad = protocol.encode(protocol.Heartbeat(1, IDLE, protocol.Fault(0), protocol.PROTOCOL_VERSION))
        bad.data = bytearray(b"\x09\x00\x00\x01")  # state 9 does not exist
        bench.link._intake(bad)
        assert bench.link.stats.decode_errors == 1
        assert sun.state is None


def test_bad_node_id_is_refused() -> None:
    class Link:
        clock = type("C", (), {"now": staticmethod(lambda: 0.0)})()

        def add_listener(self, fn):  # type: ignore[no-untyped-def]
            return lambda: None

    with pytest.raises(ValueError, match=r"node_id: must be an integer in \[1, 15\], got 0"):
        MotorController(Link(), 0, "sun")  # type: ignore[arg-type]


async def test_trial_speed_limit_is_written_and_read_back() -> None:
    async with open_bench("lockstep") as bench:
        sun = MotorController(bench.link, 1, "sun", param_timeout_s=1.0)
        await sun.wait_state(IDLE, timeout_s=2.0)
        assert await sun.set_trial_speed_limit(419.3) == pytest.approx(419.3)
        assert bench.sun.params.trial_speed_limit_rad_s == pytest.approx(419.3)
        assert bench.ring.params.trial_speed_limit_rad_s == 1300.0  # not the ring's


async def test_arm_cutoff_is_refused_outside_enabled_and_confirmed_by_its_read_back() -> None:
    async with open_bench("lockstep") as bench:
        sun = MotorController(bench.link, 1, "sun", param_timeout_s=1.0)
        await sun.wait_state(IDLE, timeout_s=2.0)
        with pytest.raises(ArmRejected, match=r"node 1 \(sun\): refused ARM"):
            await sun.arm_cutoff(bench.sun.cycle, 10)
        sun.enable()
        await sun.wait_state(ENABLED, timeout_s=1.0)
        ref = bench.sun.cycle
        unwrapped = bench.sun.unwrapped_cycle
        reply = await sun.arm_cutoff(ref, 500)
        assert (reply.cycle, reply.cutoff_after, reply.ok, reply.armed) == (ref, 500, True, True)
        assert bench.sun.armed_at_cycle == unwrapped + 500
        assert bench.ring.armed_at_cycle is None  # addressed to the sun only
        reply = await sun.arm_cutoff(bench.sun.cycle, 0)
        assert not reply.armed and bench.sun.armed_at_cycle is None
        with pytest.raises(protocol.OutOfRange, match=r"ARM\.CutoffAfter"):
            await sun.arm_cutoff(0, 70_000)
