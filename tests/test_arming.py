"""The trial arms both controllers' envelope after ENABLE and before the approach; the armed
cut-off falls on the cycle the host cuts at, and makes the impact passive by itself when the
host's own cut-off does not come."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from dmadrive.backend import SimBackend
from dmadrive.config import Config
from dmadrive.control import Controller, TorqueCutoff
from dmadrive.envelope import plan_envelope
from dmadrive.experiments.analysis import model_peak_force_n
from dmadrive.experiments.arming import STEPPED_LEAD_CYCLES, lead_cycles
from dmadrive.experiments.trial import TrialSpec, run_trial
from dmadrive.model.params import Mode
from dmadrive.protocol import FunctionCode, frame_id


def capture(backends: list[SimBackend]):  # type: ignore[no-untyped-def]
    def factory(cfg: Config, mode: Mode) -> SimBackend:
        backends.append(SimBackend(cfg, mode))
        return backends[-1]

    return factory


@pytest.mark.parametrize(("mode", "period_ms"), [(Mode.SDA_SUN, 1.0), (Mode.DMA, 5.0)])
async def test_the_armed_cut_off_falls_on_the_cycle_the_host_cuts_at(
    tmp_path: Path, mode: Mode, period_ms: float
) -> None:
    backends: list[SimBackend] = []
    res = await run_trial(
        Config(), TrialSpec(mode, None, period_ms * 1e-3), tmp_path, backend_factory=capture(backends)
    )
    assert res.status == "completed"
    bench = backends[0].bench
    with open(Path(res.run_dir) / "cycles.csv") as f:
        rows = list(csv.DictReader(f))
    last_driven = max(i for i, r in enumerate(rows) if float(r["tau_sun_nm"]) or float(r["tau_ring_nm"]))
    host_cut_cycle = int(rows[last_driven + 1]["cycle"])
    env = plan_envelope(
        Controller(Config(), mode, None, period_ms * 1e-3).trajectory,
        Controller(Config(), mode, None, period_ms * 1e-3).allocator,
        period_ms * 1e-3,
    )
    armed_cycle = (int(rows[0]["cycle"]) + env.cutoff_after_cycles) % 256  # counted from the approach's cycle 0
    # The host cuts by the measured distance: at the planned cycle, or one earlier when the
    # planned cut-off instant falls on a SYNC (a tie, at 5 ms) and the link is a hair ahead.
    assert (armed_cycle - host_cut_cycle) % 256 in (0, 1)
    for ctl in (bench.sun, bench.ring):
        assert ctl.stats.arms == 1 and ctl.stats.arms_refused == 0 and ctl.stats.cutoffs == 1
        assert ctl.last_cutoff_cycle == armed_cycle
        assert ctl.stats.commands_cut > 0  # the host still sends (zero) after the cut-off
        assert ctl.armed_at_cycle is None  # the trial's DISABLE cleared the arm
    assert bench.sun.params.trial_speed_limit_rad_s == pytest.approx(env.speed_limit_sun_rad_s, abs=1e-9)
    assert bench.ring.params.trial_speed_limit_rad_s == pytest.approx(env.speed_limit_ring_rad_s, abs=1e-9)


def test_the_arm_leads_the_approach_by_50_ms_and_at_least_10_cycles() -> None:
    assert lead_cycles(1e-3) == 50 and lead_cycles(5e-3) == 10 and lead_cycles(0.5e-3) == 100


def _first_approach_cycle(res) -> int:  # type: ignore[no-untyped-def]
    with open(Path(res.run_dir) / "cycles.csv") as f:
        return int(next(csv.DictReader(f))["cycle"])


@pytest.mark.parametrize("cold_start", [False, True])
async def test_on_a_stepped_link_the_approach_starts_right_after_the_bring_up(tmp_path: Path, cold_start: bool) -> None:
    # Booted controllers (the default): a few cycles of bring-up and the stepped lead; a cold
    # start waits out the firmware's boot (50 ms) first. One arm each, no wrap of the counter.
    cfg = Config()
    cfg.sim.cold_start = cold_start
    backends: list[SimBackend] = []
    res = await run_trial(cfg, TrialSpec(Mode.SDA_SUN, None, 1e-3), tmp_path, backend_factory=capture(backends))
    assert res.status == "completed"
    first = _first_approach_cycle(res)
    boot_cycles = 50 if cold_start else 0
    assert boot_cycles + STEPPED_LEAD_CYCLES < first <= boot_cycles + STEPPED_LEAD_CYCLES + 8, first
    for ctl in (backends[0].bench.sun, backends[0].bench.ring):
        assert ctl.stats.arms == 1 and ctl.stats.cutoffs == 1


async def test_an_arm_confirmed_after_the_stepped_lead_is_armed_again_with_the_full_lead(tmp_path: Path) -> None:
    # ARM_REPLY 15 cycles late: the first attempt's 10-cycle lead has passed when it comes,
    # so the host arms again, now 50 cycles ahead, and the cut-off still falls where planned.
    class LateArmReplies(SimBackend):
        async def open(self) -> None:
            await super().open()
            wire = self.bench.faults.wire
            for node in (self.cfg.actuator.sun.node_id, self.cfg.actuator.ring.node_id):
                wire.delay_s[frame_id(FunctionCode.ARM_REPLY, node)] = 0.015

    backends: list[SimBackend] = []

    def factory(cfg: Config, mode: Mode) -> SimBackend:
        backends.append(LateArmReplies(cfg, mode))
        return backends[-1]

    res = await run_trial(Config(), TrialSpec(Mode.SDA_SUN, None, 1e-3), tmp_path, backend_factory=factory)
    assert res.status == "completed"
    bench = backends[0].bench
    env = plan_envelope(
        Controller(Config(), Mode.SDA_SUN, None, 1e-3).trajectory,
        Controller(Config(), Mode.SDA_SUN, None, 1e-3).allocator,
        1e-3,
    )
    first = _first_approach_cycle(res)
    for ctl in (bench.sun, bench.ring):
        assert ctl.stats.arms == 2 and ctl.stats.arms_refused == 0 and ctl.stats.cutoffs == 1
        assert ctl.last_cutoff_cycle == (first + env.cutoff_after_cycles) % 256
    # the second attempt began after the first one's late reply (15 cycles), and led by the full 50
    assert first > 15 + lead_cycles(1e-3), first


async def test_the_firmware_cut_off_makes_the_impact_passive_when_the_host_does_not_cut(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A host whose cut-off never comes keeps driving the link into the target (the
    # trajectory runs on at V past the contact). The armed cut-off zeroes it anyway.
    monkeypatch.setattr(TorqueCutoff, "update", lambda self, t_s, theta, omega: False)
    backends: list[SimBackend] = []
    res = await run_trial(Config(), TrialSpec(Mode.SDA_SUN, None, 1e-3), tmp_path, backend_factory=capture(backends))
    model = model_peak_force_n(Config(), Mode.SDA_SUN, 0.0, 0.4)[0]
    assert res.status == "completed"
    assert res.peak_force_n <= 1.15 * model, (res.peak_force_n, model)
    sun = backends[0].bench.sun
    assert sun.stats.cutoffs == 1 and sun.stats.commands_cut > 100  # the host's torques, refused
