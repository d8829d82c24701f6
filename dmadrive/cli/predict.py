"""``dmadrive predict``, ``dmadrive sweep`` and ``dmadrive safe-speed``: the collision
models of MODEL.md on the command line (issue 2 §4)."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import typer

from ..config import Config
from ..errors import UserError
from ..model import Mode
from ..model.collision import CollisionResult
from ..model.params import LinkParams, MotorParams, PaddingParams, TargetParams
from ..model.scenario import MODELS, CollisionCase, bench_case, falling_mass_case, run_case, single_drive_case
from ..model.sweep import closed_form_sweep, sweep_collisions
from ..safety import (
    body_region,
    check_peak,
    permissible_speed_m_s,
    reduced_mass_kg,
    region_target,
    simulated_permissible_speed_m_s,
)
from . import app
from .common import CONFIG_OPTION, JSON_OPTION, echo_json, get_config, parse_float_list, require_positive

# The study's falling-mass target (issue 2 §4); a --config file's [target] replaces them.
DEFAULT_TARGET = TargetParams(k_h=50_000.0, m_h=0.46, k_d=330_000.0, c_d=34.0)
MODES = ("dma", "sda-sun", "sda-ring", "sda")


# --------------------------------------------------------------------------- shared options


def _mode_option() -> Any:
    return typer.Option(
        None, "--mode", help="dma | sda-sun | sda-ring | sda: the bench's link and actuator (not with --mass)."
    )


PAYLOAD = typer.Option(None, "--payload", help="M_pl at the tip, kg (bench modes; default: the config's).")
GAMMA = typer.Option(None, "--gamma", help="internal speed ratio γ in [0, 1] (dma; default γ_opt).")
FRICTION = typer.Option(True, "--friction/--no-friction", help="actuator friction at the tip (bench modes).")
M_H = typer.Option(None, "--m-h", help="PRMS plate mass m_h, kg (default 0.46).")
K_D = typer.Option(None, "--k-d", help="soft layer stiffness k_d, N/m (default 330000).")
C_D = typer.Option(None, "--c-d", help="soft layer damping c_d, N·s/m (default 34).")
PADDING = typer.Option(
    None, "--padding", help="padding stiffness k_r on the robot, N/m, in series with the soft layer."
)
PADDING_DAMPING = typer.Option(None, "--padding-damping", help="padding damping c_r, N·s/m (default: none of its own).")
GRAVITY = typer.Option(
    None, "--gravity/--no-gravity", help="gravity along the contact (default: on for --mass, off for bench modes)."
)
MOTOR_INERTIA = typer.Option(
    None, "--motor-inertia", help="--mode sda: motor inertia, kg·m² (default: the sun motor's)."
)
GEAR_RATIO = typer.Option(None, "--gear-ratio", help="--mode sda: gear ratio N (default: the sun path's).")
MOTOR_VISCOUS = typer.Option(0.0, "--motor-viscous", help="--mode sda: motor viscous friction, N·m·s/rad.")
MOTOR_COULOMB = typer.Option(0.0, "--motor-coulomb", help="--mode sda: motor Coulomb friction, N·m.")


@dataclass(frozen=True)
class _Robot:
    """What the options say about the robot, before the mass is known (sweep lists)."""

    mode: str | None
    payload_kg: float | None
    gamma: float | None
    friction: bool
    gravity: bool | None
    motor_inertia_kgm2: float | None
    gear_ratio: float | None
    motor_viscous_nms: float
    motor_coulomb_nm: float


def _check_robot_options(mass_given: bool, robot: _Robot) -> None:
    if mass_given and robot.mode is not None:
        raise UserError("--mass and --mode: give one of them (a falling mass, or the bench's link in a mode)")
    if robot.mode is not None and robot.mode not in MODES:
        raise UserError(f"--mode: must be one of {', '.join(MODES)}, got {robot.mode!r}")
    if robot.gamma is not None and not 0.0 <= robot.gamma <= 1.0:
        raise UserError(f"--gamma: must be within [0, 1], got {robot.gamma}")
    if robot.gamma is not None and robot.mode not in (None, "dma"):
        raise UserError(f"--gamma: applies to --mode dma only, not {robot.mode}")
    if mass_given and robot.gamma is not None:
        raise UserError("--gamma: applies to --mode dma only, not to a falling --mass")
    if mass_given and robot.payload_kg is not None:
        raise UserError("--payload: applies to the bench modes; a --mass is already the whole effective mass")
    if robot.payload_kg is not None and robot.payload_kg < 0:
        raise UserError(f"--payload: must be >= 0, got {robot.payload_kg}")
    sda_only = {"--motor-inertia": robot.motor_inertia_kgm2, "--gear-ratio": robot.gear_ratio}
    for name, value in sda_only.items():
        require_positive(value, name)
        if value is not None and robot.mode != "sda":
            raise UserError(f"{name}: applies to --mode sda only")
    for name, value in (("--motor-viscous", robot.motor_viscous_nms), ("--motor-coulomb", robot.motor_coulomb_nm)):
        if value < 0:
            raise UserError(f"{name}: must be >= 0, got {value}")
        if value and robot.mode != "sda":
            raise UserError(f"{name}: applies to --mode sda only")


def _link(cfg: Config, robot: _Robot) -> LinkParams:
    link = cfg.bench.link()
    if robot.payload_kg is not None:
        link = LinkParams(link.length_m, link.inertia_kgm2, robot.payload_kg)
    return link


def _robot_case(cfg: Config, robot: _Robot, mass_kg: float | None) -> CollisionCase:
    """The 1-DOF robot: a falling mass, or the bench's link in a mode."""
    try:
        if mass_kg is not None:
            require_positive(mass_kg, "--mass")
            return falling_mass_case(mass_kg, gravity=True if robot.gravity is None else robot.gravity)
        gravity = bool(robot.gravity)
        link = _link(cfg, robot)
        act = cfg.actuator.params()
        mode = robot.mode or cfg.experiment.mode.value
        if mode == "sda":
            return single_drive_case(
                link,
                act.sun.inertia_kgm2 if robot.motor_inertia_kgm2 is None else robot.motor_inertia_kgm2,
                act.sun.reduction if robot.gear_ratio is None else robot.gear_ratio,
                viscous_nms=robot.motor_viscous_nms,
                coulomb_nm=robot.motor_coulomb_nm,
                gravity=gravity,
            )
        gamma = robot.gamma if robot.gamma is not None else (cfg.experiment.gamma if mode == "dma" else None)
        return bench_case(act, link, Mode(mode), gamma=gamma, friction=robot.friction, gravity=gravity)
    except UserError:
        raise
    except ValueError as exc:  # the physics names the bad value; make it a user error
        raise UserError(str(exc)) from None


