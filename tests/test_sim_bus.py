"""The simulated bench's wire: the lockstep bus, the real-time runner, wire faults."""

from __future__ import annotations

import time
from collections import Counter

import can
import pytest

from dmadrive import protocol
from dmadrive.config import Config
from dmadrive.protocol import ControllerState, Fault, FunctionCode, StateRequestKind
from sim_backend.bench import free_lockstep_bus, make_sim_controllers
from sim_backend.runner import RealtimeRunner


def kinds(frames: list[can.Message]) -> Counter[str]:
    return Counter(type(protocol.decode(f)).__name__ for f in frames if not f.is_error_frame)


def enable_both(bus) -> None:  # type: ignore[no-untyped-def]
    bus.run_for(0.1)  # boot
    for node in (1, 2):
        bus.send(protocol.encode(protocol.StateRequest(node, StateRequestKind.ENABLE)))


def test_lockstep_bus_emits_sync_and_both_feedbacks_each_period() -> None:
    bus = free_lockstep_bus(period_s=0.001)
    frames = bus.run_for(0.1)
    c = kinds(frames)
    assert c["Sync"] == 100
    assert c["Feedback"] == 200
    assert c["Heartbeat"] >= 2  # both controllers, from boot
    assert bus.clock() == pytest.approx(0.1)


def test_recv_advances_virtual_time_by_at_most_the_timeout() -> None:
    bus = free_lockstep_bus(period_s=0.005)
    bus.run_for(0.0)
    t0 = bus.clock()
    # Drain whatever is pending, then ask with a timeout shorter than the period.
    while bus.recv(0.0) is not None:
        pass
    assert bus.recv(0.001) is None
    assert bus.clock() == pytest.approx(t0 + 0.001)
    msg = bus.recv(0.01)  # the next tick comes within this timeout
    assert msg is not None and msg.arbitration_id == protocol.frame_id(FunctionCode.SYNC)
    assert bus.clock() == pytest.approx(0.005)


def test_commands_on_time_and_late_are_counted() -> None:
    bus = free_lockstep_bus(period_s=0.001)
    enable_both(bus)
    core = bus.core
    on_time_before = core.stats.commands_on_time
    for _ in range(10):
        # Read up to the next SYNC, then answer it at once.
        while True:
            m = bus.recv(0.01)
            assert m is not None
            if m.arbitration_id == protocol.frame_id(FunctionCode.SYNC):
                cycle = protocol.decode(m).cycle
                break
        bus.send(protocol.encode(protocol.Command(cycle, 0.01, 0.0)))
    bus.run_for(0.002)
    assert core.stats.commands_on_time - on_time_before == 10
    # A command for an old cycle is late.
    bus.send(protocol.encode(protocol.Command((cycle - 1) % protocol.CYCLE_MODULUS, 0.0, 0.0)))
    assert core.stats.commands_late == 1


def test_watchdog_fires_over_the_lockstep_bus_when_commands_stop() -> None:
    cfg = Config()
    cfg.controller.watchdog_cycles = 5
    bus = free_lockstep_bus(cfg, period_s=0.001)
    enable_both(bus)
    sun = bus.core.controllers[0]
    frames = bus.run_for(0.02)
    assert sun.state is ControllerState.FAULT
    assert Fault.WATCHDOG in sun.faults
    hb = [protocol.decode(f) for f in frames if f.arbitration_id == protocol.frame_id(FunctionCode.HEARTBEAT, 1)]
    assert any(Fault.WATCHDOG in h.faults for h in hb)


def test_lockstep_is_deterministic() -> None:
    def trace() -> list[tuple[int, bytes]]:
        bus = free_lockstep_bus(period_s=0.001)
        enable_both(bus)
        out = []
        for f in bus.run_for(0.05):
            out.append((f.arbitration_id, bytes(f.data)))
        return out

    assert trace() == trace()


def test_dropped_feedback_id_silences_one_controller_on_the_wire() -> None:
    bus = free_lockstep_bus(period_s=0.001)
    ring_fb = protocol.frame_id(FunctionCode.FEEDBACK, 2)
    bus.core.faults.drop_ids.add(ring_fb)
    frames = bus.run_for(0.05)
    ids = Counter(f.arbitration_id for f in frames)
    assert ids[ring_fb] == 0
    assert ids[protocol.frame_id(FunctionCode.FEEDBACK, 1)] == 50
    assert bus.core.faults.dropped == 50


def test_exact_drop_and_late_frames() -> None:
    bus = free_lockstep_bus(period_s=0.001)
    sun_fb = protocol.frame_id(FunctionCode.FEEDBACK, 1)
    bus.core.faults.drop_next[sun_fb] = 3
    bus.core.faults.delay_s[protocol.frame_id(FunctionCode.FEEDBACK, 2)] = 0.0004
    frames = bus.run_for(0.01)
    ids = Counter(f.arbitration_id for f in frames)
    assert ids[sun_fb] == 10 - 3
    late = [f for f in frames if f.arbitration_id == protocol.frame_id(FunctionCode.FEEDBACK, 2)]
    # Each delayed feedback arrives 0.4 ms after its SYNC.
    assert all(abs((f.timestamp * 1e4) % 10 - 4) < 1e-6 for f in late)


def test_bus_off_reports_one_error_frame_and_then_silence() -> None:
    bus = free_lockstep_bus(period_s=0.001)
    bus.run_for(0.01)
    bus.core.faults.set_bus_off(True)
    frames = bus.run_for(0.01)
    errors = [f for f in frames if f.is_error_frame]
    assert len(errors) == 1 and errors[0].arbitration_id & 0x40
    assert [f for f in frames if not f.is_error_frame] == []
    assert bus.state is can.BusState.ERROR


def test_error_frames_injected_every_n_frames() -> None:
    bus = free_lockstep_bus(period_s=0.001)
    bus.core.faults.error_frame_every = 10
    frames = bus.run_for(0.05)
    normal = [f for f in frames if not f.is_error_frame]
    errors = [f for f in frames if f.is_error_frame]
    assert len(errors) == len(normal) // 10


def test_realtime_runner_on_the_virtual_bus_answers_a_host() -> None:
    sun, ring, plant = make_sim_controllers()
    channel = f"test-rt-{time.monotonic_ns()}"
    bench_bus = can.Bus(interface="virtual", channel=channel)
    host = can.Bus(interface="virtual", channel=channel)
    try:
        with RealtimeRunner(bench_bus, [sun, ring], 0.002, plant) as runner:
            for node in (1, 2):
                host.send(protocol.encode(protocol.StateRequest(node, StateRequestKind.ENABLE)))
            seen: Counter[str] = Counter()
            deadline = time.monotonic() + 5.0
            while seen["Sync"] < 50 and time.monotonic() < deadline:
                m = host.recv(0.1)
                if m is None:
                    continue
                msg = protocol.decode(m)
                seen[type(msg).__name__] += 1
                if isinstance(msg, protocol.Sync):
                    host.send(protocol.encode(protocol.Command(msg.cycle, 0.001, 0.001)))
            assert seen["Sync"] >= 50
            assert seen["Feedback"] >= 2 * seen["Sync"] - 2
            assert runner.core.stats.commands >= 45
        assert not runner.running
    finally:
        bench_bus.shutdown()
        host.shutdown()
