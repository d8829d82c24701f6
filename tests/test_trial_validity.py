"""Issue 10 §0.3: a trial whose data cannot support its figures says so, and no figure is
computed from a gap. A PRMS disconnect over the peak gave a "completed" trial with 55 N
(true 116 N); a detection before contact came out as a negative delay."""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path

import numpy as np
import pytest

from dmadrive.config import Config
from dmadrive.control import Controller
from dmadrive.experiments import TrialSpec, run_trial
from dmadrive.experiments import trial as trial_module
from dmadrive.experiments.analysis import ForceGap, ForceTrace, TrialFigures, force_gaps, validity_flags
from dmadrive.experiments.trial import TrialResult
from dmadrive.model import Mode
from dmadrive.record import load_run

from .test_trial_safety import fast_config

SPEC = TrialSpec(Mode.SDA_SUN, None, 0.001)
CONTACT_FIGURES = ("time_to_peak_s", "detection_delay_s", "force_at_detection_n", "contact_speed_m_s")


# ------------------------------------------------------------------------ pure: gaps


def _trace(n: int, skip: set[int] = frozenset(), period_s: float = 5e-4, seq0: int = 0):  # type: ignore[assignment]
    idx = np.array([i for i in range(n) if i not in skip])
    t = idx * period_s
    return t, t.copy(), (seq0 + idx) % 65536


def test_a_clean_trace_has_no_gap_even_across_the_counter_wrap() -> None:
    t, d, seq = _trace(400, seq0=65400)
    assert force_gaps(t, d, seq, until_s=float(t[-1])) == []


def test_lost_samples_are_a_gap_between_their_neighbours() -> None:
    t, d, seq = _trace(400, skip=set(range(100, 300)))
    (g,) = force_gaps(t, d, seq)
    assert g == ForceGap(99 * 5e-4, 300 * 5e-4, 200)
    assert "100.5 ms" in g.describe() and "200 samples lost" in g.describe()


def test_a_time_jump_without_a_counter_jump_is_a_gap() -> None:
    """A counter that went all the way round (or a device that froze and went on) still
    shows in its own clock."""
    t, d, seq = _trace(400)
    t[200:] += 0.05
    d[200:] += 0.05
    (g,) = force_gaps(t, d, seq)
    assert g.missing == 100 and g.start_s == pytest.approx(199 * 5e-4)


def test_a_trace_that_stops_before_the_trial_ends_in_an_open_gap() -> None:
    t, d, seq = _trace(400)
    (g,) = force_gaps(t, d, seq, until_s=float(t[-1]) + 0.1)
    assert math.isinf(g.end_s) and "ended" in g.describe()
    assert force_gaps(t, d, seq, until_s=float(t[-1]) + 0.001) == []
    assert len(force_gaps(np.array([]), np.array([]), np.array([]))) == 1


def test_force_trace_keeps_counter_and_status() -> None:
    tr = ForceTrace()
    tr.append(0.0, 1.0, 0.0, 65535, 0)
    tr.append(0.0005, 1.0, 0.0005, 0, 0x01)
    tr.append(0.001, 1.0)  # no counter given: counted on
    assert list(tr.seqs()) == [65535, 0, 1] and list(tr.statuses()) == [0, 1, 0]


# ------------------------------------------------------------------------ pure: flags


def _fig(**kw: float | None) -> TrialFigures:
    base: dict = dict(contact_s=1.0, rise_s=1.002, peak_s=1.05, detected_s=1.004, speed_sample_s=0.9995, period_s=0.001)
    base.update(kw)
    return TrialFigures(**base)


def test_no_gap_no_flag() -> None:
    assert validity_flags(_fig(), [], []) == {}
    assert validity_flags(_fig(), [ForceGap(0.5, 0.6, 200)], []) == {}  # long before contact


def test_a_gap_over_the_peak_flags_the_peak_and_what_depends_on_it() -> None:
    flags = validity_flags(_fig(), [ForceGap(1.03, 1.13, 200)], [])
    assert set(flags) == {"peak_force_n", "time_to_peak_s", "share_of_peak_at_detection"}
    assert "force stream gap of 100.0 ms" in flags["peak_force_n"]


