"""The real-time bench in its own process: the packet-socket bus and the child process."""

from __future__ import annotations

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
        assert all((b - a) % protocol.CYCLE_MODULUS >= 1 for a, b in zip(counters, counters[1:]))
        bus.shutdown()
