"""Backend.push_force: a lockstep bench's PRMS samples parsed where it produces them.

The trial then needs no reading task for the force stream (its step, a stream read and a new
future every cycle); what reaches the trace and the run folder, and when, must be exactly what
the reading task gave."""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

import pytest

from dmadrive.backend import Backend, SimBackend
from dmadrive.config import Config
from dmadrive.experiments import TrialSpec, run_trial
from dmadrive.mcap_log import read_mcap
from dmadrive.model import Mode
from dmadrive.prms import PrmsSample

RUN_FILES = ("can.log", "cycles.csv", "force.csv", "events.jsonl")


def _run_files(out: Path) -> dict[str, object]:
    """The run folder's files, and trial.mcap's records in file order (topic, log time,
    body: the publish times are the wall clock)."""
    (run,) = [p for p in out.iterdir() if p.is_dir()]
    files: dict[str, object] = {name: (run / name).read_bytes() for name in RUN_FILES}
    content = read_mcap(run / "trial.mcap")
    files["trial.mcap"] = [(content.channels[m.channel_id].topic, m.log_time, m.data) for m in content.messages]
    return files


def test_a_pushed_trial_records_what_a_reading_task_records(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    spec = TrialSpec(Mode.SDA_SUN, None, 0.001, reaction="on-detection")  # the reaction follows the force
    pushed: list[bool] = []
    push = SimBackend.push_force

    def spy(self: SimBackend, consumer: object) -> bool:
        pushed.append(push(self, consumer))  # type: ignore[arg-type]
        return pushed[-1]

    monkeypatch.setattr(SimBackend, "push_force", spy)
    (tmp_path / "pushed").mkdir()
    a = asyncio.run(run_trial(Config(), spec, tmp_path / "pushed"))
    monkeypatch.setattr(SimBackend, "push_force", lambda self, consumer: False)  # a reading task, as before
    (tmp_path / "read").mkdir()
    b = asyncio.run(run_trial(Config(), spec, tmp_path / "read"))
    assert pushed == [True]
    assert a.status == b.status == "completed"
    assert a.prms == b.prms and a.prms["samples"] > 2000
    assert (a.peak_force_n, a.cycles, a.detection_delay_s) == (b.peak_force_n, b.cycles, b.detection_delay_s)
    assert _run_files(tmp_path / "pushed") == _run_files(tmp_path / "read")


async def test_a_failing_consumer_is_logged_and_stops_the_samples_not_the_bench(
    caplog: pytest.LogCaptureFixture,
) -> None:
    calls: list[list[PrmsSample]] = []

    def consumer(batch: list[PrmsSample]) -> None:
        calls.append(batch)
        raise RuntimeError("consumer bug")

    async with SimBackend(Config()) as be:
        assert be.push_force(consumer)
        assert be.link is not None and be.force is not None
        with caplog.at_level(logging.ERROR, logger="dmadrive.backend"):
            while be.link.clock.now() < 0.02:  # 20 ms of virtual time: the bench ticks, samples come
                await be.link.recv(0.001)
    assert len(calls) == 1 and all(type(s) is PrmsSample for s in calls[0])
    assert "no more samples are handed over" in caplog.text
    assert be.force.stats.samples == len(calls[0])  # later chunks are dropped, not parsed


def test_backends_that_cannot_push_say_so() -> None:
    cfg = Config()
    cfg.sim.clock = "realtime"
    assert SimBackend(cfg).push_force(lambda batch: None) is False  # samples come over TCP: a task reads them
    assert SimBackend(Config()).push_force(lambda batch: None) is False  # not opened yet: no bench
    assert Backend.push_force(SimBackend(Config()), lambda batch: None) is False  # the default
