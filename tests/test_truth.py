"""The simulated bench is not its own model (sim_backend/truth.py, the non-ideal plant), and
the host never learns its true values."""

from __future__ import annotations

import ast
import asyncio
import json
import math
from pathlib import Path

import numpy as np
import pytest

from dmadrive.config import Config, load_config
from dmadrive.experiments.trial import TrialSpec, run_trial
from dmadrive.model import Mode, mass_matrix
from sim_backend.plant import DmaPlant
from sim_backend.truth import draw_truth

ROOT = Path(__file__).resolve().parents[1]
TODAY = json.loads((Path(__file__).parent / "data" / "campaign_ideal_851a7d5.json").read_text())


def test_the_draw_is_within_tolerance_repeatable_and_not_nominal() -> None:
    cfg = Config()
    a, b = draw_truth(cfg), draw_truth(cfg)
    assert a == b
    other = draw_truth(load_config(None, {"sim": {"truth_seed": 1}}))
    assert other != a
    s = cfg.sim
    for role in ("sun", "ring"):
        nom, true = getattr(cfg.actuator, role), getattr(a, role)
        for field, tol in (
            ("inertia_kgm2", s.inertia_tolerance),
            ("coulomb_nm", s.coulomb_tolerance),
            ("viscous_nms", s.viscous_tolerance),
            ("torque_constant_nm_per_a", s.torque_constant_tolerance),
        ):
            ratio = getattr(true, field) / getattr(nom, field)
            assert abs(ratio - 1.0) <= tol
            assert ratio != 1.0, f"{role}.{field} was not drawn"
        assert abs(true.current_offset_a) <= s.current_offset_a and true.current_offset_a != 0.0
        assert true.cogging_nm == s.cogging_torque_nm


def test_ideal_draws_the_nominal_bench() -> None:
    cfg = load_config(None, {"sim": {"ideal": True}})
    t = draw_truth(cfg)
    assert t.ideal and not t.cogs
    assert t.actuator(cfg.actuator.params()) == cfg.actuator.params()
    assert t.sun.torque_constant_nm_per_a == cfg.actuator.sun.torque_constant_nm_per_a
    assert t.sun.current_offset_a == t.ring.current_offset_a == 0.0


def test_the_noise_seed_keeps_the_bench_unit() -> None:
    # Repeats change sim.seed (the noise); the bench they run on stays the same unit.
    assert draw_truth(load_config(None, {"sim": {"seed": 5}})) == draw_truth(Config())


def test_building_the_bench_leaves_the_host_config_nominal() -> None:
    cfg = Config()
    before = cfg.model_dump()
    plant = DmaPlant(cfg, locked="ring")
    assert cfg.model_dump() == before
    assert plant.true_params.sun.inertia_kgm2 != cfg.actuator.sun.inertia_kgm2


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names |= {f"{node.module}.{a.name}" for a in node.names}
    return names


