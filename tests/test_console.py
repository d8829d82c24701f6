"""`dmadrive console` (issue 12 §4), driven by textual's pilot: its widgets, values that
follow a recorded run, the live path from telemetry, and no way to command anything."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("textual", reason="textual is not installed")

from textual.widgets import Label, RichLog, Static

from dmadrive.cli import main
from dmadrive.config import Config
from dmadrive.console.app import ConsoleApp, Plot
from dmadrive.console.sources import ReplaySource, TelemetrySource
from dmadrive.experiments import TrialSpec, run_trial
from dmadrive.model import Mode


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = Config()
    cfg.bench.start_angle_rad = -0.35
    cfg.experiment.record_after_contact_s = 0.1
    res = asyncio.run(run_trial(cfg, TrialSpec(Mode.SDA_SUN, None, 0.001), tmp_path_factory.mktemp("console")))
    assert res.status == "completed"
    return Path(res.run_dir)


def _text(widget: Static) -> str:
    return str(widget.render())


async def test_widgets_present_and_values_follow_a_recorded_run(run_dir: Path) -> None:
    summary = json.loads((run_dir / "summary.json").read_text())
    app = ConsoleApp(ReplaySource(run_dir, speed=1.0))  # in real time: 0.6 s of trial
    async with app.run_test(size=(140, 50)) as pilot:
        for wid in ("#force", "#sun-speed", "#ring-speed", "#sun-current", "#ring-current"):
            assert isinstance(app.query_one(wid), Plot)
        for wid in ("#controllers", "#timing", "#trial"):
            assert isinstance(app.query_one(wid), Static)
        assert isinstance(app.query_one("#events"), RichLog)
        first = list(app.query_one("#sun-speed", Plot).data or [])
        seen_first = app.state.messages
        deadline = time.monotonic() + 30
        while not app.source.done and time.monotonic() < deadline:
            await pilot.pause(0.1)
        await pilot.pause(0.3)
        assert app.source.done
        force = list(app.query_one("#force", Plot).data or [])
        assert force and max(force) > 50
        assert app.state.peak_force_n == pytest.approx(summary["peak_force_n"], rel=1e-3)
        assert f"{summary['peak_force_n']:.1f}" in str(app.query_one("#force-label", Label).render())
        speeds = list(app.query_one("#sun-speed", Plot).data or [])
        assert len(first) < len(speeds) and seen_first < app.state.messages  # it followed the replay
        assert max(abs(v) for v in speeds) > 1  # the approach was seen
        timing = _text(app.query_one("#timing", Static))
        assert f"cycles    {summary['cycles']}" in timing and "Hz" in timing
        assert "enabled" in _text(app.query_one("#controllers", Static))
        trial = _text(app.query_one("#trial", Static))
        assert f"{summary['model_peak_force_n']:.1f} N" in trial
        assert len(app.query_one("#events", RichLog).lines) >= 2  # contact, detection, result
        assert app.ticks > 5


async def test_live_telemetry_reaches_the_console_and_the_client_only_subscribes(run_dir: Path) -> None:
    pytest.importorskip("foxglove")
    from dmadrive.mcap_log import read_mcap
    from dmadrive.telemetry import Telemetry

    server = Telemetry(port=0)
    try:
        source = TelemetrySource(server.url)
        app = ConsoleApp(source)
        async with app.run_test(size=(140, 50)) as pilot:
            deadline = time.monotonic() + 10
            while not all(server._channels[t].has_sinks() for t in ("/prms/force", "/sun/feedback")):
                assert time.monotonic() < deadline, f"the console never subscribed ({source.status})"
                await pilot.pause(0.05)
            content = read_mcap(run_dir / "trial.mcap")
            for m in content.messages:  # the recorded trial, as a live one would publish it
                server.publish(content.channels[m.channel_id].topic, m.log_time, m.publish_time, m.data)
            deadline = time.monotonic() + 10
            while app.state.peak_force_n < 50 and time.monotonic() < deadline:
                await pilot.pause(0.1)
            assert app.state.peak_force_n > 50
            recorded = sum(1 for m in content.messages if content.channels[m.channel_id].topic == "/cycle/timing")
            # about one /cycle/timing in ten arrives; the count comes from the cycle counter
            deadline = time.monotonic() + 5
            while abs(app.state.cycles - recorded) > 12 and time.monotonic() < deadline:
                await pilot.pause(0.1)
            assert abs(app.state.cycles - recorded) <= 12, (app.state.cycles, recorded)
        assert set(source.sent) == {"subscribe"}  # nothing else ever leaves the console
    finally:
        server.close()


def test_the_console_has_no_command_path() -> None:
    """Its only key quits, and loading it loads none of the modules that talk to the bus."""
    keys = {b[0] if isinstance(b, tuple) else b.key for b in ConsoleApp.BINDINGS}
    assert keys == {"q"} and ConsoleApp.ENABLE_COMMAND_PALETTE is False
    code = (
        "import sys, dmadrive.console.app, dmadrive.console.sources;"
        "bad = [m for m in ('dmadrive.actuator', 'dmadrive.motor', 'dmadrive.canbus', 'dmadrive.backend', "
        "'can', 'sim_backend') if m in sys.modules]; print(bad)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_console_options_are_checked(capsys, run_dir: Path) -> None:  # type: ignore[no-untyped-def]
    for argv in (
        ["console"],
        ["console", str(run_dir), "--url", "ws://127.0.0.1:1"],
        ["console", "--url", "http://x"],
        ["console", str(run_dir / "nope")],
    ):
        try:
            main(argv)
            code = 0
        except SystemExit as exc:
            code = int(exc.code or 0)
        err = capsys.readouterr().err
        assert code == 2 and err.startswith("error: ") and "Traceback" not in err, (argv, err)


class _Fake:
    """A source handing a fixed list of messages once."""

    description = "fake"
    done = False

    def __init__(self, msgs: list) -> None:  # type: ignore[type-arg]
        self.msgs = msgs

    def poll(self) -> list:  # type: ignore[type-arg]
        out, self.msgs = self.msgs, []
        return out

    def close(self) -> None:
        pass


async def test_an_aborted_trial_without_figures_is_shown_not_crashed_on() -> None:
    log = {"timestamp": {"sec": 1, "nsec": 0}, "level": 4, "name": "dmadrive", "file": "", "line": 0}
    msgs = [
        ("/events", 10**9, {**log, "message": "aborted: reason=sun controller lost"}),
        ("/events", 10**9, {**log, "level": 2, "message": "result: status=aborted"}),
        (
            "/sun/feedback",
            10**9,
            {
                "cycle": 1,
                "position_rad": 0.0,
                "velocity_rad_s": None,
                "current_a": None,
                "status": 2,
                "received_s": None,
            },
        ),
    ]
    app = ConsoleApp(_Fake(msgs))
    async with app.run_test(size=(140, 50)) as pilot:
        await pilot.pause(0.3)
        trial = _text(app.query_one("#trial", Static))
        assert "aborted" in trial and "peak      -" in trial
        assert "FAULT" in _text(app.query_one("#controllers", Static))
        assert len(app.query_one("#events", RichLog).lines) == 2


def test_the_console_names_the_feedback_status_bits_of_the_protocol() -> None:
    from dmadrive.console.state import FeedbackStatusBits
    from dmadrive.protocol import FeedbackStatus

    assert set(FeedbackStatusBits) == {int(b) for b in FeedbackStatus}
    assert FeedbackStatusBits[int(FeedbackStatus.FAULT)] == "FAULT"
