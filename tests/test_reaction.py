"""Reaction on detection (dmadrive/experiments/reaction.py and the trial loop): the drive
tracks through contact and lets go in the cycle the observer detects; the cut-off is before
contact; the peak rises with the period when the reaction is the detection."""

from __future__ import annotations

import asyncio
import csv
import json
import math
from pathlib import Path

import pytest

from dmadrive.config import load_config
from dmadrive.experiments import campaign_specs, sampling_rate_specs
from dmadrive.experiments.reaction import ReactionLatch, ZeroCommandWatch, reaction_for, reaction_report
from dmadrive.experiments.trial import TrialResult, TrialSpec, run_trial
from dmadrive.model import Mode


def _trial(tmp_path: Path, spec: TrialSpec, over: dict | None = None) -> TrialResult:
    return asyncio.run(run_trial(load_config(None, over or {}), spec, tmp_path))


def _cycles(result: TrialResult) -> list[dict[str, float]]:
    with open(Path(result.run_dir) / "cycles.csv", newline="") as fh:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(fh)]


# ---------------------------------------------------------------- pure parts
def test_the_latch_fires_on_detection_and_stays() -> None:
    latch = ReactionLatch("on-detection", backstop_after_contact_s=0.05)
    assert not latch.update(0.0, False, 1.0)
    assert latch.update(0.5, True, 1.0) and latch.cause == "detection" and latch.cut_at_s == 0.5
    assert latch.update(0.6, False, 1.0)


def test_the_latch_has_a_backstop_and_the_cutoff_never_fires_it() -> None:
    latch = ReactionLatch("on-detection", backstop_after_contact_s=0.05)
    assert not latch.update(1.049, False, 1.0)
    assert latch.update(1.05, False, 1.0) and latch.cause == "backstop"
    cut = ReactionLatch("cutoff", 0.05)
    assert not cut.update(9.0, True, 1.0)
    with pytest.raises(ValueError, match="reaction"):
        ReactionLatch("later", 0.05)  # type: ignore[arg-type]


def test_the_watch_ignores_start_up_zeros_and_unsent_frames() -> None:
    from dmadrive.actuator import CommandRecord

    w = ZeroCommandWatch()
    w.observe(CommandRecord(1, 0.0, 0.0, 0.0001, True))
    w.observe(None)
    assert w.sent_at_s is None
    w.observe(CommandRecord(2, 0.1, 0.0, 0.0011, True))
    w.observe(CommandRecord(3, 0.0, 0.0, 0.0021, False))  # python-can refused it: not on the wire
    w.observe(CommandRecord(4, 0.0, 0.0, 0.0031, True))
    w.observe(CommandRecord(5, 0.0, 0.0, 0.0041, True))
    assert (w.cycle, w.sent_at_s) == (4, 0.0031)


def test_the_watch_takes_the_zero_that_ended_the_drive_not_a_gap_in_it() -> None:
    # A cycle without fresh data commands zero mid-approach (real time, a loaded machine);
    # the drive goes on after it. The reaction is the zero that ended the drive.
    from dmadrive.actuator import CommandRecord

    w = ZeroCommandWatch()
    w.observe(CommandRecord(1, 0.2, 0.0, 0.001, True))
    w.observe(CommandRecord(2, 0.0, 0.0, 0.002, True))  # a gap in the drive
    w.observe(CommandRecord(3, 0.2, 0.1, 0.003, True))
    w.observe(CommandRecord(4, 0.0, 0.0, 0.004, True))  # the cut-off
    w.observe(CommandRecord(5, 0.0, 0.0, 0.005, True))
    w.observe(CommandRecord(6, 0.3, 0.0, 0.006, False))  # refused by python-can: never on the wire
    w.observe(CommandRecord(7, 0.0, 0.0, 0.007, True))
    assert (w.cycle, w.sent_at_s) == (4, 0.004)


def test_reaction_report_share_and_sign() -> None:
    import numpy as np

    t, f = np.array([0.0, 1.0, 2.0]), np.array([0.0, 50.0, 100.0])
    on = reaction_report("on-detection", "detection", 1.5, 0.5, t, f, 100.0)
    assert on.delay_s == pytest.approx(1.0) and on.share_of_peak_at_reaction == pytest.approx(0.75)
    cut = reaction_report("cutoff", "cutoff", 0.3, 0.5, t, f, 100.0)
    assert cut.delay_s == pytest.approx(-0.2) and cut.share_of_peak_at_reaction == 0.0
    assert math.isnan(reaction_report("cutoff", None, None, 0.5, t, f, 100.0).delay_s)


