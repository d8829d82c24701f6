"""SIGTERM and SIGHUP stop ``dmadrive run`` the way Ctrl-C does (issue 10 §0 item 2):
the running trial stops through its safe stop, its status.json says "aborted" with reason
"terminated", the experiment folder's too, a line "interrupted ..., run folder: ..." is
printed and the exit code is 128 + the signal. In a subprocess, as a supervisor sends it.

The wire-level half (the last COMMAND zero, DISABLE to both controllers) is checked where
a third party can watch the bus: test_sim_serve_sessions.py, through ``sim serve``.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dmadrive import protocol
from dmadrive.candump import read_candump


def wait_for_rows(out: Path, rows: int, timeout_s: float) -> Path:
    """The trial folder once its cycles.csv has ``rows`` rows (the approach is under way)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for csv in out.glob("*/*/cycles.csv"):
            with csv.open() as f:
                if sum(1 for _ in f) > rows:
                    return csv.parent
        time.sleep(0.05)
    pytest.fail(f"no trial under way in {out} after {timeout_s} s")


@pytest.mark.parametrize(
    ("sig", "json_out"), [(signal.SIGTERM, False), (signal.SIGHUP, True)], ids=["SIGTERM", "SIGHUP-json"]
)
def test_a_stop_signal_mid_trial_stops_it_safely_and_says_so(
    tmp_path: Path, sig: signal.Signals, json_out: bool
) -> None:
    # Real time at 5 ms, so that the trial is still in its approach when the signal comes.
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dmadrive",
            "run",
            "sda-sun",
            "--clock",
            "realtime",
            "--period-ms",
            "5",
            "--out",
            str(tmp_path),
            "--no-plots",
            *(["--json"] if json_out else []),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        trial = wait_for_rows(tmp_path, 20, timeout_s=60)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + sig, err
    status = json.loads((trial / "status.json").read_text())
    assert (status["status"], status["reason"]) == ("aborted", "terminated"), status
    experiment = trial.parent
    assert json.loads((experiment / "status.json").read_text())["reason"] == "terminated"
    if json_out:  # the error is JSON on stdout, the exit code the same
        assert json.loads(out) == {"error": "terminated", "field": None, "signal": int(sig), "run_dir": str(experiment)}
    else:
        lines = [line for line in err.splitlines() if line.startswith("interrupted")]
        assert lines == [f"interrupted ({sig.name}: terminated), run folder: {experiment}"], err
    assert "Traceback" not in err
    events = [json.loads(line) for line in (trial / "events.jsonl").read_text().splitlines()]
    assert {"kind": "aborted", "reason": "terminated"} in events
    # If the can.log records the host's own frames (it is being extended to both
    # directions), the last COMMAND in it carries zero torque on both motors.
    commands = [c for c in map(_decoded, _frames(trial / "can.log")) if isinstance(c, protocol.Command)]
    if commands:
        assert (commands[-1].tau_sun_nm, commands[-1].tau_ring_nm) == (0.0, 0.0)


def _frames(path: Path) -> list:  # type: ignore[type-arg]
    return list(read_candump(path)) if path.exists() else []


def _decoded(frame: object) -> object:
    try:
        return protocol.decode(frame)  # type: ignore[arg-type]
    except protocol.DecodeError:
        return None