def test_one_lost_sample_is_tolerated_anywhere_two_are_not() -> None:
    """One sample (0.5 ms) is the stream's resolution: a 2 % corrupt stream still measures."""
    for g in (
        ForceGap(1.02, 1.021, 1),
        ForceGap(1.05, 1.051, 1),
        ForceGap(1.0015, 1.0025, 1),
        ForceGap(1.0095, 1.0105, 1),
    ):
        assert validity_flags(_fig(detected_s=1.01), [g], []) == {}, g
    assert "peak_force_n" in validity_flags(_fig(), [ForceGap(1.05, 1.0515, 2)], [])
    assert "contact" in validity_flags(_fig(), [ForceGap(1.0015, 1.003, 2)], [])


def test_a_gap_over_the_rise_flags_the_contact_and_every_figure_measured_from_it() -> None:
    flags = validity_flags(_fig(), [ForceGap(0.99, 1.002, 23)], [])
    for name in ("contact", "peak_force_n", *CONTACT_FIGURES, "model_peak_force_n"):
        assert name in flags, name
    assert flags["contact"].startswith("first contact not measured")


def test_a_detection_before_contact_is_a_false_detection_not_a_negative_delay() -> None:
    flags = validity_flags(_fig(detected_s=0.207), [], [])
    assert flags["detection_delay_s"].startswith("false detection: the observer fired 793.0 ms before contact")
    assert "force_at_detection_n" in flags and "peak_force_n" not in flags


def test_a_gap_over_the_detection_instant_flags_the_force_at_detection() -> None:
    flags = validity_flags(_fig(detected_s=1.01), [ForceGap(1.0095, 1.011, 2)], [])
    assert flags["force_at_detection_n"].startswith("force at detection not measured: force stream gap")
    assert "share_of_peak_at_detection" in flags
    assert "detection_delay_s" not in flags  # the detection instant itself is the observer's


def test_no_complete_cycle_just_before_contact_flags_the_contact_speed() -> None:
    flags = validity_flags(_fig(speed_sample_s=0.99), [], [])
    assert set(flags) == {"contact_speed_m_s", "model_peak_force_n", "model_time_to_peak_s"}


def test_overloaded_samples_after_contact_flag_the_peak() -> None:
    assert "overload" in validity_flags(_fig(), [], [1.04])["peak_force_n"]
    assert validity_flags(_fig(), [], [0.5]) == {}


# ------------------------------------------------------------------- the whole lockstep stack


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> tuple[TrialResult, float, float]:
    """A clean trial: its result, and its contact and peak instants on the bench clock."""
    res = asyncio.run(run_trial(fast_config(), SPEC, tmp_path_factory.mktemp("clean")))
    contact = next(e for e in load_run(res.run_dir)["events"] if e["kind"] == "contact")["t_s"]
    return res, contact, contact + res.time_to_peak_s


def _with_disconnect(tmp_path: Path, at_s: float, for_s: float) -> tuple[TrialResult, dict]:
    cfg: Config = fast_config()
    cfg.sim.faults.prms_disconnect_at_s = at_s
    cfg.sim.faults.prms_disconnect_s = for_s
    res = asyncio.run(run_trial(cfg, SPEC, tmp_path))
    return res, json.loads((Path(res.run_dir) / "status.json").read_text())


def test_the_clean_trial_is_completed_without_flags(clean) -> None:  # type: ignore[no-untyped-def]
    res, _, _ = clean
    assert res.status == "completed" and res.flags == {}
    assert res.peak_force_n > 50


def test_a_disconnect_over_the_peak_is_an_invalid_trial_without_a_peak(tmp_path: Path, clean) -> None:  # type: ignore[no-untyped-def]
    res0, _, t_peak = clean
    res, status = _with_disconnect(tmp_path, t_peak - 0.05, 0.1)
    assert res.status == "invalid" and status["status"] == "invalid"
    assert "peak not measured: force stream gap of" in (res.reason or "")
    assert math.isnan(res.peak_force_n) and math.isnan(res.time_to_peak_s)
    assert "peak_force_n" in res.flags
    # What the gap does not touch is still reported.
    assert res.contact_speed_m_s == pytest.approx(res0.contact_speed_m_s, rel=1e-6)
    summary = json.loads((Path(res.run_dir) / "summary.json").read_text())
    assert summary["status"] == "invalid" and "peak_force_n" in summary["flags"]


