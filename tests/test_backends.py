"""The same experiment-level trial on every way of reaching the simulated bench:

- ``lockstep``: in-process, virtual time (the default for tests and batch runs);
- ``realtime``: in-process, the bench's precise-clock thread on python-can's virtual bus;
- ``sim-serve``: a ``dmadrive sim serve`` subprocess reached through the *hardware* backend
  over python-can's stock socketcand client and a pyserial ``socket://`` URL;
- ``vcan0``: the real-time bench and the host on SocketCAN vcan0 (Linux with vcan only).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

from dmadrive import rt
from dmadrive.backend import open_backend
from dmadrive.config import Config
from dmadrive.control import Controller, mode_gamma
from dmadrive.errors import UserError
from dmadrive.experiments import TrialSpec, run_trial
from dmadrive.experiments import trial as trial_module
from dmadrive.experiments.analysis import model_peak_force_n
from dmadrive.experiments.fault_matrix import motors_safe_at_the_end
from dmadrive.experiments.stall_check import CONTACT_SPEED_RATIO, PEAK_FORCE_RATIO
from dmadrive.model import Mode
from sim_backend.serve_process import ServeProcess

from .stall_probe import StallProbe
from .test_canbus_benches import vcan0_unavailable


def trial_config() -> Config:
    cfg = Config()
    cfg.bench.start_angle_rad = -0.3
    cfg.experiment.record_after_contact_s = 0.12
    return cfg


@contextlib.contextmanager
def sim_serve(tmp_path: Path) -> Iterator[dict[str, object]]:
    """A ``dmadrive sim serve`` subprocess, freshly booted."""
    # The served bench must be the bench the host thinks it drives: same start angle.
    tmp_path.mkdir(parents=True, exist_ok=True)
    bench_toml = tmp_path / "bench.toml"
    bench_toml.write_text(f"[bench]\nstart_angle_rad = {trial_config().bench.start_angle_rad}\n")
    server = ServeProcess(tmp_path / "serve.out", period_ms=5, mode="sda-sun", config=bench_toml)
    try:
        yield server.info
    finally:
        rc = server.stop()
        assert rc == 0, server.stderr() or rc  # a clean shutdown on SIGTERM


@pytest.mark.parametrize("how", ["lockstep", "realtime", "sim-serve", "vcan0"])
def test_same_trial_on_every_path_to_the_bench(how: str, tmp_path: Path) -> None:
    """At the default safety settings (watchdog 20 ms, lease 2 cycles, lost controller after
    10 cycles), one attempt, no skip when the machine stalls: a stall is a case to survive
    (issue 10 §3). The trial either completes, within issue 10's limits and the path's
    tolerance, or ends aborted/invalid with a sentence naming the cause and both motors at
    zero torque on the wire; never a harder hit than the plan's."""
    cfg = trial_config()
    kind = "sim"
    if how == "realtime":
        cfg.sim.clock = "realtime"
    elif how == "vcan0":
        why = vcan0_unavailable()
        if why:
            pytest.skip(why)
        cfg.sim.clock = "realtime"
        cfg.sim.can_interface, cfg.sim.can_channel = "socketcan", "vcan0"
    elif how == "sim-serve":
        kind = "hardware"
    # Real-time paths run at 5 ms on a shared machine; the lockstep path runs the 1 ms of
    # the study.
    period_s = 0.001 if how == "lockstep" else 0.005
    assert cfg.controller.watchdog_cycles is None and cfg.controller.watchdog_ms == 20.0
    assert cfg.controller.hold_cycles == 2 and trial_module.LOST_CONTROLLER_CYCLES == 10
    with contextlib.ExitStack() as stack:
        if how == "sim-serve":
            info = stack.enter_context(sim_serve(tmp_path / "serve"))
            cfg.can.interface, cfg.can.channel = "socketcand", "can0"
            cfg.can.options = {"host": "127.0.0.1", "port": info["can_port"]}
            cfg.prms.url = str(info["prms_url"])
        with StallProbe() as probe:
            res = rt.run(run_trial(cfg, TrialSpec(Mode.SDA_SUN, None, period_s), tmp_path / "run", backend_kind=kind))
    planned = Controller(cfg, Mode.SDA_SUN, None, period_s).trajectory.speed_m_s
    model_at_plan = model_peak_force_n(cfg, Mode.SDA_SUN, mode_gamma(cfg, Mode.SDA_SUN, None), planned)[0]
    seen = (
        f"{how}: {res.status} ({res.reason}); {res.missed_cycles} of {res.cycles} cycles missed; "
        f"contact {res.contact_speed_m_s:.3f} m/s (plan {planned:.3f}), peak {res.peak_force_n:.1f} N "
        f"(model at plan {model_at_plan:.1f} N); worst machine stall {probe.worst_stall_s * 1e3:.0f} ms"
    )
    print(seen)  # what this machine did: the report quotes it
    # Never a harder hit, whatever the outcome (NaN: not measured, flagged by the trial).
    if math.isfinite(res.contact_speed_m_s):
        assert res.contact_speed_m_s <= CONTACT_SPEED_RATIO * planned, seen
    if math.isfinite(res.peak_force_n):
        assert res.peak_force_n <= PEAK_FORCE_RATIO * model_at_plan, seen
    if how == "lockstep":
        assert res.status == "completed", seen  # virtual time: nothing can stall it
    if res.status == "completed":
        # Figures meaningful only for a completed run. Lockstep agrees with the model within
        # 5 %. In real time the force stream's clock is aligned to the cycle's by its
        # arrival, so the contact speed the model is given can come from a cycle a few ms
        # off: 10 %, the experiments' tolerance; and the approach reaches its 0.4 m/s.
        tol = 0.05 if how == "lockstep" else 0.10
        assert abs(res.peak_force_n - res.model_peak_force_n) <= tol * res.model_peak_force_n, seen
        assert 0.3 < res.contact_speed_m_s <= (0.41 if how == "lockstep" else 0.43), seen
        assert res.model_peak_force_n > 0
    else:
        # A stall on this loaded machine may end the trial: then safely, and saying why. Only
        # a stall: with no machine stall seen and no cycle missed, the path must complete.
        assert probe.worst_stall_s > 4 * period_s or res.missed_cycles > 0, seen
        assert res.status in ("aborted", "invalid"), seen
        assert res.reason and "\n" not in res.reason and len(res.reason.split()) >= 3, seen
    unsafe = motors_safe_at_the_end(Path(res.run_dir) / "can.log")
    assert unsafe is None, f"{unsafe}; {seen}"


