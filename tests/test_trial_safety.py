"""Issue 10 §0: the trial on the whole lockstep stack when frames are lost or a controller
goes silent. Where a cycle's data was missing (a lost SYNC: NaN time; a lost FEEDBACK),
the COMMAND that answers it carries zero torque, never a limit."""

from __future__ import annotations

import asyncio
import itertools
import math
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from dmadrive import protocol
from dmadrive.actuator import Actuator, CycleResult
from dmadrive.backend import SimBackend
from dmadrive.config import Config
from dmadrive.control import Controller, PdGains, SoftLimits
from dmadrive.experiments import TrialSpec, run_trial
from dmadrive.experiments import trial as trial_module
from dmadrive.experiments.trial import TrialResult
from dmadrive.model import Mode
from dmadrive.record import load_run


def fast_config() -> Config:
    cfg = Config()
    cfg.bench.start_angle_rad = -0.35
    cfg.experiment.record_after_contact_s = 0.15
    return cfg


class TappedSim(SimBackend):
    """The lockstep bench, with every CycleResult of the actuator kept (each one's
    ``command`` is the COMMAND that call put on the wire, answering the previous result),
    and every COMMAND frame the host sent, decoded, with its link-clock time (``sent``:
    also those of the safe stop, which bypass the cycle)."""

    def __init__(self, cfg: Config, mode: Mode | str | None = None) -> None:
        super().__init__(cfg, mode)
        self.results: list[CycleResult] = []
        self.sent: list[tuple[float, protocol.Command]] = []

    async def open(self) -> None:
        await super().open()
        assert self.link is not None
        link, send = self.link, self.link.send

        def tapped(frame: can.Message) -> bool:
            ok = send(frame)
            try:
                msg = protocol.decode(frame)
            except protocol.DecodeError:
                return ok
            if isinstance(msg, protocol.Command):
                self.sent.append((link.clock.now(), msg))
            return ok

        link.send = tapped  # type: ignore[method-assign]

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
    for prev, nxt in itertools.pairwise(results):
        if _incomplete(prev) and nxt.command is not None and nxt.command.sent:
            out.append((nxt.command.tau_sun_nm, nxt.command.tau_ring_nm))
    return out


@pytest.mark.parametrize(
    "drop_rate,min_incomplete,mode,gamma",
    [(0.01, 5, Mode.SDA_SUN, None), (0.10, 100, Mode.SDA_SUN, None), (0.10, 100, Mode.DMA, 0.5)],
)
def test_frame_loss_never_commands_torque_on_a_cycle_without_data(
    tmp_path: Path, drop_rate: float, min_incomplete: int, mode: Mode, gamma: float | None
) -> None:
    cfg = fast_config()
    cfg.sim.faults.can_drop_rate = drop_rate
    res, backend = run_tapped(cfg, TrialSpec(mode, gamma, 0.001), tmp_path)
    answered = commands_answering_incomplete_cycles(backend.results)
    assert len(answered) >= min_incomplete  # the fault really hit the approach
    assert all(tau == (0.0, 0.0) for tau in answered), [t for t in answered if t != (0.0, 0.0)][:5]
    # The approach still drove (through the complete cycles) and reached the target.
    driven = [r.command for r in backend.results if r.command is not None and r.command.tau_sun_nm != 0.0]
    assert len(driven) > 100
    assert res.contact_speed_m_s > 0.3 or "contact_speed_m_s" in res.flags
    assert res.status in ("completed", "invalid"), res.reason
    # cycles.csv says which cycles had no data: NaN time or NaN fields, and zero torque there.
    cyc = load_run(res.run_dir)["cycles"]
    missing = [
        i
        for i in range(len(cyc["t_s"]))
        if not (
            math.isfinite(cyc["t_s"][i])
            and math.isfinite(cyc["sun_position_rad"][i])
            and math.isfinite(cyc["ring_position_rad"][i])
        )
    ]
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
    after = [r.command for r in backend.results[first_silent + 1 :] if r.command is not None and r.command.sent]
    assert len(after) >= 9  # the cycles up to the abort, then the stop
    assert all((c.tau_sun_nm, c.tau_ring_nm) == (0.0, 0.0) for c in after)
    # ...and before the silence the approach was being driven.
    assert any(r.command is not None and r.command.tau_sun_nm != 0.0 for r in backend.results[:first_silent])