def _target(
    cfg_path: Path | None, cfg: Config, k_h: float | None, m_h: float | None, k_d: float | None, c_d: float | None
) -> TargetParams:
    base = cfg.target.params() if cfg_path is not None else DEFAULT_TARGET
    require_positive(k_h, "--k-h")
    require_positive(m_h, "--m-h")
    require_positive(k_d, "--k-d")
    if c_d is not None and c_d < 0:
        raise UserError(f"--c-d: must be >= 0, got {c_d}")
    return TargetParams(
        k_h=base.k_h if k_h is None else k_h,
        m_h=base.m_h if m_h is None else m_h,
        k_d=base.k_d if k_d is None else k_d,
        c_d=base.c_d if c_d is None else c_d,
    )


def _padding(k_r: float | None, c_r: float | None) -> PaddingParams | None:
    require_positive(k_r, "--padding")
    require_positive(c_r, "--padding-damping")
    if k_r is None:
        if c_r is not None:
            raise UserError("--padding-damping: needs --padding (the padding's stiffness)")
        return None
    return PaddingParams(k_r, c_r)


def _check_model(model: str) -> None:
    if model not in MODELS:
        raise UserError(f"--model: must be one of {', '.join(MODELS)}, got {model!r}")


def _target_json(t: TargetParams) -> dict[str, float]:
    return {"k_h_n_per_m": t.k_h, "m_h_kg": t.m_h, "k_d_n_per_m": t.k_d, "c_d_n_s_per_m": t.c_d}


