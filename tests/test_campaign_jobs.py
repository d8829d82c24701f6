"""`dmadrive run all --jobs N`: lockstep trials in parallel processes write exactly what one
process writes (issue 9 item 5), and what cannot run in parallel is refused or said."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest

from dmadrive.config import Config
from dmadrive.errors import UserError
from dmadrive.experiments import ExperimentResult, TrialSpec
from dmadrive.experiments.campaign import run_campaign, serial_reason
from dmadrive.model import Mode

from .test_cli_bus import run_cli

SPECS = [
    TrialSpec(Mode.SDA_SUN, None, 0.001),
    TrialSpec(Mode.DMA, 0.2, 0.002),
    TrialSpec(Mode.SDA_RING, None, 0.005),
]


#: (jobs = 1 result, jobs = 2 result, progress calls of the jobs = 2 run: done, name, status)
Campaigns = tuple[ExperimentResult, ExperimentResult, list[tuple[int, str, str | None]]]


def short_config() -> Config:
    cfg = Config()
    # a shorter approach and record window keep it quick; the physics is the same
    cfg.bench.start_angle_rad = -0.35
    cfg.experiment.record_after_contact_s = 0.1
    return cfg


def _files(folder: Path) -> dict[str, bytes]:
    """Every file under the campaign folder, by path relative to it, with the folder's own
    path (which holds its wall-clock stamp) written out of the content."""
    stamp = folder.name.split("-", 1)[0]
    out = {}
    for f in sorted(folder.rglob("*")):
        if f.is_file():
            rel = str(f.relative_to(folder)).replace(stamp, "<stamp>")
            out[rel] = f.read_bytes().replace(str(folder).encode(), b"<campaign>").replace(stamp.encode(), b"<stamp>")
    return out


def _stamp(folder: Path) -> str:
    return folder.name.split("-", 1)[0]


def _mcap_device_view(path: Path) -> list[tuple[str, int, bytes]]:
    """A recording's messages without their wall-clock parts: (topic, log_time, data) in order."""
    from dmadrive.mcap_log import read_mcap

    content = read_mcap(path)
    assert content.complete, content.error
    topics = {cid: ch.topic for cid, ch in content.channels.items()}
    return [(topics[m.channel_id], m.log_time, m.data) for m in content.messages]


@pytest.fixture(scope="module")
def serial_and_parallel(tmp_path_factory: pytest.TempPathFactory) -> Campaigns:
    cfg = short_config()
    one = asyncio.run(run_campaign(cfg, tmp_path_factory.mktemp("jobs1"), specs=SPECS, jobs=1))
    seen: list[tuple[int, str, str | None]] = []
    two = asyncio.run(
        run_campaign(
            cfg,
            tmp_path_factory.mktemp("jobs2"),
            specs=SPECS,
            jobs=2,
            progress=lambda done, total, spec, trial: seen.append(
                (done, spec.name, None if trial is None else trial.status)
            ),
        )
    )
    return one, two, seen


def test_parallel_trials_give_the_same_figures_in_the_same_order(serial_and_parallel: Campaigns) -> None:
    one, two, _ = serial_and_parallel
    assert [t.status for t in one.trials] == ["completed"] * len(SPECS)
    assert [(t.mode, t.gamma, t.period_s) for t in two.trials] == [(t.mode, t.gamma, t.period_s) for t in one.trials]
    for a, b in zip(one.trials, two.trials, strict=True):
        da, db = a.as_dict(), b.as_dict()
        da.pop("run_dir"), db.pop("run_dir")
        assert json.dumps(da, sort_keys=True) == json.dumps(db, sort_keys=True)  # NaN-safe, exact floats


def test_parallel_run_folders_are_byte_identical_but_for_wall_clock_times(serial_and_parallel: Campaigns) -> None:
    one, two, _ = serial_and_parallel
    a, b = _files(one.run_dir), _files(two.run_dir)
    assert sorted(a) == sorted(b)
    trial_dirs = {Path(k).parts[0] for k in a if len(Path(k).parts) > 1}
    assert trial_dirs == {f"<stamp>-{s.name}" for s in SPECS}  # named by the campaign's stamp and the spec
    for rel in a:
        if rel.endswith("status.json"):  # started_at / updated_at are wall-clock times
            sa, sb = json.loads(a[rel]), json.loads(b[rel])
            assert (sa["status"], sa["reason"]) == (sb["status"], sb["reason"]), rel
        elif rel.endswith("trial.mcap"):  # publish_time and the start metadata are wall-clock times
            assert _mcap_device_view(one.run_dir / rel.replace("<stamp>", _stamp(one.run_dir))) == _mcap_device_view(
                two.run_dir / rel.replace("<stamp>", _stamp(two.run_dir))
            ), rel
        else:
            assert a[rel] == b[rel], rel
    assert any(rel.endswith("cycles.csv") and len(a[rel]) > 10_000 for rel in a)  # real content was compared


def test_progress_reports_each_trial_once_as_it_finishes(serial_and_parallel: Campaigns) -> None:
    _, _, seen = serial_and_parallel
    assert seen[0][0] == 0 and seen[0][2] is None  # the start, as with jobs = 1
    finished = seen[1:]
    assert [d for d, _, _ in finished] == list(range(1, len(SPECS) + 1))
    assert sorted(n for _, n, _ in finished) == sorted(s.name for s in SPECS)
    assert all(status == "completed" for _, _, status in finished)


def test_realtime_clock_and_hardware_run_one_trial_at_a_time(tmp_path: Path) -> None:
    cfg = short_config()
    assert serial_reason(cfg) is None
    cfg.sim.clock = "realtime"
    assert "realtime" in (serial_reason(cfg) or "")
    with pytest.raises(UserError, match="one at a time"):
        asyncio.run(run_campaign(cfg, tmp_path, specs=SPECS, jobs=2))
    assert not any(tmp_path.iterdir())  # refused before anything was written
    assert "hardware" in (serial_reason(Config(), "hardware") or "")


@pytest.mark.parametrize(
    "argv, text",
    [
        (("run", "all", "--jobs", "0"), "--jobs: must be >= 1, got 0"),
        (("run", "sda-sun", "--jobs", "2"), "--jobs: only for `dmadrive run all`"),
    ],
)
def test_bad_jobs_is_one_error_line_exit_2(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, argv: tuple[str, ...], text: str
) -> None:
    code, _out, err = run_cli(capsys, *argv, "--out", str(tmp_path))
    assert code == 2
    assert text in err and "Traceback" not in err
    assert not any(tmp_path.iterdir())


def test_cli_runs_realtime_one_trial_at_a_time_and_says_so(capsys: pytest.CaptureFixture[str]) -> None:
    from dmadrive.cli.run import Kind, _jobs

    cfg = short_config()
    assert _jobs(Kind.all, cfg, None, quiet=False) >= 1  # default: the core count
    assert _jobs(Kind.all, cfg, 3, quiet=False) == 3
    cfg.sim.clock = "realtime"
    assert _jobs(Kind.all, cfg, 3, quiet=False) == 1
    err = capsys.readouterr().err
    assert "--jobs 3 ignored, one trial at a time" in err and "realtime" in err
    cfg.sim.clock = "lockstep"
    cfg.backend.kind = "hardware"
    assert _jobs(Kind.all, cfg, None, quiet=False) == 1
