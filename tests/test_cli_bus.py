"""``dmadrive bus scan`` and ``dmadrive timing``: output keys, the simulated default, errors.

No figure is asserted here (speed is scripts/benchmarks/cycle_timing.py's business); the
tests check that the commands find what is there, report every key with a sane type and
refuse bad options clearly.
"""

from __future__ import annotations

import json
import math
import uuid
from types import SimpleNamespace

import can
import pytest

from dmadrive import protocol
from dmadrive.cli import main
from dmadrive.cli.bus import _latencies, echo_round_trips, percentile
from dmadrive.config import Config
from sim_backend.bench import make_sim_controllers
from sim_backend.runner import RealtimeRunner

TIMING_KEYS = {
    "cycles",
    "missed",
    "rate_hz",
    "latency_p50_s",
    "latency_p99_s",
    "latency_max_s",
    "bus_load",
    "baseline_latency_p99_s",
    "baseline_late_ticks",
}


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    try:
        main(list(argv))
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def test_scan_without_interface_finds_the_simulated_sun_and_ring(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_cli(capsys, "bus", "scan", "--json")
    assert code == 0
    data = json.loads(out)
    found = {(c["node_id"], c["role"]) for c in data["controllers"]}
    assert found == {(1, "sun"), (2, "ring")}
    for c in data["controllers"]:
        assert c["state"] in {s.name for s in protocol.ControllerState}
        assert c["protocol_version"] == protocol.PROTOCOL_VERSION
    assert data["listened_s"] >= 1.5 * Config().controller.heartbeat_period_s


def test_scan_human_output_lists_both(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_cli(capsys, "bus", "scan")
    assert code == 0
    assert "node  1  sun" in out and "node  2  ring" in out


def test_scan_on_a_named_interface(capsys: pytest.CaptureFixture[str]) -> None:
    channel = f"scan-test-{uuid.uuid4().hex[:8]}"
    bench_bus = can.Bus(interface="virtual", channel=channel)
    sun, ring, plant = make_sim_controllers(Config())
    try:
        with RealtimeRunner(bench_bus, [sun, ring], 0.002, plant):
            code, out, _ = run_cli(capsys, "bus", "scan", "--interface", "virtual", "--channel", channel, "--json")
    finally:
        bench_bus.shutdown()
    assert code == 0
    data = json.loads(out)
    assert [c["node_id"] for c in data["controllers"]] == [1, 2]
    assert data["interface"] == "virtual" and data["channel"] == channel


def test_scan_on_an_empty_bus_finds_nothing(capsys: pytest.CaptureFixture[str]) -> None:
    channel = f"scan-empty-{uuid.uuid4().hex[:8]}"
    code, out, _ = run_cli(
        capsys, "bus", "scan", "--interface", "virtual", "--channel", channel, "--listen", "0.05", "--json"
    )
    # Exit 1 (README, exit codes): a scan that does not hear sun and ring failed.
    data = json.loads(out)
    assert code == 1 and data["controllers"] == [] and data["ok"] is False
    assert "sun and ring" in data["verdict"]


def test_scan_refuses_an_interface_that_does_not_exist(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run_cli(capsys, "bus", "scan", "--interface", "no-such-interface")
    assert code == 2
    assert "cannot open CAN interface 'no-such-interface'" in err


@pytest.mark.parametrize("bench", ["process", "thread"])
def test_timing_reports_every_key(capsys: pytest.CaptureFixture[str], bench: str) -> None:
    code, out, _ = run_cli(capsys, "timing", "--rate", "500", "--duration", "0.3", "--bench", bench, "--json")
    data = json.loads(out)
    # Exit 0 only when the loop held the bounds and nothing faulted, else 1; which of
    # the two this loaded machine gives is not this test's business, only that they agree.
    assert code == (0 if data["ok"] else 1) and data["ok"] == data["verdict"].startswith("PASS")
    assert data["ok"] <= data["passed"]  # a fault fails a run whose figures passed, never the reverse
    assert set(data) >= TIMING_KEYS
    assert data["bench"] == bench
    # The bench's own log came back (from the child process, for "process"): commands
    # were seen arriving, so latencies exist and not every cycle counts as missed.
    assert data["latency_p50_s"] is not None and data["missed"] < data["cycles"]
    assert isinstance(data["cycles"], int) and data["cycles"] > 0
    assert isinstance(data["missed"], int) and data["missed"] >= 0
    assert isinstance(data["baseline_late_ticks"], int) and data["baseline_late_ticks"] >= 0
    assert 0 < data["bus_load"] < 1
    for key in ("latency_p50_s", "latency_p99_s", "latency_max_s", "baseline_latency_p99_s"):
        assert data[key] is None or data[key] > 0, key
    if data["latency_p50_s"] is not None:
        assert data["latency_p50_s"] <= data["latency_p99_s"] <= data["latency_max_s"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--rate", "10"], "--rate: must be in [50, 4000] Hz, got 10"),
        (["--duration", "0"], "--duration: must be in (0, 3600] s, got 0"),
        (["--bench", "gpu"], "--bench: must be one of process, thread, got 'gpu'"),
    ],
)
def test_timing_refuses_bad_options(capsys: pytest.CaptureFixture[str], argv: list[str], message: str) -> None:
    code, _, err = run_cli(capsys, "timing", *argv)
    assert code == 2 and message in err


@pytest.mark.parametrize("bench", ["process", "thread"])
def test_echo_baseline_answers_on_either_kind_of_bus(bench: str) -> None:
    rtts = echo_round_trips(0.002, 50, bench)
    assert len(rtts) >= 45  # a reply can miss its 0.5 s window only on a stalled machine
    assert all(0 < r < 0.5 for r in rtts)


def test_percentile_is_one_definition() -> None:
    """The timing harness and the served bench's latency probe rank by the same rule."""
    from dmadrive import quantiles
    from sim_backend import serve_latency

    assert percentile is quantiles.percentile is serve_latency.percentile
    assert percentile([3.0, 1.0, 2.0], 0.5) == 2.0  # any order


def test_percentile_is_nearest_rank() -> None:
    values = [float(v) for v in range(1, 101)]
    assert percentile(values, 0.5) == 50.0
    assert percentile(values, 0.99) == 99.0
    assert percentile([3.0], 0.99) == 3.0
    assert math.isnan(percentile([], 0.5))


def test_latency_pairs_each_command_with_its_own_cycle_across_the_wrap() -> None:
    period = 0.001

    def host(cycle: int, feedback_s: float) -> SimpleNamespace:
        return SimpleNamespace(cycle=cycle, timing=SimpleNamespace(feedback_s=feedback_s))

    def rec(cycle: int, sync_s: float, received_s: float | None) -> SimpleNamespace:
        return SimpleNamespace(cycle=cycle, sync_s=sync_s, received_s=received_s)

    # cycles 254, 255, 0, 1 at 1 ms; the host hears each feedback 0.2 ms after its SYNC;
    # the command of 255 never arrives, the one of 0 arrives late (after the next SYNC)
    cycles = [254, 255, 0, 1]
    results = [host(c, i * period + 0.0002) for i, c in enumerate(cycles)]
    log = [
        rec(254, 0.0, 0.0003),
        rec(255, 0.001, None),
        rec(0, 0.002, 0.0031),
        rec(1, 0.003, 0.0033),
    ]
    lat = _latencies(results, log)  # type: ignore[arg-type]
    assert lat == pytest.approx([0.0001, 0.0009, 0.0001])


def test_host_late_counts_only_cycles_whose_inputs_were_on_time() -> None:
    from dmadrive.timing import _host_late

    period = 0.001

    def host(cycle: int, sync_s: float, feedback_s: float, both: bool = True) -> SimpleNamespace:
        fb = object() if both else None
        return SimpleNamespace(
            cycle=cycle, sun=object(), ring=fb, timing=SimpleNamespace(sync_s=sync_s, feedback_s=feedback_s)
        )

    def rec(cycle: int, sync_s: float, on_time: bool) -> SimpleNamespace:
        return SimpleNamespace(cycle=cycle, sync_s=sync_s, received_s=None, on_time=on_time)

    results = [
        host(1, 0.0001, 0.0002),  # inputs on time, COMMAND on time
        host(2, 0.0011, 0.0012),  # inputs on time, COMMAND late: the host's fault
        host(3, 0.0021, 0.0029),  # FEEDBACK reached the host late: not the host's fault
        host(4, 0.0031, 0.0032, both=False),  # a FEEDBACK missing
    ]
    log = [rec(1, 0.0, True), rec(2, 0.001, False), rec(3, 0.002, False), rec(4, 0.003, False), rec(5, 0.004, False)]
    assert _host_late(results, log, period) == 1  # type: ignore[arg-type]


def test_the_verdict_names_each_bound() -> None:
    from dmadrive.timing import TimingReport, verdict

    r = TimingReport(
        cycles=10_000,
        missed=12,
        rate_hz=1000.0,
        latency_p50_s=1e-4,
        latency_p99_s=3e-4,
        latency_max_s=1e-3,
        bus_load=0.3,
        baseline_latency_p99_s=2e-4,
        baseline_late_ticks=2,
        period_s=0.001,
        duration_s=10.0,
        baseline_latency_p50_s=5e-5,
        bench_overruns=0,
        scheduling="",
        gc_paused=True,
        events={},
        host_late=16,
    )
    passed, line = verdict(r)
    assert passed and line == "PASS: host_late 16 <= 16; latency p99 1.50 x echo <= 2; bus load 30 % < 50 %"
    r.host_late = 17
    r.latency_p99_s = 5e-4
    passed, line = verdict(r)
    assert not passed and line.startswith("FAIL: host_late 17 > 16; latency p99 2.50 x echo > 2")


def test_timing_human_output_separates_the_figures_and_gives_a_verdict(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_cli(capsys, "timing", "--rate", "500", "--duration", "0.3", "--bench", "thread")
    for label in ("missed", "host_late", "bench_overruns", "host cpu / cycle", "scheduling", "verdict"):
        assert label in out, label
    verdict_line = next(line for line in out.splitlines() if line.startswith("verdict"))
    assert verdict_line.split()[1] in ("PASS:", "FAIL:")
    assert code == (0 if verdict_line.split()[1] == "PASS:" else 1)  # the exit code tells the verdict
