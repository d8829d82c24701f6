"""`dmadrive predict`, `sweep` and `safe-speed` (issue 2 §4)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from dmadrive.cli import main
from dmadrive.model import ActuatorParams, LinkParams, TargetParams
from dmadrive.model.collision import closed_form_collision
from dmadrive.model.scenario import bench_case, run_case
from dmadrive.safety import body_region, permissible_speed_m_s


def run(capsys, *argv: str) -> tuple[int, str, str]:
    try:
        main(list(argv))
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    out = capsys.readouterr()
    return code, out.out, out.err


def run_json(capsys, *argv: str) -> dict:
    code, out, err = run(capsys, *argv, "--json")
    assert code == 0, err
    return json.loads(out)


def test_predict_json_keys_and_the_study_case(capsys) -> None:
    out = run_json(capsys, "predict", "--mass", "12")
    for key in ("peak_force_n", "time_to_peak_s", "robot_mass_kg", "limit_n", "within_limit"):
        assert key in out
    assert out["peak_force_n"] == pytest.approx(500.0, rel=0.05)
    assert out["robot_mass_kg"] == 12.0
    assert out["limit_n"] is None and out["within_limit"] is None
    assert out["gravity"] is True and out["model"] == "simulation"


def test_predict_with_a_body_region(capsys) -> None:
    out = run_json(capsys, "predict", "--mass", "12", "--body-region", "hand")
    assert out["limit_n"] == 280.0 and out["within_limit"] is False
    low = run_json(capsys, "predict", "--mass", "5", "--speed", "0.1", "--body-region", "back")
    assert low["within_limit"] is True


def test_predict_closed_form_is_the_closed_form(capsys) -> None:
    out = run_json(capsys, "predict", "--mass", "5", "--model", "closed-form", "--k-h", "10000")
    ref = closed_form_collision(5.0, TargetParams(k_h=10_000.0), 0.5, gravity=True)
    assert out["peak_force_n"] == pytest.approx(ref.peak_force_n)
    assert out["time_to_peak_s"] == pytest.approx(ref.time_to_peak_s)


def test_predict_modes(capsys) -> None:
    dma = run_json(capsys, "predict", "--mode", "dma")
    sun = run_json(capsys, "predict", "--mode", "sda-sun")
    ring = run_json(capsys, "predict", "--mode", "sda-ring")
    assert dma["gravity"] is False and dma["gamma"] == pytest.approx(0.2663, abs=1e-3)
    # MODEL.md §4: the DMA gives a lower peak than either SDA mode, SDA-sun lower than SDA-ring
    assert dma["peak_force_n"] < sun["peak_force_n"] < ring["peak_force_n"]
    assert sun["tip_damping_n_s_per_m"] == pytest.approx(57.2, abs=0.1)
    free = run_json(capsys, "predict", "--mode", "sda-sun", "--no-friction")
    assert free["tip_coulomb_n"] == 0.0 and free["peak_force_n"] > sun["peak_force_n"]


def test_bench_modes_simulate_the_two_dof_model(capsys) -> None:
    low = run_json(capsys, "predict", "--mode", "dma", "--gamma", "0.1")
    high = run_json(capsys, "predict", "--mode", "dma", "--gamma", "1")
    assert "2-DOF" in low["dynamics"]
    # MODEL.md §4: γ acts through friction, the peak rises toward γ = 1 (sun held by friction)
    assert high["peak_force_n"] > 1.03 * low["peak_force_n"]
    # a locked drive train leaves one degree of freedom: the 1-DOF reduction is exact
    sun = run_json(capsys, "predict", "--mode", "sda-sun")
    ref = run_case(bench_case(ActuatorParams(), LinkParams(), "sda-sun"), TargetParams(k_h=50_000.0), 0.5)
    assert sun["peak_force_n"] == pytest.approx(ref.peak_force_n, rel=1e-6)
    # the 2-DOF model has no padding: a padded bench case falls back to the reduction
    padded = run_json(capsys, "predict", "--mode", "dma", "--padding", "100000")
    assert "1-DOF" in padded["dynamics"]
    assert "one mass" in run_json(capsys, "predict", "--mode", "dma", "--model", "closed-form")["dynamics"]


def test_bench_gravity_weighs_the_payload_only(capsys) -> None:
    level = run_json(capsys, "predict", "--mode", "sda-sun", "--payload", "2")
    down = run_json(capsys, "predict", "--mode", "sda-sun", "--payload", "2", "--gravity")
    cf_down = run_json(capsys, "predict", "--mode", "sda-sun", "--payload", "2", "--gravity", "--model", "closed-form")
    assert down["peak_force_n"] > level["peak_force_n"]
    # 2 kg of weight on a 16.9 kg effective mass, not 16.9 kg of weight
    assert down["peak_force_n"] < level["peak_force_n"] + 2 * 2 * 9.81
    assert cf_down["peak_force_n"] == pytest.approx(down["peak_force_n"], rel=0.05)


def test_predict_plain_sda(capsys) -> None:
    out = run_json(capsys, "predict", "--mode", "sda", "--motor-inertia", "2e-5", "--gear-ratio", "100")
    assert out["robot_mass_kg"] == pytest.approx((0.087 + 2e-5 * 100**2) / 0.34**2)
    assert out["tip_coulomb_n"] == 0.0  # no friction unless given
    rough = run_json(capsys, "predict", "--mode", "sda", "--motor-coulomb", "0.02")
    assert rough["tip_coulomb_n"] == pytest.approx(0.02 * 297 / 0.34)


def test_predict_padding_and_gravity_switch(capsys) -> None:
    bare = run_json(capsys, "predict", "--mass", "12")
    padded = run_json(capsys, "predict", "--mass", "12", "--padding", "20000")
    level = run_json(capsys, "predict", "--mass", "12", "--no-gravity")
    assert padded["peak_force_n"] < bare["peak_force_n"]
    assert padded["padding"] == {"k_r_n_per_m": 20000.0, "c_r_n_s_per_m": None}
    assert level["gravity"] is False and level["peak_force_n"] < bare["peak_force_n"]


def test_predict_human_output(capsys) -> None:
    code, out, _ = run(capsys, "predict", "--mass", "5", "--body-region", "chest")
    assert code == 0
    assert "m_r = 5.00 kg" in out and "peak" in out and "ms after first contact" in out
    assert "280 N (chest, transient)" in out


def test_predict_reads_the_target_from_a_config(capsys, tmp_path: Path) -> None:
    f = tmp_path / "bench.toml"
    f.write_text("[target]\nk_h_n_per_m = 20000\n")
    out = run_json(capsys, "predict", "--mass", "5", "--config", str(f))
    assert out["target"]["k_h_n_per_m"] == 20000.0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["predict", "--mass", "-1"], "--mass: must be > 0"),
        (["predict", "--k-h", "0"], "--k-h: must be > 0"),
        (["predict", "--gamma", "1.5"], "--gamma: must be within [0, 1]"),
        (["predict", "--mass", "5", "--mode", "dma"], "--mass and --mode"),
        (["predict", "--mode", "dual"], "--mode: must be one of"),
        (["predict", "--mass", "5", "--payload", "1"], "--payload"),
        (["predict", "--mode", "sda-sun", "--gamma", "0.3"], "--gamma: applies to --mode dma only"),
        (["predict", "--body-region", "knee"], "valid: skull, face"),
        (["predict", "--model", "fem"], "--model: must be one of"),
        (["predict", "--speed", "0"], "--speed: must be > 0"),
        (["sweep", "--mass", "5,-2"], "--mass: must be > 0"),
        (["sweep", "--k-h", "1e4,x"], "--k-h: not a number"),
        (["safe-speed", "--mass", "0", "--body-region", "hand"], "--mass: must be > 0"),
    ],
)
def test_bad_input_exits_2_with_one_line(capsys, argv: list[str], message: str) -> None:
    code, _out, err = run(capsys, *argv)
    assert code == 2
    assert message in err
    assert err.count("\n") == 1 and err.startswith("error: ")


def test_the_entry_point_exits_2_without_a_traceback(tmp_path: Path) -> None:
    entry = "from dmadrive.cli import main; main()"  # what the console script runs
    p = subprocess.run(
        [sys.executable, "-c", entry, "predict", "--mass", "-1"], capture_output=True, text=True, cwd=tmp_path
    )
    assert p.returncode == 2
    assert p.stderr.strip() == "error: --mass: must be > 0, got -1.0"


def test_sweep_json_rows_and_mae(capsys) -> None:
    out = run_json(capsys, "sweep", "--mass", "5,20", "--k-h", "10000,150000", "--speed", "0.5")
    assert len(out["rows"]) == 4
    row = out["rows"][0]
    assert {"robot_mass_kg", "k_h_n_per_m", "speed_m_s", "closed_form", "simulation"} <= set(row)
    for model in ("closed_form", "simulation"):
        assert {"peak_force_n", "time_to_peak_s"} <= set(row[model])
    diffs = [abs(r["closed_form"]["peak_force_n"] / r["simulation"]["peak_force_n"] - 1) * 100 for r in out["rows"]]
    assert out["mae_force_pct"] == pytest.approx(sum(diffs) / 4)
    assert 0 < out["mae_force_pct"] < 5 and out["mae_time_pct"] > 0


def test_sweep_adaptive_agrees_with_the_vectorised(capsys) -> None:
    fast = run_json(capsys, "sweep", "--mass", "12", "--k-h", "50000", "--speed", "0.5")
    slow = run_json(capsys, "sweep", "--mass", "12", "--k-h", "50000", "--speed", "0.5", "--adaptive")
    a, b = fast["rows"][0]["simulation"], slow["rows"][0]["simulation"]
    assert a["peak_force_n"] == pytest.approx(b["peak_force_n"], rel=1e-5)


def test_sweep_of_a_mode(capsys) -> None:
    out = run_json(capsys, "sweep", "--mode", "sda-ring", "--k-h", "10000,50000", "--speed", "0.3")
    assert {r["mode"] for r in out["rows"]} == {"sda-ring"} and out["gravity"] is False
    assert out["rows"][0]["robot_mass_kg"] == pytest.approx(39.65, abs=0.01)


def test_sweep_csv_plot_and_table(capsys, tmp_path: Path) -> None:
    csv_file, png = tmp_path / "s.csv", tmp_path / "s.png"
    code, out, _ = run(
        capsys,
        "sweep",
        "--mass",
        "5,12",
        "--k-h",
        "50000",
        "--speed",
        "0.2,0.5",
        "--csv",
        str(csv_file),
        "--plot",
        str(png),
    )
    assert code == 0
    assert "F closed" in out and "mean |ΔF|" in out
    rows = list(csv.DictReader(csv_file.open()))
    assert len(rows) == 4 and float(rows[0]["simulation_peak_force_n"]) > 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_safe_speed(capsys) -> None:
    out = run_json(capsys, "safe-speed", "--mass", "5", "--body-region", "hand")
    assert out["iso_speed_m_s"] == pytest.approx(permissible_speed_m_s(body_region("hand"), 5.0))
    assert out["limit_n"] == 280.0
    assert out["target"]["k_h_n_per_m"] == 75_000.0
    assert 0 < out["simulated_speed_m_s"] < out["iso_speed_m_s"]
    code, text, _ = run(capsys, "safe-speed", "--mass", "5", "--body-region", "hand")
    assert code == 0 and "ISO" in text and "simulated" in text
