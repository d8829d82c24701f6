"""The real-time helpers of the control loop (dmadrive.rt) and the driver's clocks."""

from __future__ import annotations

import gc
import os

import pytest

from dmadrive.clock import Clock, FunctionClock, MonotonicClock
from dmadrive.rt import fifo_scheduling, gc_disabled, gc_paused, realtime_section, request_fifo


def test_gc_paused_keeps_collection_out_and_restores_it() -> None:
    assert gc.isenabled()
    with gc_paused():
        assert not gc.isenabled()
        assert gc.get_freeze_count() > 0  # the survivors are out of later collections
    assert gc.isenabled()
    assert gc.get_freeze_count() == 0
    with gc_paused(enabled=False):
        assert gc.isenabled()


def test_gc_paused_leaves_a_disabled_collector_disabled() -> None:
    gc.disable()
    try:
        with gc_paused():
            pass
        assert not gc.isenabled()
    finally:
        gc.enable()


def test_gc_disabled_collects_and_freezes_nothing_and_restores_on_every_exit() -> None:
    assert gc.isenabled()

    def collections() -> list[int]:
        return [g["collections"] for g in gc.get_stats()]

    before = collections()
    with gc_disabled():
        assert not gc.isenabled()
        assert gc.get_freeze_count() == 0  # no freeze
        garbage = [[] for _ in range(50_000)]  # enough containers to start several collections if on
        assert collections() == before  # none at the start, none meanwhile
        del garbage
    assert gc.isenabled()
    with pytest.raises(RuntimeError), gc_disabled():
        raise RuntimeError("boom")
    assert gc.isenabled()
    gc.disable()
    try:
        with gc_disabled():
            pass
        assert not gc.isenabled()
    finally:
        gc.enable()


async def test_a_lockstep_actuator_keeps_the_collector_off_without_a_collection_and_restores_it() -> None:
    from dmadrive.backend import SimBackend
    from dmadrive.config import Config
    from dmadrive.model import Mode

    backend = SimBackend(Config(), Mode.SDA_SUN)
    async with backend:
        assert gc.isenabled()
        with pytest.raises(RuntimeError, match="boom"):
            async with backend.actuator() as act:
                assert not gc.isenabled() and gc.get_freeze_count() == 0
                before = [g["collections"] for g in gc.get_stats()]
                for _ in range(200):
                    await act.cycle(0.0, 0.0)
                assert [g["collections"] for g in gc.get_stats()] == before  # not one in the cycles
                raise RuntimeError("boom")
        assert gc.isenabled()
        async with backend.actuator(pause_gc=False) as act:
            assert gc.isenabled()
    # and after a start-up that fails (no SYNC: the sun controller is silent)
    from dmadrive.actuator import ActuatorError

    cfg = Config()
    cfg.sim.faults.silent = "sun"
    async with SimBackend(cfg, Mode.SDA_SUN) as silent:
        with pytest.raises(ActuatorError, match="no SYNC"):
            async with silent.actuator():
                pass
    assert gc.isenabled()


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="no POSIX scheduling on this platform")
def test_fifo_is_granted_or_refused_with_a_reason_and_always_undone() -> None:
    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    with fifo_scheduling(priority=10) as status:
        if status.granted:
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
            assert os.sched_getparam(0).sched_priority == 10
            assert status.message == "running SCHED_FIFO at priority 10"
        else:
            assert "SCHED_FIFO" in status.message and status.policy == "SCHED_OTHER"
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before


def test_fifo_priority_out_of_range_is_refused() -> None:
    if not hasattr(os, "sched_setscheduler"):
        pytest.skip("no POSIX scheduling on this platform")
    with pytest.raises(ValueError, match=r"SCHED_FIFO priority must be in 1\.\.99, got 0"):
        request_fifo(0)


def test_realtime_section_without_fifo_only_pauses_gc() -> None:
    with realtime_section(fifo=False) as status:
        assert not status.granted and "not requested" in status.message
        assert not gc.isenabled()
    assert gc.isenabled()


def test_clocks() -> None:
    mono = MonotonicClock()
    a, b = mono.now(), mono.now()
    assert b >= a
    t = [0.5]
    fake = FunctionClock(lambda: t[0])
    assert fake.now() == 0.5
    t[0] = 0.75
    assert fake.now() == 0.75
    assert isinstance(mono, Clock) and isinstance(fake, Clock)


async def test_the_actuator_keeps_gc_out_of_a_real_time_trial_and_restores_it() -> None:
    from .test_canbus_benches import open_bench

    async with open_bench("virtual") as bench:
        act = bench.actuator()
        assert gc.isenabled()
        async with act:
            assert not gc.isenabled() and gc.get_freeze_count() > 0
            await act.cycle(0.0, 0.0)
        assert gc.isenabled() and gc.get_freeze_count() == 0
    # and on an error exit
    async with open_bench("virtual") as bench:
        act = bench.actuator()
        try:
            async with act:
                raise RuntimeError("experiment bug")
        except RuntimeError:
            pass
        assert gc.isenabled()
