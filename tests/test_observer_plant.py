"""Controller + observer in closed loop with the simulated bench's plant (no bus in between).

The plant (sim_backend.plant.DmaPlant) integrates the motor-side DMA model with the PRMS
contact, a lagging current loop, current noise and an encoder, independently of this
package's control code: these tests check that what the synthetic bench showed also holds
against it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dmadrive.config import Config
from dmadrive.control import Controller, MotorMeasurement
from dmadrive.observer import CollisionObserver, detection_report

plant_mod = pytest.importorskip(
    "sim_backend.plant", reason="sim_backend.plant (the simulated plant) is not in this tree yet"
)

FORCE_SAMPLES_PER_PERIOD = 5


def _run(mode: str, period_s: float, after_contact_s: float = 0.08) -> dict:
    # The exact bench: these tests check the observer's algebra against a plant that is its model.
    cfg = Config(experiment=dict(mode=mode, period_ms=period_s * 1e3), sim=dict(ideal=True))
    locked = {"sda-sun": "ring", "sda-ring": "sun"}.get(mode)
    plant = plant_mod.DmaPlant(cfg, locked=locked)
    ctl = Controller(cfg, mode, None, period_s)
    obs = CollisionObserver(cfg, mode, period_s)
    kt = (cfg.actuator.sun.torque_constant_nm_per_a, cfg.actuator.ring.torque_constant_nm_per_a)
    out: dict = {"t": [], "est": [], "tau": [], "force_t": [], "force": [], "contact_speed_m_s": math.nan}
    k = 0
    while k * period_s < ctl.trajectory.t_contact_s + after_contact_s:
        t = plant.t_s
        sun = MotorMeasurement(*plant.sun_axis.measure())
        ring = MotorMeasurement(*plant.ring_axis.measure())
        tau = ctl.update(t, sun, ring)
        out["est"].append(obs.update(t, sun, ring, *tau))
        plant.sun_axis.command_current(tau[0] / kt[0])
        plant.ring_axis.command_current(tau[1] / kt[1])
        times = [t + period_s * (j + 1) / FORCE_SAMPLES_PER_PERIOD for j in range(FORCE_SAMPLES_PER_PERIOD)]
        out["force"] += list(plant.step(period_s, times))
        out["force_t"] += times
        out["t"].append(t)
        out["tau"].append(tau)
        if math.isnan(out["contact_speed_m_s"]) and plant.first_contact_t_s is not None:
            out["contact_speed_m_s"] = plant.tip_speed_m_s  # within a period of the touch
        k += 1
    out["first_contact_s"] = plant.first_contact_t_s
    out["report"] = detection_report(obs.detected_at_s, plant.first_contact_t_s, out["force_t"], out["force"])
    out["controller"] = ctl
    return out


@pytest.fixture(scope="module")
def sda_sun_1ms() -> dict:
    return _run("sda-sun", 1e-3)


def test_sda_sun_approach_on_the_plant_is_quiet_then_detects(sda_sun_1ms: dict) -> None:
    r = sda_sun_1ms
    t = np.array(r["t"])
    est = np.array(r["est"])
    assert r["first_contact_s"] is not None
    assert np.abs(est[t <= r["first_contact_s"]]).max() <= 10.0
    rep = r["report"]
    assert rep.detected and not rep.false_alarm
    assert 0.0 < rep.delay_s < 0.010
    # detected early: the PRMS has seen only a small part of the peak by then
    assert rep.force_at_detection_n < 0.25 * max(r["force"])


def test_sda_sun_on_the_plant_hits_passively_near_the_commanded_speed(sda_sun_1ms: dict) -> None:
    r = sda_sun_1ms
    tau = np.abs(np.array(r["tau"]))
    assert np.all(tau[:, 1] == 0.0)  # ring locked
    cut = r["controller"].cutoff
    assert cut.active and cut.cut_at_s is not None
    t = np.array(r["t"]) - r["t"][0]
    after = t >= cut.cut_at_s
    assert np.all(tau[after] == 0.0) and tau[~after, 0].max() > 0.0
    assert 0.9 * 0.4 < r["contact_speed_m_s"] < 0.4


def test_detection_on_the_plant_is_later_at_5_ms(sda_sun_1ms: dict) -> None:
    slow = _run("sda-sun", 5e-3)
    assert slow["report"].delay_s > sda_sun_1ms["report"].delay_s
    assert slow["report"].force_at_detection_n > sda_sun_1ms["report"].force_at_detection_n
    t = np.array(slow["t"])
    assert np.abs(np.array(slow["est"])[t <= slow["first_contact_s"]]).max() <= 10.0