def test_a_disconnect_over_the_contact_is_an_invalid_trial(tmp_path: Path, clean) -> None:  # type: ignore[no-untyped-def]
    _, t_contact, _ = clean
    res, status = _with_disconnect(tmp_path, t_contact - 0.01, 0.02)
    assert res.status == "invalid" and status["status"] == "invalid"
    assert (res.reason or "").startswith("first contact not measured")
    for name in ("peak_force_n", *CONTACT_FIGURES):
        assert math.isnan(getattr(res, name)), name


def test_a_stream_lost_to_the_end_after_the_peak_is_flagged(tmp_path: Path, clean) -> None:  # type: ignore[no-untyped-def]
    """Later in the record window a bounce can bring a higher peak: unseen, not absent."""
    _, _, t_peak = clean
    res, _ = _with_disconnect(tmp_path, t_peak + 0.02, 5.0)
    assert res.status == "invalid" and "ended" in (res.reason or "")


def test_status_is_final_when_the_analysis_raises(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(*args: object, **kwargs: object) -> tuple[float, float]:
        raise RuntimeError("model broke")

    monkeypatch.setattr(trial_module, "model_peak_force_n", broken)
    with pytest.raises(RuntimeError, match="model broke"):
        asyncio.run(run_trial(fast_config(), SPEC, tmp_path))
    (status_file,) = tmp_path.glob("*/status.json")
    status = json.loads(status_file.read_text())
    assert status["status"] == "failed" and status["reason"] == "analysis failed: RuntimeError: model broke"


def test_a_false_detection_on_the_stack_is_reported_as_such(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """An observer whose band is inside its free-motion noise fires during the approach: the
    trial reports a false detection (event, flag), not a negative delay."""
    from dmadrive.observer import CollisionObserver

    class Jumpy(CollisionObserver):
        def __init__(self, *args: object, **kwargs: object) -> None:
            super().__init__(*args, **{**kwargs, "band_n": 0.01})  # type: ignore[misc, arg-type]

    monkeypatch.setattr(trial_module, "CollisionObserver", Jumpy)
    res = asyncio.run(run_trial(fast_config(), SPEC, tmp_path))
    assert res.status == "completed"  # the measured figures stand
    assert res.peak_force_n > 50
    assert math.isnan(res.detection_delay_s) and math.isnan(res.force_at_detection_n)
    assert res.flags["detection_delay_s"].startswith("false detection: the observer fired")
    kinds = [e["kind"] for e in load_run(res.run_dir)["events"]]
    assert "false_detection" in kinds and "detection" not in kinds


def test_a_host_stall_over_the_contact_leaves_no_contact_speed_and_an_invalid_trial(tmp_path: Path) -> None:
    """The host is stalled (8 ms at 1 ms: past three periods, within the watchdog) over the
    planned contact: the impact is passive and measured, but no complete cycle gives the
    speed it came at. Without the contact speed there is no model figure to compare with,
    so the trial is no data point: invalid, saying why, never completed."""
    cfg: Config = fast_config()
    t_contact_s = Controller(cfg, SPEC.mode, SPEC.gamma, SPEC.period_s).trajectory.t_contact_s
    cfg.sim.faults.host_stall_ms = 8.0
    cfg.sim.faults.host_stall_at_s = t_contact_s - 0.004
    res = asyncio.run(run_trial(cfg, SPEC, tmp_path))
    assert res.status == "invalid", (res.status, res.reason)
    assert "contact speed not measured" in (res.reason or "")
    assert math.isnan(res.contact_speed_m_s) and "contact_speed_m_s" in res.flags
    assert res.peak_force_n > 50.0  # the impact itself was measured
    status = json.loads((Path(res.run_dir) / "status.json").read_text())
    assert status["status"] == "invalid"