def _padding_json(p: PaddingParams | None) -> dict[str, float | None] | None:
    return None if p is None else {"k_r_n_per_m": p.k_r, "c_r_n_s_per_m": p.c_r}


# --------------------------------------------------------------------------- predict


@app.command("predict")
def predict(
    mass: float = typer.Option(None, "--mass", help="a falling mass of this effective mass, kg (not with --mode)."),
    mode: str = _mode_option(),
    payload: float = PAYLOAD,
    gamma: float = GAMMA,
    friction: bool = FRICTION,
    k_h: float = typer.Option(
        None,
        "--k-h",
        help="PRMS spring stiffness k_h, N/m (default 50000, the falling-mass study's; `run` uses the bench's 10000).",
    ),
    m_h: float = M_H,
    k_d: float = K_D,
    c_d: float = C_D,
    speed: float = typer.Option(
        0.5, "--speed", help="speed at contact, m/s (0.5, the falling-mass study's; `run` uses 0.4)."
    ),
    padding: float = PADDING,
    padding_damping: float = PADDING_DAMPING,
    gravity: bool = GRAVITY,
    region: str = typer.Option(None, "--body-region", help="ISO/TS 15066 body region to check the peak against."),
    model: str = typer.Option("simulation", "--model", help="closed-form | simulation."),
    motor_inertia: float = MOTOR_INERTIA,
    gear_ratio: float = GEAR_RATIO,
    motor_viscous: float = MOTOR_VISCOUS,
    motor_coulomb: float = MOTOR_COULOMB,
    config: Path = CONFIG_OPTION,
    json_out: bool = JSON_OPTION,
) -> None:
    """Peak PRMS force of one collision: a falling --mass, or the bench's link in a --mode."""
    robot = _Robot(mode, payload, gamma, friction, gravity, motor_inertia, gear_ratio, motor_viscous, motor_coulomb)
    _check_robot_options(mass is not None, robot)
    _check_model(model)
    if not speed > 0:
        raise UserError(f"--speed: must be > 0, got {speed}")
    cfg = get_config(config)
    target = _target(config, cfg, k_h, m_h, k_d, c_d)
    pad = _padding(padding, padding_damping)
    region_ = body_region(region) if region is not None else None
    case = _robot_case(cfg, robot, mass)
    result: _Outcome | CollisionResult
    try:
        if model == "simulation" and case.mode in ("dma", "sda-sun", "sda-ring") and pad is None:
            result, dynamics = _two_dof(cfg, robot, case, target, speed), TWO_DOF
        else:
            result = run_case(case, target, speed, model=model, padding=pad)
            dynamics = ONE_MASS if model == "closed-form" else ONE_DOF
    except ValueError as exc:
        raise UserError(str(exc)) from None
    check = check_peak(result.peak_force_n, region_) if region_ is not None else None
    out = _predict_json(case, target, pad, speed, model, result, check, friction, dynamics)
    if json_out:
        echo_json(out)
    else:
        _print_prediction(out)


ONE_MASS = "one mass, continuous contact"
ONE_DOF = "1-DOF robot (γ fixed), switching contact"
TWO_DOF = "motor-side 2-DOF model (2), γ free, both motors' friction, switching contact"


@dataclass(frozen=True)
class _Outcome:
    peak_force_n: float
    time_to_peak_s: float
    contacts: int
    peak_contact_force_n: float