# -------------------------------------------------- issue 10 §2: soft limits from the trial's plan


class DampingSignError(Controller):
    """A gain error: the speed feedback with the wrong sign (kd < 0). The link runs away
    from the trajectory, faster and faster, during the approach."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.gains = PdGains(self.gains.kp_per_s2, -self.gains.kd_per_s)


def test_a_gain_error_that_drives_the_link_too_fast_aborts_before_contact_with_zero_torque(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = fast_config()
    monkeypatch.setattr(trial_module, "Controller", DampingSignError)
    res, backend = run_tapped(cfg, TrialSpec(Mode.SDA_SUN, None, 0.001), tmp_path)
    assert res.status == "aborted"
    assert (res.reason or "").startswith("soft limit: link speed") and "speed envelope" in (res.reason or "")
    run = load_run(res.run_dir)
    assert not any(e["kind"] == "contact" for e in run["events"])
    assert float(np.max(run["force"]["force_n"])) < 2.0  # the target was never touched
    cyc = run["cycles"]
    assert cyc["link_angle_rad"][-1] < cfg.bench.contact_angle_rad - 0.1  # well before the target
    # Still within the configured 4 rad/s: the envelope from the plan caught it first.
    assert abs(cyc["link_speed_rad_s"][-1]) < cfg.experiment.max_link_speed_rad_s
    # The approach had been driven; from the aborting cycle on, only zero torque went out.
    t_abort = float(cyc["t_s"][-1])
    before = [c for t, c in backend.sent if t < t_abort]
    after = [c for t, c in backend.sent if t >= t_abort]
    assert any(c.tau_sun_nm != 0.0 for c in before)
    assert after and all((c.tau_sun_nm, c.tau_ring_nm) == (0.0, 0.0) for c in after)


def test_soft_limits_from_the_plan() -> None:
    cfg = fast_config()
    ctl = Controller(cfg, "sda-sun", None, 1e-3)
    traj = ctl.trajectory
    lim = SoftLimits.from_plan(cfg, traj, "sda-sun")
    v = traj.link_speed_rad_s
    # On the plan, within; at 1.2 x the plan plus the margin, out.
    for t in np.linspace(0.0, traj.t_contact_s, 50):
        theta, speed, _ = traj.sample(float(t))
        assert lim.check(theta, speed) is None
        assert lim.check(theta, 1.2 * traj.sample(float(t) + 0.2)[1] + 0.2) is not None
    # The envelope follows the plan: near the start only the margin, at the cruise 1.2 V + margin.
    assert lim.speed_limit_rad_s(traj.start_angle_rad - 0.05) < 0.25 * v
    assert lim.speed_limit_rad_s(traj.contact_angle_rad) == pytest.approx(1.2 * v + 0.05 / 0.34)
    # The angle limit: past the contact by more than the real compression (~12 mm), well
    # inside the configured 0.3 rad.
    past_m = (lim.max_angle_rad - traj.contact_angle_rad) * 0.34
    assert 0.015 < past_m < 0.06
    msg = lim.check(lim.max_angle_rad + 0.01, 0.0)
    assert msg is not None and "link angle" in msg and "maximum compression" in msg
    assert lim.check(traj.start_angle_rad - 0.2, 0.0) is not None
    # A rebound is allowed up to the envelope's contact speed, not beyond.
    assert lim.check(0.0, -1.0 * v) is None
    assert "away from the target" in (lim.check(0.0, -2.0 * v) or "")
    assert lim.check(math.nan, 0.0) is not None and lim.check(-0.1, math.nan) is not None


def test_soft_limits_never_wider_than_the_configured_ones() -> None:
    cfg = fast_config()
    cfg.experiment.max_link_speed_rad_s = 0.5
    cfg.experiment.max_link_angle_rad = 0.01
    traj = Controller(cfg, "sda-sun", None, 1e-3).trajectory
    lim = SoftLimits.from_plan(cfg, traj, "sda-sun")
    assert lim.speed_limit_rad_s(0.0) == 0.5
    assert "experiment.max_link_speed_rad_s" in (lim.check(-0.01, 0.6) or "")
    assert lim.max_angle_rad == 0.01 and "experiment.max_link_angle_rad" in (lim.check(0.02, 0.0) or "")
