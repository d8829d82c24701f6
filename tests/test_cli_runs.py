"""`dmadrive runs list|show|compare|recover|export` on real run folders (issue 12 §2)."""

from __future__ import annotations

import asyncio
import json
import sys
from pathlib import Path

import pytest

from dmadrive.cli import main
from dmadrive.config import Config
from dmadrive.experiments import TrialSpec, run_trials
from dmadrive.model import Mode


def run(capsys, *argv: str) -> tuple[int, str, str]:  # type: ignore[no-untyped-def]
    try:
        main(list(argv))
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = Config()
    cfg.bench.start_angle_rad = -0.35
    cfg.experiment.record_after_contact_s = 0.08
    out = tmp_path_factory.mktemp("runs")
    specs = [TrialSpec(Mode.SDA_SUN, None, 0.001), TrialSpec(Mode.DMA, 0.2, 0.002)]
    asyncio.run(run_trials(cfg, "pair", specs, out))
    return out


def test_list_json_has_one_row_per_trial_with_its_figures(capsys, out_dir: Path) -> None:  # type: ignore[no-untyped-def]
    code, out, err = run(capsys, "runs", "list", "--out", str(out_dir), "--json")
    assert code == 0, err
    rows = json.loads(out)["runs"]
    assert [(r["mode"], r["period_ms"]) for r in rows] == [("sda-sun", 1.0), ("dma", 2.0)]
    assert rows[1]["gamma"] == pytest.approx(0.2)
    for r in rows:
        assert r["status"] == "completed" and r["experiment"] == "pair"
        assert r["peak_force_n"] > 50 and 0 < r["detection_delay_s"] < 0.05
    code, out, _ = run(capsys, "runs", "list", "--out", str(out_dir))
    assert code == 0 and "sda-sun" in out and "completed" in out


def test_show_gives_summary_beside_the_model_and_the_recording(capsys, out_dir: Path) -> None:  # type: ignore[no-untyped-def]
    code, out, _ = run(capsys, "runs", "list", "--out", str(out_dir), "--json")
    name = json.loads(out)["runs"][0]["run"]
    code, out, err = run(capsys, "runs", "show", name, "--out", str(out_dir), "--json")
    assert code == 0, err
    info = json.loads(out)
    assert info["model"]["peak_force_n"] > 0 and abs(info["model"]["peak_error"]) < 0.05
    assert info["mcap"]["complete"] is True and info["mcap"]["channels"]["/sun/feedback"] > 0
    code, out, _ = run(capsys, "runs", "show", name, "--out", str(out_dir))
    assert code == 0 and "model" in out and "whole" in out


def test_compare_sets_trials_side_by_side(capsys, out_dir: Path) -> None:  # type: ignore[no-untyped-def]
    experiment = next(p for p in out_dir.iterdir() if p.is_dir())
    code, out, err = run(capsys, "runs", "compare", str(experiment), "--json")
    assert code == 0, err
    rows = json.loads(out)["runs"]
    assert len(rows) == 2 and all(r["time_to_peak_s"] > 0 for r in rows)


def test_unknown_run_is_one_line_and_exit_2(capsys, out_dir: Path) -> None:  # type: ignore[no-untyped-def]
    code, _, err = run(capsys, "runs", "show", "no-such-run", "--out", str(out_dir))
    assert code == 2 and err.strip().count("\n") == 0 and "no-such-run" in err
    code, _, err = run(capsys, "runs", "list", "--out", str(out_dir / "missing"))
    assert code == 2 and "no such folder" in err
    code, _, err = run(capsys, "runs", "export", str(out_dir))
    assert code == 2 and "--parquet" in err


def test_export_parquet_one_file_per_channel(capsys, out_dir: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    pd = pytest.importorskip("pandas", reason="the [export] extra (pandas, pyarrow) is not installed")
    pytest.importorskip("pyarrow", reason="the [export] extra (pandas, pyarrow) is not installed")
    code, out, _ = run(capsys, "runs", "list", "--out", str(out_dir), "--json")
    trial = json.loads(out)["runs"][0]["path"]
    code, out, err = run(capsys, "runs", "export", trial, "--parquet", "--dest", str(tmp_path), "--json")
    assert code == 0, err
    files = {f["table"]: f for f in json.loads(out)["files"]}
    assert {"sun_feedback", "ring_feedback", "command", "can_rx", "can_tx", "prms_force", "events"} <= set(files)
    df = pd.read_parquet(files["sun_feedback"]["path"])
    assert len(df) == files["sun_feedback"]["rows"] > 0 and "velocity_rad_s" in df.columns


def test_export_without_pandas_says_what_to_install(capsys, out_dir: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas now raises ImportError
    code, out, _ = run(capsys, "runs", "list", "--out", str(out_dir), "--json")
    trial = json.loads(out)["runs"][0]["path"]
    code, _, err = run(capsys, "runs", "export", trial, "--parquet")
    assert code == 2 and "dmadrive[export]" in err and "Traceback" not in err