def _two_dof(cfg: Config, robot: _Robot, case: CollisionCase, target: TargetParams, speed: float) -> _Outcome:
    """A bench mode's passive collision with the motor-side model (2), MODEL.md §1: γ
    drifts from its initial value, both motors' friction act (none with --no-friction)."""
    from ..model.dynamics import simulate_passive_collision

    act = cfg.actuator.params()
    if not robot.friction:
        act = type(act)(
            MotorParams(act.sun.inertia_kgm2, act.sun.reduction, 0.0, 0.0),
            MotorParams(act.ring.inertia_kgm2, act.ring.reduction, 0.0, 0.0),
            act.carrier_inertia_kgm2,
        )
    link = _link(cfg, robot)
    r = simulate_passive_collision(
        act,
        link,
        target,
        mode=case.mode,
        v0_m_s=speed,
        gamma0=case.gamma if case.mode == "dma" else None,
        gravity=case.gravity,
    )
    return _Outcome(float(r.peak_force_n), float(r.time_to_peak_s), int(r.contacts), float(np.max(r.contact_force_n)))


def _predict_json(
    case: CollisionCase, target, pad, speed, model, result: CollisionResult | _Outcome, check, friction, dynamics: str
) -> dict[str, Any]:
    return {
        "peak_force_n": result.peak_force_n,
        "time_to_peak_s": result.time_to_peak_s,
        "robot_mass_kg": case.robot_mass_kg,
        "limit_n": None if check is None else check.limit_n,
        "within_limit": None if check is None else check.within_limit,
        "body_region": None if check is None else check.region,
        "model": model,
        "mode": case.mode,
        "gamma": case.gamma,
        "speed_m_s": speed,
        "gravity": case.gravity,
        "friction": friction if case.mode != "mass" else False,
        "tip_damping_n_s_per_m": case.damping_n_s_per_m,
        "tip_coulomb_n": case.coulomb_n,
        "target": _target_json(target),
        "padding": _padding_json(pad),
        "contacts": result.contacts,
        "peak_contact_force_n": result.peak_contact_force_n,
        "dynamics": dynamics,
    }


def _print_prediction(out: dict[str, Any]) -> None:
    t = out["target"]
    robot = "falling mass" if out["mode"] == "mass" else f"mode {out['mode']}"
    if out["gamma"] is not None:
        robot += f", γ = {out['gamma']:.3f}"
    lines = [
        f"robot      {robot}, m_r = {out['robot_mass_kg']:.2f} kg, {out['speed_m_s']:g} m/s, "
        f"gravity {'on' if out['gravity'] else 'off'}",
        f"friction   c_act = {out['tip_damping_n_s_per_m']:.1f} N·s/m, F_c = {out['tip_coulomb_n']:.1f} N at the tip",
        f"target     k_h = {t['k_h_n_per_m']:g} N/m, m_h = {t['m_h_kg']:g} kg, "
        f"k_d = {t['k_d_n_per_m']:g} N/m, c_d = {t['c_d_n_s_per_m']:g} N·s/m",
    ]
    if out["padding"] is not None:
        c_r = out["padding"]["c_r_n_s_per_m"]
        lines.append(
            f"padding    k_r = {out['padding']['k_r_n_per_m']:g} N/m" + (f", c_r = {c_r:g} N·s/m" if c_r else "")
        )
    lines.append(f"model      {out['model']} ({out['dynamics']}), {out['contacts']} contact phase(s)")
    lines.append(f"peak       {out['peak_force_n']:.1f} N  (PRMS spring force F_s)")
    lines.append(f"time       {_ms(out['time_to_peak_s'])} after first contact")
    if out["limit_n"] is not None:
        verdict = "within" if out["within_limit"] else "ABOVE"
        lines.append(f"limit      {out['limit_n']:.0f} N ({out['body_region']}, transient): {verdict} the limit")
    typer.echo("\n".join(lines))


def _ms(t_s: float) -> str:
    return "never (creeps to the static force)" if not math.isfinite(t_s) else f"{t_s * 1e3:.1f} ms"


