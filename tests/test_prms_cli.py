"""``dmadrive prms stream``: against the simulated device it starts itself, JSON and human
output, and a port that does not exist."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from dmadrive.cli import app, main

runner = CliRunner()


def test_stream_json_from_the_simulated_device() -> None:
    result = runner.invoke(app, ["prms", "stream", "--duration", "0.5", "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert report["simulated"] is True and report["url"].startswith("socket://127.0.0.1:")
    assert report["samples"] > 100  # how many depends on the machine's load; none are lost
    for counter in ("lost", "crc_errors", "gaps", "resyncs", "skipped_bytes", "stalls", "disconnects"):
        assert report[counter] == 0, counter
    assert report["rate_hz"] == pytest.approx(2000.0)  # measured on the device clock
    assert report["force_min_n"] < report["force_max_n"]


def test_stream_human_output() -> None:
    result = runner.invoke(app, ["prms", "stream", "--duration", "0.3"])
    assert result.exit_code == 0, result.output
    assert "samples in" in result.output and "lost 0" in result.output and "force" in result.output


def test_a_missing_port_is_a_one_line_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["prms", "stream", "--port", "/dev/does-not-exist-prms", "--duration", "0.1"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "/dev/does-not-exist-prms" in err and len(err.strip().splitlines()) == 1


def test_bad_duration_is_named(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["prms", "stream", "--duration", "0"])
    assert exc.value.code == 2
    assert "--duration" in capsys.readouterr().err
