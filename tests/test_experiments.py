"""The experiments on the simulated bench in lockstep: the study's orderings, the model
agreement, passive impacts, determinism and safe, readable exits."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np
import pytest

from dmadrive.candump import read_candump
from dmadrive.config import Config
from dmadrive.experiments import TrialSpec, run_trial, run_trials
from dmadrive.model import Mode
from dmadrive.record import load_run


def fast_config() -> Config:
    cfg = Config()
    # A shorter approach and record window keep the tests quick; the physics is the same.
    cfg.bench.start_angle_rad = -0.35
    cfg.experiment.record_after_contact_s = 0.15
    return cfg


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, float | None, float], object]:
    out = tmp_path_factory.mktemp("campaign")
    specs = [
        TrialSpec(Mode.SDA_SUN, None, 0.001),
        TrialSpec(Mode.SDA_RING, None, 0.001),
        TrialSpec(Mode.DMA, 0.2, 0.001),
        TrialSpec(Mode.DMA, 0.5, 0.001),
        TrialSpec(Mode.DMA, 1.0, 0.001),
        TrialSpec(Mode.SDA_SUN, None, 0.002),
        TrialSpec(Mode.SDA_SUN, None, 0.005),
    ]
    result = asyncio.run(run_trials(fast_config(), "test-campaign", specs, out))
    assert (result.run_dir / "summary.json").exists()
    return {(t.mode, t.gamma, t.period_s): t for t in result.trials}


def test_every_trial_completes_with_a_run_folder(campaign) -> None:  # type: ignore[no-untyped-def]
    for t in campaign.values():
        assert t.status == "completed", t.reason
        run = load_run(t.run_dir)
        assert run["status"]["status"] == "completed"
        assert run["summary"]["peak_force_n"] == pytest.approx(t.peak_force_n)
        assert len(run["cycles"]["t_s"]) == t.cycles
        assert len(run["force"]["force_n"]) > 100
        frames = read_candump(Path(t.run_dir) / "can.log")
        syncs = [f for f in frames if f.arbitration_id == 0x010]
        assert len(syncs) >= t.cycles  # every cycle's SYNC is in the log


def test_dma_below_sda_sun_below_sda_ring(campaign) -> None:  # type: ignore[no-untyped-def]
    dma = campaign[("dma", 0.2, 0.001)].peak_force_n
    sun = campaign[("sda-sun", None, 0.001)].peak_force_n
    ring = campaign[("sda-ring", None, 0.001)].peak_force_n
    assert dma < sun < ring


def test_gamma_matters_only_through_friction(campaign) -> None:  # type: ignore[no-untyped-def]
    g02 = campaign[("dma", 0.2, 0.001)].peak_force_n
    g05 = campaign[("dma", 0.5, 0.001)].peak_force_n
    g10 = campaign[("dma", 1.0, 0.001)].peak_force_n
    assert abs(g05 - g02) / g02 <= 0.05
    assert g10 > g05  # toward γ = 1 the sun is held by its friction: toward SDA-ring


def test_each_trial_within_five_percent_of_the_model(campaign) -> None:  # type: ignore[no-untyped-def]
    """The bench (driver + simulated controllers + plant, passive from the cut-off) against
    dmadrive.model's passive collision at the measured contact speed. Issue 6 asks 10 %,
    the bench issue 5 %; lockstep meets the tighter one."""
    for t in campaign.values():
        assert abs(t.peak_force_n - t.model_peak_force_n) <= 0.05 * t.model_peak_force_n, t


def test_detection_delay_and_share_grow_with_the_period(campaign) -> None:  # type: ignore[no-untyped-def]
    trials = [campaign[("sda-sun", None, p)] for p in (0.001, 0.002, 0.005)]
    delays = [t.detection_delay_s for t in trials]
    shares = [t.share_of_peak_at_detection for t in trials]
    assert all(d > 0 for d in delays)
    assert delays[0] < delays[1] < delays[2]
    assert shares[0] < shares[1] < shares[2]


def test_the_impact_is_passive(campaign) -> None:  # type: ignore[no-untyped-def]
    """From the cut-off to the end of the trial (contact included) both torques are zero."""
    for t in campaign.values():
        run = load_run(t.run_dir)
        cyc = run["cycles"]
        contact = next(e for e in run["events"] if e["kind"] == "contact")["t_s"]
        tau = np.abs(cyc["tau_sun_nm"]) + np.abs(cyc["tau_ring_nm"])
        nonzero = np.flatnonzero(tau > 0)
        assert nonzero.size > 0  # the approach was driven
        last_driven = cyc["t_s"][nonzero[-1]]
        assert last_driven < contact
        assert np.all(tau[cyc["t_s"] >= last_driven + 1e-9] == 0)


def test_contact_speed_is_near_the_commanded_speed(campaign) -> None:  # type: ignore[no-untyped-def]
    for t in campaign.values():
        # The cut-off 2 mm before contact lets friction take a few percent off.
        assert 0.9 * 0.4 < t.contact_speed_m_s <= 0.4 + 1e-3


def test_lockstep_trial_is_deterministic(tmp_path: Path) -> None:
    cfg = fast_config()
    cfg.experiment.record_after_contact_s = 0.05
    spec = TrialSpec(Mode.DMA, 0.2, 0.001)
    a = asyncio.run(run_trial(cfg, spec, tmp_path / "a"))
    b = asyncio.run(run_trial(cfg, spec, tmp_path / "b"))
    fa = (Path(a.run_dir) / "force.csv").read_bytes()
    fb = (Path(b.run_dir) / "force.csv").read_bytes()
    assert fa == fb
    assert a.peak_force_n == b.peak_force_n


def test_soft_limit_aborts_and_the_folder_says_why(tmp_path: Path) -> None:
    cfg = fast_config()
    cfg.experiment.max_link_speed_rad_s = 0.5  # the approach needs ~1.2 rad/s
    res = asyncio.run(run_trial(cfg, TrialSpec(Mode.SDA_SUN, None, 0.001), tmp_path))
    assert res.status == "aborted"
    assert "soft limit" in (res.reason or "")
    status = json.loads((Path(res.run_dir) / "status.json").read_text())
    assert status["status"] == "aborted" and "link speed" in status["reason"]
    assert (Path(res.run_dir) / "cycles.csv").exists()


def test_cancellation_mid_trial_leaves_an_aborted_readable_folder(tmp_path: Path) -> None:
    cfg = fast_config()

    async def main() -> None:
        task = asyncio.create_task(run_trial(cfg, TrialSpec(Mode.SDA_SUN, None, 0.001), tmp_path))
        # Let it get into the approach, then interrupt it like Ctrl-C would.
        for _ in range(2000):
            await asyncio.sleep(0)
            runs = list(tmp_path.glob("*/cycles.csv"))
            if runs and runs[0].stat().st_size > 2000:
                break
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    asyncio.run(main())
    (folder,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    run = load_run(folder)
    assert run["status"]["status"] == "aborted"
    assert run["status"]["reason"] == "interrupted"
    assert len(run["cycles"]["t_s"]) > 0