# --------------------------------------------------------------------------- sweep


@app.command("sweep")
def sweep(
    mass: str = typer.Option(None, "--mass", help="comma list of falling masses, kg (default 5,12,20 without --mode)."),
    mode: str = _mode_option(),
    k_h: str = typer.Option("10000,50000,150000", "--k-h", help="comma list of PRMS stiffnesses k_h, N/m."),
    speed: str = typer.Option("0.2,0.5,1.0", "--speed", help="comma list of speeds at contact, m/s."),
    payload: float = PAYLOAD,
    gamma: float = GAMMA,
    friction: bool = FRICTION,
    m_h: float = M_H,
    k_d: float = K_D,
    c_d: float = C_D,
    padding: float = PADDING,
    padding_damping: float = PADDING_DAMPING,
    gravity: bool = GRAVITY,
    motor_inertia: float = MOTOR_INERTIA,
    gear_ratio: float = GEAR_RATIO,
    motor_viscous: float = MOTOR_VISCOUS,
    motor_coulomb: float = MOTOR_COULOMB,
    adaptive: bool = typer.Option(
        False, "--adaptive", help="simulate each case with solve_ivp instead of the vectorised exact sweep."
    ),
    csv_file: Path = typer.Option(None, "--csv", help="write the rows to this CSV file."),
    plot_file: Path = typer.Option(None, "--plot", help="write the study's style of figure to this PNG."),
    config: Path = CONFIG_OPTION,
    json_out: bool = JSON_OPTION,
) -> None:
    """Both models over a grid of masses (or a mode) × k_h × speeds, side by side."""
    robot = _Robot(mode, payload, gamma, friction, gravity, motor_inertia, gear_ratio, motor_viscous, motor_coulomb)
    _check_robot_options(mass is not None, robot)
    masses = parse_float_list(mass, "--mass") if mass is not None else ([5.0, 12.0, 20.0] if mode is None else [None])
    stiffness = parse_float_list(k_h, "--k-h")
    speeds = parse_float_list(speed, "--speed")
    for name, values in (("--mass", [m for m in masses if m is not None]), ("--k-h", stiffness), ("--speed", speeds)):
        for value in values:
            require_positive(value, name)
    cfg = get_config(config)
    base = _target(config, cfg, None, m_h, k_d, c_d)
    pad = _padding(padding, padding_damping)
    cases = [_robot_case(cfg, robot, m) for m in masses]
    grid = [(c, k, v) for c in cases for k in stiffness for v in speeds]
    m_r = np.array([c.robot_mass_kg for c, _, _ in grid])
    kh = np.array([k for _, k, _ in grid])
    v0 = np.array([v for _, _, v in grid])
    c_act = np.array([c.damping_n_s_per_m for c, _, _ in grid])
    coulomb = np.array([c.coulomb_n for c, _, _ in grid])
    grav = cases[0].gravity
    # a falling mass weighs m_r g (None: the models' own form); the bench link its payload
    weight = None if cases[0].weight_n is None else np.array([c.weight_n for c, _, _ in grid])
    common: dict[str, Any] = dict(  # keyword arguments shared by both models' sweeps
        m_h_kg=base.m_h,
        k_d_n_per_m=base.k_d,
        c_d_n_s_per_m=base.c_d,
        gravity=grav,
        coulomb_n=coulomb,
        padding=pad,
        weight_n=weight,
    )
    cf_peak, cf_time = closed_form_sweep(m_r, kh, v0, c_extra_n_s_per_m=c_act, **common)
    sim_peak, sim_time, contacts = _simulate_grid(grid, base, pad, m_r, kh, v0, c_act, common, adaptive, json_out)
    rows: list[dict[str, Any]] = []
    for i, (case, k, v) in enumerate(grid):
        rows.append(
            {
                "robot_mass_kg": case.robot_mass_kg,
                "mode": case.mode,
                "k_h_n_per_m": k,
                "speed_m_s": v,
                "closed_form": {"peak_force_n": float(cf_peak[i]), "time_to_peak_s": float(cf_time[i])},
                "simulation": {
                    "peak_force_n": float(sim_peak[i]),
                    "time_to_peak_s": float(sim_time[i]),
                    "contacts": int(contacts[i]),
                },
                "force_diff_pct": _pct(cf_peak[i], sim_peak[i]),
                "time_diff_pct": _pct(cf_time[i], sim_time[i]),
            }
        )
    out = {
        "rows": rows,
        "mae_force_pct": _mean_abs([r["force_diff_pct"] for r in rows]),
        "mae_time_pct": _mean_abs([r["time_diff_pct"] for r in rows]),
        "max_force_diff_pct": _max_abs([r["force_diff_pct"] for r in rows]),
        "max_time_diff_pct": _max_abs([r["time_diff_pct"] for r in rows]),
        "gravity": grav,
        "target": _target_json(base) | {"k_h_n_per_m": None},
        "padding": _padding_json(pad),
        "simulation": "solve_ivp per case" if adaptive else "vectorised exact piecewise-linear sweep",
        "dynamics": ONE_DOF,  # a bench mode's robot is its 1-DOF reduction here (predict: 2-DOF)
    }
    if csv_file is not None:
        _write_csv(csv_file, rows)
    if plot_file is not None:
        _plot(plot_file, rows, grav)
    if json_out:
        echo_json(out)
    else:
        _print_sweep(out)


