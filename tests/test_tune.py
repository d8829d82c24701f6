"""tune-observer (dmadrive/experiments/tune.py, dmadrive/cli/tune.py): free-motion runs on the
non-ideal bench, the study's rule for the pick, the config it writes, and trials using it."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dmadrive.cli import app
from dmadrive.config import TunedObserver, load_config
from dmadrive.experiments.trial import TrialSpec, run_trial
from dmadrive.experiments.tune import (
    CANDIDATE_TIME_CONSTANTS_CYCLES,
    free_motion_band_n,
    free_motion_runs,
    pick_observer,
    write_tuned,
)
from dmadrive.model import Mode


@pytest.fixture(scope="module")
def sda_sun_1ms(tmp_path_factory: pytest.TempPathFactory) -> list:
    cfg = load_config(None)
    out = tmp_path_factory.mktemp("free")
    return asyncio.run(free_motion_runs(cfg, 0.001, out, specs=[TrialSpec(Mode.SDA_SUN, None, 0.001)]))


def test_a_free_motion_run_never_touches_and_covers_the_approach(sda_sun_1ms: list) -> None:
    (run,) = sda_sun_1ms
    force = [float(x) for x in _column(Path(run.run_dir) / "force.csv", "force_n")]
    assert max(abs(f) for f in force) < 1.0, "the target was in reach"
    status = json.loads((Path(run.run_dir) / "status.json").read_text())
    # it ends with no contact, or on the soft angle limit just past where the target would be
    # (the link coasts on after the cut-off): either way after the tuning window
    assert status["reason"].startswith(("no contact", "soft limit: link angle"))
    assert run.t_s[-1] > run.window_end_s
    # the window runs past the planned contact: the cruise at the impact speed is in it
    speeds = [s.velocity_rad_s for s, t in zip(run.sun, run.t_s, strict=True) if t <= run.window_end_s]
    assert max(speeds) * (1 / 297) * 0.34 == pytest.approx(0.4, rel=0.05)


def test_the_pick_is_the_fastest_candidate_under_the_threshold(sda_sun_1ms: list) -> None:
    cfg = load_config(None)
    res = pick_observer(cfg, sda_sun_1ms)
    assert res.threshold_n == pytest.approx(8.0)
    assert res.time_constant_cycles is not None
    assert res.free_motion_band_n is not None and res.free_motion_band_n <= res.threshold_n
    faster = [tc for tc in CANDIDATE_TIME_CONSTANTS_CYCLES if tc < res.time_constant_cycles]
    assert all(res.bands_n[tc] > res.threshold_n for tc in faster)
    # On this bench the fastest observers do not stay quiet: its imperfections matter.
    assert faster, "the fastest candidate passed: the bench is as quiet as its model"
    # The same replay gives the same band (the observer is pure).
    assert free_motion_band_n(cfg, sda_sun_1ms[0], res.time_constant_cycles) == res.free_motion_band_n


def test_the_exact_bench_lets_a_faster_observer_through(tmp_path: Path, sda_sun_1ms: list) -> None:
    ideal = load_config(None, {"sim": {"ideal": True}})
    runs = asyncio.run(free_motion_runs(ideal, 0.001, tmp_path, specs=[TrialSpec(Mode.SDA_SUN, None, 0.001)]))
    exact = pick_observer(ideal, runs)
    real = pick_observer(load_config(None), sda_sun_1ms)
    assert exact.bands_n[1.0] < real.bands_n[1.0]
    assert exact.time_constant_cycles is not None and real.time_constant_cycles is not None
    assert exact.time_constant_cycles <= real.time_constant_cycles


def test_write_tuned_keeps_the_file_and_replaces_the_same_period(tmp_path: Path) -> None:
    path = tmp_path / "bench.toml"
    path.write_text(
        "# our bench\n[target]\nk_h_n_per_m = 20000.0  # the stiff spring\n\n"
        "[[observer.tuned]]\nperiod_ms = 1.0\ntime_constant_cycles = 9.0\nfree_motion_band_n = 1.0\n\n"
        "[[observer.tuned]]\nperiod_ms = 5.0\ntime_constant_cycles = 7.0\nfree_motion_band_n = 2.0\n",
        encoding="utf-8",
    )
    write_tuned(
        path,
        [
            TunedObserver(period_ms=1.0, time_constant_cycles=3.0, free_motion_band_n=6.0),
            TunedObserver(period_ms=2.0, time_constant_cycles=1.0, free_motion_band_n=7.0),
        ],
    )
    text = path.read_text(encoding="utf-8")
    assert "# our bench" in text and "# the stiff spring" in text
    cfg = load_config(path)
    assert cfg.target.k_h_n_per_m == 20000.0
    assert [(t.period_ms, t.time_constant_cycles) for t in cfg.observer.tuned] == [(1.0, 3.0), (2.0, 1.0), (5.0, 7.0)]
    assert cfg.observer.time_constant_for(1.0) == 3.0
    assert cfg.observer.time_constant_for(10.0) == cfg.observer.time_constant_cycles


def test_trials_use_the_tuned_observer_for_their_period(tmp_path: Path) -> None:
    spec = TrialSpec(Mode.SDA_SUN, None, 0.002, reaction="on-detection")
    slow = asyncio.run(run_trial(load_config(None), spec, tmp_path))
    fast_cfg = load_config(
        None, {"observer": {"tuned": [{"period_ms": 2.0, "time_constant_cycles": 1.0, "free_motion_band_n": 7.0}]}}
    )
    fast = asyncio.run(run_trial(fast_cfg, spec, tmp_path))
    assert json.loads((Path(fast.run_dir) / "config.json").read_text())["observer"]["tuned"][0]["period_ms"] == 2.0
    assert fast.detection_delay_s < slow.detection_delay_s


def test_cli_tunes_one_period_and_writes_the_config(tmp_path: Path) -> None:
    path = tmp_path / "tuned.toml"
    res = CliRunner().invoke(
        app,
        ["tune-observer", "--period-ms", "5", "--write-config", str(path), "--out", str(tmp_path / "runs"), "--json"],
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    (period,) = out["periods"]
    assert period["period_ms"] == 5.0 and period["free_motion_band_n"] <= period["threshold_n"]
    cfg = load_config(path)
    assert cfg.observer.time_constant_for(5.0) == period["time_constant_cycles"]


@pytest.mark.parametrize("args", [["--period-ms", "0"], ["--period-ms", "x"], ["--backend", "moon"]])
def test_cli_bad_input_is_one_line_and_exit_2(args: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    from dmadrive.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["tune-observer", *args])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "Traceback" not in err[0]


def _column(path: Path, name: str) -> list[str]:
    import csv

    with open(path, newline="") as fh:
        return [row[name] for row in csv.DictReader(fh)]


def _with_cycles(run, t_s, sun, ring, tau, cycle):  # a copy of a FreeRun with other cycles
    from dataclasses import replace

    return replace(run, t_s=t_s, sun=sun, ring=ring, tau=tau, cycle=cycle)


def test_a_lost_or_skipped_cycle_is_a_gap_to_the_replay_as_to_a_trial(sda_sun_1ms: list) -> None:
    """A cycle with a missing FEEDBACK (NaN in cycles.csv) or a skipped counter is a gap to the
    observer, as in a trial: the band stays what the clean run shows, not inf (every candidate
    refused) nor a momentum step read as a force."""
    import math

    from dmadrive.control import MotorMeasurement
    from dmadrive.observer import CollisionObserver

    cfg = load_config(None)
    (run,) = sda_sun_1ms
    tc = pick_observer(cfg, sda_sun_1ms).time_constant_cycles
    clean = free_motion_band_n(cfg, run, tc)
    assert run.cycle and len(run.cycle) == len(run.t_s)
    # in the acceleration, where the momentum changes every period
    k = 250
    assert run.t_s[k] < run.window_end_s
    nan = MotorMeasurement(math.nan, math.nan, math.nan)
    lost = _with_cycles(run, run.t_s, [*run.sun[:k], nan, *run.sun[k + 1 :]], run.ring, run.tau, run.cycle)
    assert lost.incomplete_in_window() == (1, run.window_rows())
    band_lost = free_motion_band_n(cfg, lost, tc)
    assert math.isfinite(band_lost) and band_lost == pytest.approx(clean, abs=0.5)
    cut = slice(k, k + 3)  # three cycles never recorded: the counter jumps

    def without(xs: list) -> list:
        return xs[: cut.start] + xs[cut.stop :]

    skipped = _with_cycles(
        run, without(run.t_s), without(run.sun), without(run.ring), without(run.tau), without(run.cycle)
    )
    # the three skipped cycles and the one after them, which the observer does not take
    assert skipped.incomplete_in_window() == (4, skipped.window_rows() + 3)
    band_skipped = free_motion_band_n(cfg, skipped, tc)
    assert band_skipped == pytest.approx(clean, abs=0.5)
    # ... where an update across the jump reads four periods' momentum change as one's
    obs = CollisionObserver(cfg, run.mode, run.period_s, band_n=cfg.observer.band_n, time_constant_cycles=tc)
    rows = skipped.window_rows()
    no_gap = max(
        abs(obs.update(t, s, r, *tau))
        for t, s, r, tau in zip(
            skipped.t_s[:rows], skipped.sun[:rows], skipped.ring[:rows], skipped.tau[:rows], strict=True
        )
    )
    assert no_gap > band_skipped + 1.0


def test_a_lost_first_sync_does_not_move_the_window(sda_sun_1ms: list) -> None:
    import math

    from dmadrive.control import MotorMeasurement

    (run,) = sda_sun_1ms
    nan = MotorMeasurement(math.nan, math.nan, math.nan)
    first_lost = _with_cycles(run, [math.nan, *run.t_s[1:]], [nan, *run.sun[1:]], run.ring, run.tau, run.cycle)
    assert first_lost.start_s() == pytest.approx(run.t_s[0], abs=1e-9)
    assert run.start_s() == run.t_s[0]
    assert first_lost.window_rows() == run.window_rows() < len(run.t_s)


def test_a_run_that_lost_many_cycles_is_not_tuned_on(tmp_path: Path) -> None:
    from dmadrive.experiments.tune import MAX_INCOMPLETE_FRACTION, FreeMotionError

    cfg = load_config(None)
    cfg.sim.faults.can_drop_rate = 0.02  # about 6 % of the cycles lose a SYNC or a FEEDBACK
    with pytest.raises(FreeMotionError, match=r"lost \d+ of its \d+ cycles") as info:
        asyncio.run(free_motion_runs(cfg, 0.001, tmp_path, specs=[TrialSpec(Mode.SDA_SUN, None, 0.001)]))
    lost, n = (int(x) for x in str(info.value).split("lost ")[1].split(" cycles")[0].split(" of its "))
    assert lost > MAX_INCOMPLETE_FRACTION * n