def test_no_host_module_reads_the_true_values() -> None:
    # The host side is dmadrive/: it may choose the simulated backend (backend.py imports
    # sim_backend.bench), but nothing there imports the draw or touches the plant's truth.
    offenders = []
    for path in sorted((ROOT / "dmadrive").rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        if any(n.startswith(("sim_backend.truth", "sim_backend.plant")) for n in _imports(path)):
            offenders.append(f"{path.relative_to(ROOT)} imports the plant or its truth")
        for word in ("true_params", "draw_truth", "BenchTruth"):
            if word in text:
                offenders.append(f"{path.relative_to(ROOT)} mentions {word}")
    assert offenders == []


def test_the_plant_moves_with_the_true_torque_constant_and_inertia() -> None:
    # Frictionless, no lag, no cogging: the acceleration under a current step is
    # M_true⁻¹ k_t,true i, not what the nominal values predict.
    cfg = load_config(
        None,
        {
            "actuator": {
                "sun": {"coulomb_nm": 0.0, "viscous_nms": 0.0},
                "ring": {"coulomb_nm": 0.0, "viscous_nms": 0.0},
            },
            "sim": {
                "current_loop_tau_s": 0.0,
                "current_noise_a": 0.0,
                "encoder_counts_per_rev": 0,
                "cogging_torque_nm": 0.0,
                "velocity_window_s": 0.0,
            },
            "bench": {"start_angle_rad": -0.9},
        },
    )
    plant = DmaPlant(cfg)
    truth = plant.true_params
    i = np.array([0.3, 0.2])
    plant.sun_axis.command_current(float(i[0]))
    plant.ring_axis.command_current(float(i[1]))
    for _ in range(20):
        plant.step(1e-3)
    kt = np.array([truth.sun.torque_constant_nm_per_a, truth.ring.torque_constant_nm_per_a])
    acc = np.linalg.solve(mass_matrix(truth.actuator(cfg.actuator.params()), cfg.bench.link_inertia_kgm2), kt * i)
    speeds = np.array([plant.sun_axis.measure()[1], plant.ring_axis.measure()[1]])
    assert speeds == pytest.approx(acc * 0.02, rel=1e-9)
    nominal = np.linalg.solve(
        mass_matrix(cfg.actuator.params(), cfg.bench.link_inertia_kgm2),
        np.array([cfg.actuator.sun.torque_constant_nm_per_a, cfg.actuator.ring.torque_constant_nm_per_a]) * i,
    )
    assert not np.allclose(speeds, nominal * 0.02, rtol=1e-3)


@pytest.mark.parametrize("period_s", [1e-3, 2e-3, 5e-3])
def test_the_drive_reports_speed_from_two_quantised_readings(period_s: float) -> None:
    counts = 4096
    cfg = load_config(
        None,
        {
            "sim": {"encoder_counts_per_rev": counts, "velocity_window_s": 1e-3},
            "experiment": {"period_ms": period_s * 1e3},
        },
    )
    plant = DmaPlant(cfg)
    assert plant.sun_axis.measure()[1] == 0.0  # at rest before the first period
    plant.sun_axis.command_current(1.0)
    q = 2 * math.pi / counts
    seen = set()
    for _ in range(30):
        plant.step(period_s)
        before = plant.dynamics.motor_state(0)[1]
        speed = plant.sun_axis.measure()[1]
        # a whole number of counts over the 1 ms window
        counts_moved = speed * 1e-3 / q
        assert counts_moved == pytest.approx(round(counts_moved), abs=1e-6)
        seen.add(speed)
        # within one count per window (plus the window's lag) of the true speed
        assert abs(speed - before) < q / 1e-3 + abs(before) * 0.5
    assert len(seen) > 5
    ideal = DmaPlant(load_config(None, {"sim": {"ideal": True}}))
    ideal.sun_axis.command_current(1.0)
    ideal.step(1e-3)
    assert ideal.sun_axis.measure()[1] == ideal.dynamics.motor_state(0)[1]


def test_the_current_sensor_reads_with_its_offset() -> None:
    cfg = load_config(None, {"sim": {"current_noise_a": 0.0}})
    plant = DmaPlant(cfg)
    plant.step(1e-3)
    assert plant.sun_axis.measure()[2] == pytest.approx(plant.true_params.sun.current_offset_a, abs=1e-12)
    assert plant.ring_axis.measure()[2] == pytest.approx(plant.true_params.ring.current_offset_a, abs=1e-12)


def test_cogging_pulls_a_frictionless_rotor_toward_its_detents() -> None:
    # No friction, no current: only cogging acts, so a rotor starting off a detent moves,
    # and the ideal bench's rotor does not.
    base = {
        "actuator": {"sun": {"coulomb_nm": 0.0, "viscous_nms": 0.0}, "ring": {"coulomb_nm": 0.0, "viscous_nms": 0.0}},
        "sim": {"current_offset_a": 0.0, "current_noise_a": 0.0},
    }
    plant = DmaPlant(load_config(None, base))
    ideal = DmaPlant(load_config(None, {**base, "sim": {**base["sim"], "ideal": True}}))
    for p in (plant, ideal):
        for _ in range(5):
            p.step(1e-3)
    t = plant.true_params.sun
    theta = plant.truth()["sun_angle_rad"]
    assert t.cogging_torque_nm(theta) != 0.0
    assert plant.truth()["sun_speed_rad_s"] != 0.0 or plant.truth()["ring_speed_rad_s"] != 0.0
    assert ideal.truth()["sun_speed_rad_s"] == 0.0 and ideal.truth()["ring_speed_rad_s"] == 0.0


# A quarter of the campaign of commit 851a7d5 (before the non-ideal bench and the reaction
# option), chosen to cover each mode and period; the whole list is in the data file.
TODAY_SUBSET = [("sda-sun", None, 0.001), ("sda-ring", None, 0.002), ("dma", 0.8, 0.001), ("dma", 0.2, 0.005)]


@pytest.mark.parametrize(("mode", "gamma", "period_s"), TODAY_SUBSET)
def test_ideal_with_cutoff_gives_back_todays_campaign_figures(
    tmp_path: Path, mode: str, gamma: float | None, period_s: float
) -> None:
    want = next(t for t in TODAY["trials"] if (t["mode"], t["gamma"], t["period_s"]) == (mode, gamma, period_s))
    cfg = load_config(None, {"sim": {"ideal": True}, "experiment": {"reaction": "cutoff"}})
    got = asyncio.run(run_trial(cfg, TrialSpec(Mode(mode), gamma, period_s), tmp_path))
    assert got.status == "completed"
    assert got.cycles == want["cycles"]
    for key in ("peak_force_n", "time_to_peak_s", "detection_delay_s", "contact_speed_m_s"):
        assert math.isclose(getattr(got, key), want[key], rel_tol=1e-9, abs_tol=1e-12), key


def test_the_mean_cogging_over_a_sweep_gives_the_ripples_impulse() -> None:
    t = draw_truth(Config()).sun
    a0, a1 = 0.3, 0.3 + 0.35  # 1 ms at 350 rad/s: more than one ripple period (n = 24)
    xs = np.linspace(a0, a1, 20001)
    want = float(np.mean([t.cogging_torque_nm(x) for x in xs]))
    assert t.mean_cogging_torque_nm(a0, a1) == pytest.approx(want, abs=1e-3 * t.cogging_nm)
    assert t.mean_cogging_torque_nm(a0, a0) == pytest.approx(t.cogging_torque_nm(a0))