def _simulate_grid(grid, base: TargetParams, pad, m_r, kh, v0, c_act, common, adaptive: bool, quiet: bool):
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    # The bar goes to stderr so that --json output stays one clean object on stdout.
    progress = Progress(
        TextColumn("simulating {task.fields[n]} cases"),
        BarColumn(),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        transient=True,
    )
    with progress:
        task = progress.add_task("sweep", total=1.0, n=len(grid))
        if not adaptive:
            try:
                r = sweep_collisions(
                    m_r, kh, v0, c_act_n_s_per_m=c_act, progress=lambda f: progress.update(task, completed=f), **common
                )
            except ValueError as exc:
                raise UserError(str(exc)) from None
            return r.peak_force_n, r.time_to_peak_s, r.contacts
        peak, time_, contacts = np.empty(len(grid)), np.empty(len(grid)), np.empty(len(grid), dtype=int)
        for i, (case, k, v) in enumerate(grid):
            t = TargetParams(k_h=k, m_h=base.m_h, k_d=base.k_d, c_d=base.c_d)
            res = run_case(case, t, v, model="simulation", padding=pad)
            peak[i], time_[i], contacts[i] = res.peak_force_n, res.time_to_peak_s, res.contacts
            progress.update(task, completed=(i + 1) / len(grid))
        return peak, time_, contacts


def _pct(model_value: float, reference: float) -> float:
    if not (math.isfinite(model_value) and math.isfinite(reference)) or reference == 0:
        return math.nan
    return 100.0 * (model_value - reference) / reference


def _mean_abs(values: list[float]) -> float:
    finite = [abs(v) for v in values if math.isfinite(v)]
    return sum(finite) / len(finite) if finite else math.nan


def _max_abs(values: list[float]) -> float:
    finite = [abs(v) for v in values if math.isfinite(v)]
    return max(finite) if finite else math.nan


