"""The real-time bench in its own process: the packet-socket bus and the child process."""

from __future__ import annotations

import itertools
import socket
import time

import can
import pytest

from dmadrive import protocol
from dmadrive.config import Config
from sim_backend.process import PipeBus, ProcessBench


def pair() -> tuple[PipeBus, PipeBus]:
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    return PipeBus(a), PipeBus(b)


@pytest.mark.parametrize(
    "msg",
    [
        can.Message(arbitration_id=0x123, data=b"", is_extended_id=False),
        can.Message(arbitration_id=0x7FF, data=bytes(range(8)), is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDEF0, data=b"\x01\x02\x03", is_extended_id=True),
        can.Message(arbitration_id=0x40, is_error_frame=True, dlc=8, data=bytes(8), is_extended_id=False),
        can.Message(arbitration_id=0x55, is_remote_frame=True, dlc=4, is_extended_id=False),
    ],
)
def test_pipe_bus_carries_every_kind_of_frame(msg: can.Message) -> None:
    host, bench = pair()
    try:
        msg.timestamp = 123.456789
        bench.send(msg)
        got = host.recv(1.0)
        assert got is not None
        assert got.equals(msg, timestamp_delta=1e-9)
        assert host.recv(0.0) is None  # one packet, one frame
    finally:
        host.shutdown()
        bench.shutdown()


def test_pipe_bus_has_a_file_descriptor_for_the_notifier() -> None:
    host, bench = pair()
    try:
        assert host.fileno() >= 0
    finally:
        host.shutdown()
        bench.shutdown()


def test_closed_peer_is_an_operation_error() -> None:
    host, bench = pair()
    bench.shutdown()
    with pytest.raises(can.CanOperationError):
        host.recv(1.0)
    host.shutdown()


def test_process_bench_beats_at_its_period_and_serves_the_prms() -> None:
    cfg = Config()
    cfg.sim.clock = "realtime"
    with ProcessBench(cfg, "dma") as pb:
        assert pb.prms_url.startswith("socket://127.0.0.1:")
        assert pb.plant_epoch_s > 0
        bus = pb.host_bus
        assert bus is not None
        counters = []
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline:
            m = bus.recv(0.1)
            if m is not None and m.arbitration_id == protocol.frame_id(protocol.FunctionCode.SYNC):
                counters.append(protocol.decode(m).cycle)
        # 1 ms period: a few hundred SYNCs in half a second even on a busy machine, in order.
        assert len(counters) > 100
        assert all((b - a) % protocol.CYCLE_MODULUS >= 1 for a, b in itertools.pairwise(counters))
        bus.shutdown()


HOST_SCRIPT = """
import sys, time
from dmadrive.config import Config
from sim_backend.process import ProcessBench
cfg = Config()
cfg.sim.clock = "realtime"
pb = ProcessBench(cfg, "dma").spawn()
print(pb._proc.pid, flush=True)
if sys.argv[1] == "ready":
    pb.wait_ready()
    print("ready", flush=True)
time.sleep(60)
"""


def _alive(pid: int) -> bool:
    import os

    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (dead, not yet reaped by its new parent) counts as gone
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.parametrize("when", ["start-up", "ready"])
def test_the_bench_child_dies_within_a_second_of_a_sigkilled_host(when: str) -> None:
    import signal
    import subprocess
    import sys

    host = subprocess.Popen([sys.executable, "-c", HOST_SCRIPT, when], stdout=subprocess.PIPE, text=True)
    try:
        assert host.stdout is not None
        child = int(host.stdout.readline())
        if when == "ready":
            assert host.stdout.readline().strip() == "ready"
        else:
            time.sleep(0.3)  # the child is importing / building its bench
        assert _alive(child)
        host.send_signal(signal.SIGKILL)
        host.wait(5)
        t0 = time.monotonic()
        while _alive(child) and time.monotonic() - t0 < 5.0:
            time.sleep(0.02)
        gone_after_s = time.monotonic() - t0
        assert not _alive(child), "the bench child outlived its host by 5 s"
        assert gone_after_s < 1.0, f"the bench child outlived its host by {gone_after_s:.2f} s"
    finally:
        if host.poll() is None:
            host.kill()


CTRL_C_SCRIPT = """
import sys, time
from dmadrive.config import Config
from sim_backend.process import ProcessBench
cfg = Config()
cfg.sim.clock = "realtime"
pb = ProcessBench(cfg, "dma").spawn()
try:
    print("spawned", flush=True)
    if sys.argv[1] == "ready":
        pb.wait_ready()
        print("ready", flush=True)
    time.sleep(60)
except KeyboardInterrupt:
    pb.stop()
    print("interrupted", flush=True)
"""


@pytest.mark.parametrize("when", ["start-up", "ready"])
def test_ctrl_c_reaches_the_host_not_the_bench_child(when: str) -> None:
    import os
    import signal
    import subprocess
    import sys

    # its own process group, as a shell puts a command: Ctrl-C signals the whole group
    host = subprocess.Popen(
        [sys.executable, "-c", CTRL_C_SCRIPT, when],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        assert host.stdout is not None
        assert host.stdout.readline().strip() == "spawned"
        if when == "ready":
            assert host.stdout.readline().strip() == "ready"
        else:
            time.sleep(0.3)
        os.killpg(host.pid, signal.SIGINT)
        out, err = host.communicate(timeout=20)
    finally:
        if host.poll() is None:
            os.killpg(host.pid, signal.SIGKILL)
    assert "interrupted" in out
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err


def test_a_command_just_before_the_next_tick_is_on_time() -> None:
    """The bench serves the bus while it spins to its tick: a COMMAND 0.15 ms before the
    next SYNC (inside the runner's 0.3 ms spin) still reaches the controllers in time."""
    cfg = Config()
    cfg.sim.clock = "realtime"
    period = cfg.experiment.period_s
    sync_id = protocol.frame_id(protocol.FunctionCode.SYNC)
    sent: list[tuple[int, float]] = []  # (cycle, SYNC sent by the bench) of COMMANDs that left in the spin
    with ProcessBench(cfg, "dma") as pb:
        bus = pb.host_bus
        assert bus is not None
        deadline = time.monotonic() + 20.0
        while len(sent) < 20 and time.monotonic() < deadline:
            m = bus.recv(0.1)
            if m is None or m.arbitration_id != sync_id:
                continue
            cycle = protocol.decode(m).cycle
            # m.timestamp: when the bench sent it, on the same CLOCK_MONOTONIC as ours
            tick = m.timestamp + period
            if time.perf_counter() > tick - 0.0002:
                continue  # this machine delayed the SYNC too long to aim at the spin
            while time.perf_counter() < tick - 0.00015:
                pass
            bus.send(protocol.encode(protocol.Command(cycle, 0.0, 0.0)))
            if time.perf_counter() < tick - 0.00005:  # it left inside the spin, with margin
                sent.append((cycle, m.timestamp))
            while bus.recv(0.0) is not None:  # what queued meanwhile is stale
                pass
    report = pb.final_report
    assert report is not None and len(sent) >= 10
    by_sync = {(r.cycle, r.sync_s): r for r in report.timing_log}
    on_time = sum(by_sync[c, t].on_time for c, t in sent if (c, t) in by_sync)
    # A loaded machine can delay a few in the pipe; a bench that stops serving in its
    # spin has none on time.
    assert on_time >= len(sent) // 2, f"{on_time} of {len(sent)} on time"