def test_hardware_backend_names_the_interface_it_cannot_open() -> None:
    cfg = Config()
    cfg.can.interface, cfg.can.channel = "socketcan", "can-does-not-exist"

    async def main() -> None:
        async with open_backend(cfg, "hardware"):
            pass

    with pytest.raises(UserError, match="can-does-not-exist"):
        asyncio.run(main())


def test_unknown_backend_kind_is_a_user_error() -> None:
    with pytest.raises(UserError, match=r"backend\.kind"):
        open_backend(Config(), "telepathy")


async def test_a_real_time_backend_asks_for_sched_fifo_and_gives_it_back() -> None:
    import os

    from dmadrive.backend import SimBackend

    before = os.sched_getscheduler(0)
    lockstep = Config()
    async with SimBackend(lockstep) as be:
        assert not be.realtime and os.sched_getscheduler(0) == before  # never for a flat-out lockstep bench
    cfg = Config()
    cfg.sim.clock = "realtime"
    async with SimBackend(cfg) as be:
        assert be.realtime
        if "running SCHED_FIFO" in be.scheduling:
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
        else:
            assert "SCHED_FIFO" in be.scheduling  # refused, and why
    assert os.sched_getscheduler(0) == before


def test_the_driver_reaches_the_simulated_bench_only_through_the_backend_selector() -> None:
    import ast

    root = Path(__file__).resolve().parent.parent / "dmadrive"
    allowed = {root / "backend.py", root / "cli" / "sim.py"}  # `sim serve` is the bench itself
    module_name = re.compile(r"sim_backend(\.\w+)*")
    offenders = []
    for path in root.rglob("*.py"):
        if path in allowed:
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            # a module named in a string is an import too (a fork server's preload list)
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and module_name.fullmatch(node.value):
                names = [node.value]
            if any(n == "sim_backend" or n.startswith("sim_backend.") for n in names):
                offenders.append(f"{path.relative_to(root.parent)}:{node.lineno}")
    assert offenders == []