def _print_sweep(out: dict[str, Any]) -> None:
    from rich import box
    from rich.console import Console
    from rich.table import Table

    table = Table(
        title="closed form vs switching simulation: peak of the PRMS spring force F_s",
        caption="m_r kg, k_h kN/m, v m/s, F N, t ms from first contact; "
        "Δ = closed form − simulation, in % of the simulation",
        box=box.SIMPLE_HEAD,
    )
    for col in ("m_r", "k_h", "v", "F closed", "t closed", "F sim", "t sim", "contacts", "ΔF %", "Δt %"):
        table.add_column(col, justify="right", no_wrap=True)
    for r in out["rows"]:
        cf, sim = r["closed_form"], r["simulation"]
        table.add_row(
            f"{r['robot_mass_kg']:.2f}",
            f"{r['k_h_n_per_m'] / 1e3:g}",
            f"{r['speed_m_s']:g}",
            f"{cf['peak_force_n']:.1f}",
            _ms_short(cf["time_to_peak_s"]),
            f"{sim['peak_force_n']:.1f}",
            _ms_short(sim["time_to_peak_s"]),
            str(sim["contacts"]),
            f"{r['force_diff_pct']:+.1f}",
            f"{r['time_diff_pct']:+.1f}",
        )
    console = Console()
    if not console.is_terminal:  # piped: do not squeeze the table into 80 columns
        console = Console(width=120)
    console.print(table)
    console.print(
        f"mean |ΔF| {out['mae_force_pct']:.2f} % (max {out['max_force_diff_pct']:.1f} %), "
        f"mean |Δt| {out['mae_time_pct']:.2f} % (max {out['max_time_diff_pct']:.1f} %); "
        f"gravity {'on' if out['gravity'] else 'off'}"
    )


def _ms_short(t_s: float) -> str:
    return "inf" if not math.isfinite(t_s) else f"{t_s * 1e3:.1f}"


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    fields = [
        "robot_mass_kg", "mode", "k_h_n_per_m", "speed_m_s",
        "closed_form_peak_force_n", "closed_form_time_to_peak_s",
        "simulation_peak_force_n", "simulation_time_to_peak_s", "simulation_contacts",
        "force_diff_pct", "time_diff_pct",
    ]  # fmt: skip
    try:
        with path.open("w", newline="", encoding="utf-8") as f:
            w = csv.DictWriter(f, fieldnames=fields)
            w.writeheader()
            for r in rows:
                w.writerow(
                    {
                        "robot_mass_kg": r["robot_mass_kg"],
                        "mode": r["mode"],
                        "k_h_n_per_m": r["k_h_n_per_m"],
                        "speed_m_s": r["speed_m_s"],
                        "closed_form_peak_force_n": r["closed_form"]["peak_force_n"],
                        "closed_form_time_to_peak_s": r["closed_form"]["time_to_peak_s"],
                        "simulation_peak_force_n": r["simulation"]["peak_force_n"],
                        "simulation_time_to_peak_s": r["simulation"]["time_to_peak_s"],
                        "simulation_contacts": r["simulation"]["contacts"],
                        "force_diff_pct": r["force_diff_pct"],
                        "time_diff_pct": r["time_diff_pct"],
                    }
                )
    except OSError as exc:
        raise UserError(f"--csv: cannot write {path}: {exc.strerror}") from None


