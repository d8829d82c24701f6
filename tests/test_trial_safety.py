"""Issue 10 §0: the trial on the whole lockstep stack when frames are lost or a controller
goes silent. Where a cycle's data was missing (a lost SYNC: NaN time; a lost FEEDBACK),
the COMMAND that answers it carries zero torque, never a limit."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path
from typing import Any

import pytest

from dmadrive.actuator import Actuator, CycleResult
from dmadrive.backend import SimBackend
from dmadrive.config import Config
from dmadrive.experiments import TrialSpec, run_trial
from dmadrive.experiments.trial import TrialResult
from dmadrive.model import Mode
from dmadrive.record import load_run


def fast_config() -> Config:
    cfg = Config()
    cfg.bench.start_angle_rad = -0.35
    cfg.experiment.record_after_contact_s = 0.15
    return cfg


class TappedSim(SimBackend):
    """The lockstep bench, with every CycleResult of the actuator kept: each one's
    ``command`` is the COMMAND that call put on the wire, answering the previous result."""

    def __init__(self, cfg: Config, mode: Mode | str | None = None) -> None:
        super().__init__(cfg, mode)
        self.results: list[CycleResult] = []

    def actuator(self, **kwargs: Any) -> Actuator:
        act = super().actuator(**kwargs)
        act.subscribe(self.results.append)
        return act


def run_tapped(cfg: Config, spec: TrialSpec, out: Path) -> tuple[TrialResult, TappedSim]:
    backends: list[TappedSim] = []

    def factory(c: Config, mode: Mode) -> TappedSim:
        backends.append(TappedSim(c, mode))
        return backends[-1]

    res = asyncio.run(run_trial(cfg, spec, out, backend_factory=factory))
    return res, backends[0]


def _incomplete(r: CycleResult) -> bool:
    if r.sun is None or r.ring is None or not math.isfinite(r.timing.sync_s):
        return True
    return not all(math.isfinite(x) for m in (r.sun, r.ring) for x in (m.position_rad, m.velocity_rad_s, m.current_a))


def commands_answering_incomplete_cycles(results: list[CycleResult]) -> list[tuple[float, float]]:
    """The torques sent in answer to each cycle whose data was missing."""
    out = []
    for prev, nxt in zip(results, results[1:], strict=False):
        if _incomplete(prev) and nxt.command is not None and nxt.command.sent:
            out.append((nxt.command.tau_sun_nm, nxt.command.tau_ring_nm))
    return out


@pytest.mark.parametrize("drop_rate,min_incomplete", [(0.01, 5), (0.10, 100)])
def test_frame_loss_never_commands_torque_on_a_cycle_without_data(tmp_path: Path, drop_rate: float,
                                                                   min_incomplete: int) -> None:
    cfg = fast_config()
    cfg.sim.faults.can_drop_rate = drop_rate
    res, backend = run_tapped(cfg, TrialSpec(Mode.SDA_SUN, None, 0.001), tmp_path)
    answered = commands_answering_incomplete_cycles(backend.results)
    assert len(answered) >= min_incomplete  # the fault really hit the approach
    assert all(tau == (0.0, 0.0) for tau in answered), [t for t in answered if t != (0.0, 0.0)][:5]
    # The approach still drove (through the complete cycles) and reached the target.
    driven = [r.command for r in backend.results if r.command is not None and r.command.tau_sun_nm != 0.0]
    assert len(driven) > 100
    assert res.status in ("completed", "invalid"), res.reason
    # cycles.csv says which cycles had no data: NaN time or NaN fields, and zero torque there.
    cyc = load_run(res.run_dir)["cycles"]
    missing = [i for i in range(len(cyc["t_s"]))
               if not (math.isfinite(cyc["t_s"][i]) and math.isfinite(cyc["sun_position_rad"][i])
                       and math.isfinite(cyc["ring_position_rad"][i]))]
    assert len(missing) >= min_incomplete
    assert all(cyc["tau_sun_nm"][i] == 0.0 and cyc["tau_ring_nm"][i] == 0.0 for i in missing)


def test_frame_loss_gives_no_false_detection(tmp_path: Path) -> None:
    """A held measurement read by the observer made a 'detection' 0.8 s before contact."""
    cfg = fast_config()
    cfg.sim.faults.can_drop_rate = 0.10
    res, _ = run_tapped(cfg, TrialSpec(Mode.SDA_SUN, None, 0.001), tmp_path)
    assert res.detection_delay_s is None or math.isnan(res.detection_delay_s) or res.detection_delay_s > 0


def test_a_silent_sun_gets_zero_torque_until_the_abort(tmp_path: Path) -> None:
    cfg = fast_config()
    cfg.sim.faults.silent = "sun"
    cfg.sim.faults.silent_at_s = 0.4
    res, backend = run_tapped(cfg, TrialSpec(Mode.SDA_SUN, None, 0.001), tmp_path)
    assert res.status == "aborted" and "sun controller lost" in (res.reason or "")
    first_silent = next(i for i, r in enumerate(backend.results) if r.sun is None and i > 5)
    after = [r.command for r in backend.results[first_silent + 1:] if r.command is not None and r.command.sent]
    assert len(after) >= 9  # the cycles up to the abort, then the stop
    assert all((c.tau_sun_nm, c.tau_ring_nm) == (0.0, 0.0) for c in after)
    # ...and before the silence the approach was being driven.
    assert any(r.command is not None and r.command.tau_sun_nm != 0.0 for r in backend.results[:first_silent])
