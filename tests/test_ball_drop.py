"""The drop test on the simulated bench, and `dmadrive identify` on its trace (issue 13 §1, §2, §4).

The simulated bench's target is set to values other than the defaults, so that getting
them back from the trace (through the PRMS frames, the reader and the run folder) shows
the fit reads the bench, not its own defaults.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from dmadrive.config import load_config
from dmadrive.experiments.ball_drop import DropSpec, run_ball_drop
from dmadrive.model.identify import DropSetup, FitOptions, identify_drop
from dmadrive.record import load_run

from .test_cli_bus import run_cli

BENCH_TARGET = {"k_h_n_per_m": 10_000.0, "k_d_n_per_m": 260_000.0, "c_d_n_s_per_m": 48.0, "m_h_kg": 0.43}
QUICK = ["--popsize", "6", "--maxiter", "30"]


async def test_a_simulated_drop_fitted_by_identify_gives_back_the_bench_target(tmp_path: Path) -> None:
    cfg = load_config(None, {"target": BENCH_TARGET})
    result = await run_ball_drop(cfg, DropSpec(5.0, 0.5), tmp_path, noise_n=0.3)
    assert result.status == "completed"
    assert result.prms["crc_errors"] == 0 and result.prms["lost"] == 0
    run = load_run(result.run_dir)
    assert run["status"]["status"] == "completed"
    assert set(run["trace"]) == {"t_s", "force_n"} and set(run["force"]) >= {"t_s", "force_n", "seq"}
    # the recorded peak is the model's for this target (the bench is that model, at the wire)
    assert result.peak_force_n == pytest.approx(result.model_peak_force_n, rel=0.01)
    t, f = run["trace"]["t_s"], run["trace"]["force_n"]
    fit = identify_drop(t, f, DropSetup(5.0, 0.5, 10_000.0), options=FitOptions(popsize=6, maxiter=30))
    assert fit.k_d_n_per_m == pytest.approx(BENCH_TARGET["k_d_n_per_m"], rel=0.10)
    assert fit.m_h_kg == pytest.approx(BENCH_TARGET["m_h_kg"], rel=0.10)
    assert fit.c_d_n_s_per_m == pytest.approx(BENCH_TARGET["c_d_n_s_per_m"], rel=0.35)
    # and much closer than the tolerance: noise 0.3 N on a 160 N pulse
    assert fit.k_d_n_per_m == pytest.approx(BENCH_TARGET["k_d_n_per_m"], rel=0.03)
    assert fit.contact_time_s == pytest.approx(result.truth["contact_time_s"], abs=0.2e-3)


async def test_a_drop_on_the_real_time_bench_records_the_same_pulse(tmp_path: Path) -> None:
    lock = await run_ball_drop(load_config(None, {"target": BENCH_TARGET}), DropSpec(5.0, 0.5), tmp_path)
    cfg = load_config(None, {"target": BENCH_TARGET, "sim": {"clock": "realtime"}})
    real = await run_ball_drop(cfg, DropSpec(5.0, 0.5), tmp_path)
    assert real.status == "completed"
    assert real.peak_force_n == pytest.approx(lock.peak_force_n, abs=0.02)  # the same samples: a count is 0.01 N
    assert real.time_to_peak_s == pytest.approx(lock.time_to_peak_s, abs=1e-3)


async def test_no_contact_is_an_aborted_drop_with_its_reason(tmp_path: Path) -> None:
    # as on hardware when nothing is dropped in time: the mass arrives 71 ms after the start
    cfg = load_config(None, {"target": BENCH_TARGET})
    result = await run_ball_drop(cfg, DropSpec(5.0, 0.5, timeout_s=0.03), tmp_path)
    assert result.status == "aborted" and "no contact" in result.reason
    assert load_run(result.run_dir)["status"]["status"] == "aborted"


def test_cli_run_ball_drop_then_identify_writes_the_target_config(capsys, tmp_path: Path) -> None:
    bench = tmp_path / "bench.toml"
    bench.write_text("[target]\n" + "".join(f"{k} = {v}\n" for k, v in BENCH_TARGET.items()), encoding="utf-8")
    code, out, err = run_cli(
        capsys,
        "run",
        "ball-drop",
        "--mass",
        "12",
        "--height",
        "0.0127",
        "--config",
        str(bench),
        "--out",
        str(tmp_path / "runs"),
        "--json",
    )
    assert code == 0, err
    drop = json.loads(out)
    assert drop["status"] == "completed" and Path(drop["plots"][0]).is_file()
    target_toml = tmp_path / "fitted.toml"
    # an existing config keeps its other sections, and its comments
    target_toml.write_text("# the lab's bench\n[sim]\nseed = 7  # fixed for the report\n", encoding="utf-8")
    plot = tmp_path / "fit.png"
    code, out, err = run_cli(
        capsys, "identify", drop["run_dir"], *QUICK, "--plot", str(plot), "--write-config", str(target_toml), "--json"
    )
    assert code == 0, err
    fit = json.loads(out)
    for key in (
        "k_d_n_per_m",
        "c_d_n_s_per_m",
        "m_h_kg",
        "contact_time_s",
        "rms_error_n",
        "k_d_sigma_n_per_m",
        "c_d_sigma_n_s_per_m",
        "m_h_sigma_kg",
        "contact_time_sigma_s",
        "fit_time_s",
    ):
        assert key in fit
    assert fit["mass_kg"] == 12.0 and fit["k_h_n_per_m"] == 10_000.0  # read from the run folder
    assert fit["k_d_n_per_m"] == pytest.approx(BENCH_TARGET["k_d_n_per_m"], rel=0.10)
    assert fit["m_h_kg"] == pytest.approx(BENCH_TARGET["m_h_kg"], rel=0.10)
    assert fit["c_d_n_s_per_m"] == pytest.approx(BENCH_TARGET["c_d_n_s_per_m"], rel=0.35)
    assert plot.is_file() and plot.stat().st_size > 10_000
    written = load_config(target_toml)
    assert written.sim.seed == 7
    assert written.target.k_d_n_per_m == pytest.approx(fit["k_d_n_per_m"], rel=1e-6)
    assert written.target.m_h_kg == pytest.approx(fit["m_h_kg"], rel=1e-4)
    text = target_toml.read_text()
    assert tomllib.loads(text)["target"]["k_h_n_per_m"] == 10_000.0
    assert "# the lab's bench" in text and "# fixed for the report" in text


def test_cli_identify_refuses_bad_traces_with_one_line(capsys, tmp_path: Path) -> None:
    t = np.arange(0.0, 0.3, 0.0005)
    flat = tmp_path / "flat.csv"
    flat.write_text("t_s,force_n\n" + "".join(f"{a:.4f},{b:.3f}\n" for a, b in zip(t, np.sin(t), strict=True)))
    cases = [
        (["identify", str(flat), "--mass", "5", "--speed", "0.5", "--k-h", "10000"], "no contact"),
        (["identify", str(tmp_path / "nothing.csv"), "--mass", "5", "--speed", "0.5", "--k-h", "1e4"], "no such file"),
        (["identify", str(flat), "--speed", "0.5", "--k-h", "10000"], "--mass: required"),
        (["identify", str(flat), "--mass", "5", "--speed", "0.5", "--height", "1", "--k-h", "1e4"], "one of them"),
        (["identify", str(flat), "--mass", "5", "--speed", "-1", "--k-h", "1e4"], "--speed: must be > 0"),
    ]
    wrong = tmp_path / "wrong.csv"
    wrong.write_text("time,force\n0,1\n")
    cases.append(
        (["identify", str(wrong), "--mass", "5", "--speed", "0.5", "--k-h", "1e4"], "needs columns t_s and force_n")
    )
    for argv, message in cases:
        code, out, err = run_cli(capsys, *argv)
        assert code == 2, (argv, out, err)
        assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    code, out, err = run_cli(capsys, "run", "ball-drop", "--mass", "5")
    assert code == 2 and "--height" in err
    code, out, err = run_cli(capsys, "run", "sda-sun", "--mass", "5")
    assert code == 2 and "only for `dmadrive run ball-drop`" in err