def _plot(path: Path, rows: list[dict[str, Any]], gravity: bool) -> None:
    """The study's figure: peak force and time to peak against the mass (or k_h for one
    mass), a line per k_h (or speed), one column per speed; solid the simulation, dashed
    the closed form."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    masses = sorted({r["robot_mass_kg"] for r in rows})
    speeds = sorted({r["speed_m_s"] for r in rows})
    by_mass = len(masses) > 1
    x_key, x_label = (
        ("robot_mass_kg", "robot mass m_r (kg)") if by_mass else ("k_h_n_per_m", "PRMS stiffness k_h (kN/m)")
    )
    line_key = "k_h_n_per_m" if by_mass else "speed_m_s"
    panels = speeds if by_mass else [None]
    fig, axes = plt.subplots(2, len(panels), figsize=(4.2 * len(panels), 6.4), squeeze=False, sharex=True)
    for col, v in enumerate(panels):
        sel = [r for r in rows if v is None or r["speed_m_s"] == v]
        lines = sorted({r[line_key] for r in sel})
        for j, lv in enumerate(lines):
            pts = sorted((r for r in sel if r[line_key] == lv), key=lambda r: r[x_key])
            x = np.array([r[x_key] for r in pts]) / (1.0 if by_mass else 1e3)
            color = f"C{j % 10}"
            label = f"k_h {lv / 1e3:g} kN/m" if by_mass else f"{lv:g} m/s"
            for row, key, scale in ((0, "peak_force_n", 1.0), (1, "time_to_peak_s", 1e3)):
                ax = axes[row][col]
                ax.plot(
                    x, [r["simulation"][key] * scale for r in pts], "-o", color=color, ms=3, label=label + " simulation"
                )
                ax.plot(
                    x, [r["closed_form"][key] * scale for r in pts], "--", color=color, label=label + " closed form"
                )
        axes[0][col].set_title(f"v₀ = {v:g} m/s" if v is not None else f"m_r = {masses[0]:.2f} kg")
        axes[1][col].set_xlabel(x_label)
    axes[0][0].set_ylabel("peak force F_s (N)")
    axes[1][0].set_ylabel("time to peak (ms)")
    axes[0][-1].legend(fontsize=7)
    fig.suptitle(f"closed form (dashed) vs switching simulation (solid), gravity {'on' if gravity else 'off'}")
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=110)
    except OSError as exc:
        raise UserError(f"--plot: cannot write {path}: {exc.strerror}") from None
    finally:
        plt.close(fig)


# --------------------------------------------------------------------------- safe-speed


@app.command("safe-speed")
def safe_speed(
    mass: float = typer.Option(..., "--mass", help="effective robot mass m_R at the contact point, kg."),
    region: str = typer.Option(..., "--body-region", help="ISO/TS 15066 body region (e.g. hand, chest, skull)."),
    gravity: bool = typer.Option(
        False,
        "--gravity/--no-gravity",
        help="gravity along the contact in the simulation (default off: the ISO formula has none).",
    ),
    json_out: bool = JSON_OPTION,
) -> None:
    """Permissible speed for a transient contact: ISO/TS 15066 Annex A and the switching simulation."""
    require_positive(mass, "--mass")
    reg = body_region(region)
    target = region_target(reg, DEFAULT_TARGET)
    iso = permissible_speed_m_s(reg, mass)
    simulated = simulated_permissible_speed_m_s(mass, reg, target=target, gravity=gravity)
    out = {
        "iso_speed_m_s": iso,
        "simulated_speed_m_s": simulated,
        "limit_n": reg.transient_limit_n,
        "robot_mass_kg": mass,
        "reduced_mass_kg": reduced_mass_kg(reg.effective_mass_kg, mass),
        "region": {
            "name": reg.name,
            "description": reg.description,
            "stiffness_n_per_m": reg.stiffness_n_per_m,
            "effective_mass_kg": reg.effective_mass_kg,
            "quasi_static_limit_n": reg.quasi_static_limit_n,
            "transient_limit_n": reg.transient_limit_n,
        },
        "target": _target_json(target),
        "gravity": gravity,
    }
    if json_out:
        echo_json(out)
        return
    sim = "none up to 50 m/s" if simulated is None else f"{simulated:.3f} m/s"
    typer.echo(
        "\n".join(
            [
                f"region     {reg.name} ({reg.description}): K = {reg.stiffness_n_per_m / 1e3:g} N/mm, "
                f"m_H = {reg.effective_mass_kg:g} kg",
                f"limit      {reg.transient_limit_n:.0f} N transient ({reg.quasi_static_limit_n:.0f} N quasi-static)",
                f"robot      m_R = {mass:g} kg, μ = {out['reduced_mass_kg']:.3f} kg",
                f"ISO        {iso:.3f} m/s  (v = F_max / √(μ K))",
                f"simulated  {sim}  (PRMS with k_h = K, m_h = {target.m_h:g} kg, soft layer {target.k_d:g} N/m, "
                f"{target.c_d:g} N·s/m; gravity {'on' if gravity else 'off'})",
            ]
        )
    )
