"""The command line's exit-code policy (README, "Exit codes"), its one-line errors (JSON
with --json), and the rough edges of issue 14: --out, usage errors, help text, config show
round-trip, the campaign folder's status.json, repeats, a config that names a bus.

In-process through :func:`dmadrive.cli.common.run_cli` (what the console script runs),
so each case costs no interpreter start-up; the signal paths are in test_cli_signals.py.
"""

from __future__ import annotations

import json
import socket
from pathlib import Path
from types import SimpleNamespace

import pytest
import typer.main

from dmadrive.cli import app
from dmadrive.cli.common import run_cli
from dmadrive.cli.config_cmd import config_toml
from dmadrive.config import Config, load_config


def cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = run_cli(app, list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(out: str, err: str) -> str:
    """The error of a human-output run: exactly one line on stderr, nothing on stdout."""
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert out == ""
    return lines[0]


def json_error(out: str) -> dict:  # type: ignore[type-arg]
    data = json.loads(out)
    assert set(data) >= {"error", "field"} and "\n" not in data["error"]
    return data


def _commands(group, prefix=()):  # type: ignore[no-untyped-def]
    for name, cmd in getattr(group, "commands", {}).items():
        if getattr(cmd, "commands", None):
            yield from _commands(cmd, (*prefix, name))
        else:
            yield (*prefix, name), cmd


def test_every_command_goes_through_the_policy() -> None:
    cmds = dict(_commands(typer.main.get_command(app)))
    assert {
        ("run",),
        ("timing",),
        ("bus", "scan"),
        ("prms", "stream"),
        ("sim", "serve"),
        ("config", "show"),
        ("predict",),
    } <= set(cmds)
    unwrapped = [" ".join(k) for k, c in cmds.items() if not getattr(c.callback, "dmadrive_policy", False)]
    assert not unwrapped, f"commands without the exit-code policy: {unwrapped}"


BAD_INPUT = [
    (["run", "sda-sun", "--no-such-option"], "--no-such-option", None),
    (["run", "sda-sun", "--repeats", "0"], "--repeats", "--repeats"),
    (["run", "warp-drive"], "warp-drive", None),
    (["run", "sda-sun", "--out", "/proc/nope"], "--out", "--out"),
    (["run", "sda-sun", "--speed", "-1"], "experiment.speed_m_s", "experiment.speed_m_s"),
    (["run", "sda-sun", "--clock", "sundial"], "--clock", "--clock"),
    (["run", "sda-sun", "--gamma", "0.3"], "--gamma", "--gamma"),
    (["timing", "--rate", "10"], "--rate", "--rate"),
    (["bus", "scan", "--interface", "no-such-interface"], "no-such-interface", None),
    (["bus", "scan", "--listen", "0"], "--listen", "--listen"),
    (["prms", "stream", "--duration", "0"], "--duration", "--duration"),
    (["sim", "serve", "--clock", "warp"], "--clock", "--clock"),
    (["config", "show", "--config", "/no/such/file.toml"], "not found", None),
    (["predict", "--speed", "-1"], "--speed", "--speed"),
]


@pytest.mark.parametrize(("argv", "needle", "field"), BAD_INPUT, ids=[" ".join(a) for a, _, _ in BAD_INPUT])
def test_bad_input_is_one_line_and_exit_2(
    capsys: pytest.CaptureFixture[str], argv: list[str], needle: str, field: str | None
) -> None:
    code, out, err = cli(capsys, *argv)
    assert code == 2
    assert needle in one_line_error(out, err)
    code, out, err = cli(capsys, *argv, "--json")
    assert code == 2
    data = json_error(out)
    assert needle in data["error"]
    if field is not None:
        assert data["field"] == field
    assert "Traceback" not in err


def test_no_command_prints_the_help_whole(capsys: pytest.CaptureFixture[str]) -> None:
    code, _out, err = cli(capsys)
    assert code == 2 and "Usage: dmadrive" in err and "run " in err and not err.startswith("error:")


def test_out_naming_a_file_is_refused(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    f = tmp_path / "a-file"
    f.write_text("")
    code, out, err = cli(capsys, "run", "sda-sun", "--out", str(f))
    assert code == 2 and "is a file" in one_line_error(out, err)


def test_a_config_with_several_problems_is_still_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    f = tmp_path / "bad.toml"
    f.write_text("[bench]\nlink_length_m = -0.3\npayload_kg = -1\n")
    code, out, err = cli(capsys, "run", "sda-sun", "--config", str(f))
    line = one_line_error(out, err)
    assert code == 2 and "bench.link_length_m" in line and "bench.payload_kg" in line


def test_a_start_up_error_is_exit_2_in_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    # The ring controller never speaks: the actuator cannot start (an ActuatorError).
    f = tmp_path / "silent.toml"
    f.write_text('[sim.faults]\nsilent = "ring"\nsilent_at_s = 0.0\n')
    code, out, _err = cli(capsys, "run", "sda-sun", "--config", str(f), "--out", str(tmp_path), "--json")
    assert code == 2
    assert "ring" in json_error(out)["error"]


def test_an_aborted_trial_is_exit_1_and_the_campaign_folder_says_so(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    f = tmp_path / "slow.toml"
    f.write_text("[experiment]\nmax_link_speed_rad_s = 0.5\n")  # the approach needs ~1.2 rad/s
    code, out, _ = cli(capsys, "run", "sda-sun", "--config", str(f), "--out", str(tmp_path), "--json", "--no-plots")
    assert code == 1
    data = json.loads(out)
    assert data["status"] == "aborted" and data["trials"][0]["status"] == "aborted"
    status = json.loads((Path(data["run_dir"]) / "status.json").read_text())
    assert status["status"] == "aborted" and "1 of 1 trials not completed" in status["reason"]
    assert status["trials_by_status"] == {"aborted": 1}


def test_completed_repeats_are_exit_0_with_their_own_seeds_and_a_spread(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    code, out, err = cli(capsys, "run", "sda-sun", "--repeats", "2", "--out", str(tmp_path), "--no-plots")
    assert code == 0, err
    assert "over repeats (mean ± sd)" in out and "2 of 2" in out
    # Progress, one line per finished trial, since stderr is not a terminal here.
    assert [line.split(":")[0] for line in err.splitlines()] == ["[1/2] sda-sun-T1ms-r0", "[2/2] sda-sun-T1ms-r1"]
    (folder,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert json.loads((folder / "status.json").read_text())["status"] == "completed"
    seeds = sorted(json.loads((t / "config.json").read_text())["sim"]["seed"] for t in folder.iterdir() if t.is_dir())
    assert seeds == [0, 1]


def test_a_config_that_names_a_bus_is_not_silently_run_on_the_sim(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    f = tmp_path / "served.toml"
    f.write_text(
        '[can]\ninterface = "socketcand"\nchannel = "can0"\noptions = {host = "127.0.0.1", port = 1}\n'
        '[prms]\nurl = "socket://127.0.0.1:2"\n'
    )
    code, out, err = cli(capsys, "run", "sda-sun", "--config", str(f), "--out", str(tmp_path))
    line = one_line_error(out, err)
    assert code == 2 and "names a bus" in line and "--backend hardware" in line
    assert not any(tmp_path.glob("*-sda-sun"))  # nothing ran


def test_config_show_round_trips(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    src = tmp_path / "src.toml"
    src.write_text(
        "[bench]\npayload_kg = 1.5\n[experiment]\ngamma = 0.3\nspeed_m_s = 0.35\n"
        '[can]\noptions = {host = "10.0.0.2", port = 29536}\n[sim.faults]\nbus_off_at_s = 2.0\n'
    )
    code, out, err = cli(capsys, "config", "show", "--config", str(src))
    assert code == 0, err
    shown = tmp_path / "shown.toml"
    shown.write_text(out)
    assert load_config(shown) == load_config(src)
    assert "None" not in out
    assert load_config(tmp_path / "shown.toml").experiment.gamma == 0.3
    # and the defaults too
    (tmp_path / "d.toml").write_text(config_toml(Config()))
    assert load_config(tmp_path / "d.toml") == Config()


@pytest.mark.parametrize(
    "argv",
    [["run"], ["bus", "scan"], ["timing"], ["prms", "stream"], ["sim", "serve"], ["predict"], ["config", "show"]],
)
def test_help_is_plain_text_without_bool_types(capsys: pytest.CaptureFixture[str], argv: list[str]) -> None:
    code, out, _ = cli(capsys, *argv, "--help")
    assert code == 0
    assert "<bool>" not in out
    if argv == ["bus", "scan"]:
        assert "default from the config's [can]" in out


def test_force_traces_one_colour_per_mode_one_line_style_per_period() -> None:
    import matplotlib

    from dmadrive.experiments import campaign_specs
    from dmadrive.experiments.report import trace_styles

    trials = [
        SimpleNamespace(mode=s.mode.value, gamma=s.gamma, period_s=s.period_s, reaction=s.reaction)
        for s in campaign_specs()
    ]
    colours = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    colour_of, style_of = trace_styles(trials, colours)  # type: ignore[arg-type]
    looks = {(colour_of[(t.mode, t.gamma)], style_of[(t.period_s, t.reaction)]) for t in trials}
    assert len(looks) == len(trials) == 16  # no two traces look alike
    assert len(set(colour_of.values())) == len(colour_of) == 7  # sda-sun, sda-ring, dma at 5 γ
    assert len(set(style_of.values())) == 4  # 1 ms cut-off; 1, 2, 5 ms on detection


def test_prms_stream_with_no_sample_is_exit_1(capsys: pytest.CaptureFixture[str]) -> None:
    # A port that accepts and then says nothing: the stream opened, nothing came.
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(1)
        port = srv.getsockname()[1]
        code, out, _ = cli(
            capsys, "prms", "stream", "--port", f"socket://127.0.0.1:{port}", "--duration", "0.3", "--json"
        )
    assert code == 1 and json.loads(out)["samples"] == 0


def test_bus_scan_and_prms_stream_use_the_bus_a_config_names(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    f = tmp_path / "bench.toml"
    f.write_text('[can]\ninterface = "virtual"\nchannel = "nobody-here"\n[prms]\nurl = "/dev/no-such-prms"\n')
    code, out, _ = cli(capsys, "bus", "scan", "--config", str(f), "--listen", "0.05", "--json")
    data = json.loads(out)
    assert code == 1 and (data["interface"], data["channel"]) == ("virtual", "nobody-here")
    code, out, _ = cli(capsys, "prms", "stream", "--config", str(f), "--duration", "0.2", "--json")
    assert code == 2 and "/dev/no-such-prms" in json_error(out)["error"]