def test_defaults_per_experiment_and_the_config_override() -> None:
    assert {s.reaction for s in sampling_rate_specs()} == {"on-detection"}
    specs = campaign_specs()
    assert [s.reaction for s in specs].count("cutoff") == 7
    assert sorted({(s.mode, s.period_s) for s in specs if s.reaction == "on-detection"}) == sorted(
        {(m, p) for m in Mode for p in (0.001, 0.002, 0.005)}
    )
    assert len({s.name for s in specs}) == len(specs), "run folder names must differ"
    cfg = load_config(None, {"experiment": {"reaction": "cutoff"}})
    assert reaction_for(cfg, "on-detection") == "cutoff"
    assert reaction_for(load_config(None), "on-detection") == "on-detection"


# ---------------------------------------------------------------- trials
def test_on_detection_cuts_the_torque_in_the_cycle_after_detection(tmp_path: Path) -> None:
    r = _trial(tmp_path, TrialSpec(Mode.SDA_SUN, None, 0.002, reaction="on-detection"))
    assert r.status == "completed" and r.reaction == "on-detection" and r.reaction_cause == "detection"
    rows = _cycles(r)
    est = [row["estimate_n"] for row in rows]
    band = load_config(None).observer.band_n
    k = next(i for i, e in enumerate(est) if abs(e) > band)  # the detection cycle
    # The drive pushed through contact up to the detection (no cut-off before it) ...
    assert rows[k - 1]["tau_sun_nm"] != 0.0
    assert all(abs(row["tau_sun_nm"]) > 0.0 for row in rows[k - 3 : k])
    # ... and the command answering the detection cycle, and every one after, is zero.
    assert all(row["tau_sun_nm"] == 0.0 and row["tau_ring_nm"] == 0.0 for row in rows[k:])
    # On the wire: the first zero COMMAND after the pushing ones answers the detection
    # cycle's SYNC (so it is the torque held over the interval after detection) and left
    # before the next SYNC.
    events = [json.loads(line) for line in (Path(r.run_dir) / "events.jsonl").read_text().splitlines()]
    react = next(e for e in events if e["kind"] == "reaction")
    assert react["cycle"] == int(rows[k]["cycle"])
    assert rows[k]["t_s"] <= react["t_s"] < rows[k + 1]["t_s"]
    # The reported delay is contact → that command, so it equals the detection delay here
    # (the command leaves in the same cycle), within one period at most.
    assert 0.0 < r.reaction_delay_s <= r.detection_delay_s + r.period_s
    assert 0.0 < r.share_of_peak_at_reaction < 1.0


def test_the_cutoff_reacts_before_contact(tmp_path: Path) -> None:
    r = _trial(tmp_path, TrialSpec(Mode.SDA_SUN, None, 0.001, reaction="cutoff"))
    assert r.status == "completed" and r.reaction == "cutoff" and r.reaction_cause == "cutoff"
    assert r.reaction_delay_s < 0.0
    assert r.share_of_peak_at_reaction == 0.0


def test_a_blind_observer_meets_the_backstop(tmp_path: Path) -> None:
    over = {"observer": {"band_n": 1e6}, "experiment": {"reaction_backstop_s": 0.02}}
    r = _trial(tmp_path, TrialSpec(Mode.SDA_SUN, None, 0.001, reaction="on-detection"), over)
    assert r.status == "completed" and r.reaction_cause == "backstop"
    # planned contact + 20 ms, against the measured contact: within a few periods of 20 ms
    assert 0.01 < r.reaction_delay_s < 0.03


@pytest.mark.parametrize("mode", [Mode.SDA_SUN, Mode.DMA])
def test_the_peak_rises_with_the_period_when_the_reaction_is_the_detection(tmp_path: Path, mode: Mode) -> None:
    gamma = 0.2 if mode is Mode.DMA else None
    peaks, delays = [], []
    for period_s in (0.001, 0.002, 0.005):
        r = _trial(tmp_path, TrialSpec(mode, gamma, period_s, reaction="on-detection"))
        assert r.status == "completed" and r.reaction_cause == "detection"
        peaks.append(r.peak_force_n)
        delays.append(r.reaction_delay_s)
    assert peaks[0] < peaks[1] < peaks[2], peaks
    assert delays[0] < delays[1] < delays[2], delays


# ---------------------------------------------------------------- command line
def test_run_reaction_option_reaches_the_trial(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from dmadrive.cli import app

    res = CliRunner().invoke(
        app,
        [
            "run",
            "sda-sun",
            "--reaction",
            "on-detection",
            "--period-ms",
            "2",
            "--out",
            str(tmp_path),
            "--no-plots",
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    (trial,) = json.loads(res.stdout)["trials"]
    assert trial["reaction"] == "on-detection" and trial["reaction_cause"] == "detection"
    assert trial["reaction_delay_s"] > 0


def test_run_reaction_option_refuses_an_unknown_reaction(capsys: pytest.CaptureFixture[str]) -> None:
    from dmadrive.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["run", "sda-sun", "--reaction", "later"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: --reaction: must be cutoff or on-detection, got 'later'"]
