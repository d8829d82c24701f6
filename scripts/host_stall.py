"""Host stalls against the firmware with and without its safety envelope (lockstep).

For each mode and period, stalls of 5, 20, 50 and 200 ms starting while accelerating, while
cruising, two cycles and one cycle before the cut-off; each trial judged by the simulated
plant (contact speed at first touch, PRMS peak over the trial and a 1 s coast). Prints the
worst ratios per setting and a table; ``--json`` prints ``{"rows": [...]}``. Exit 0 when
every row with the envelope is within issue 10's limits (contact <= 1.10 x planned speed,
peak <= 1.15 x the passive model's at the planned speed).

    python scripts/host_stall.py [--watchdog-cycles N] [--json]

``--watchdog-cycles 20`` is main's old setting (20 cycles at every period: 100 ms at 5 ms).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from dmadrive import rt
from dmadrive.config import Config, load_config
from dmadrive.control import Controller
from dmadrive.errors import UserError
from dmadrive.experiments.stall_check import StallOutcome, run_stall_trial
from dmadrive.model.params import Mode

SETTINGS = [
    (Mode.SDA_SUN, None, 1e-3),
    (Mode.SDA_RING, None, 1e-3),
    (Mode.DMA, None, 1e-3),
    (Mode.SDA_SUN, None, 5e-3),
    (Mode.DMA, None, 5e-3),
]
STALLS_MS = (5, 20, 50, 200)


def points(mode: Mode, gamma: float | None, period_s: float) -> dict[str, float]:
    traj = Controller(Config(), mode, gamma, period_s).trajectory
    return {
        "accel": 0.3 * traj.accel_time_s,
        "cruise": 0.5 * (traj.accel_time_s + traj.t_cutoff_s),
        "cut-2T": traj.t_cutoff_s - 2 * period_s,
        "cut-1T": traj.t_cutoff_s - period_s,
    }


async def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--watchdog-cycles", type=int, default=None, help="override [controller] watchdog_ms")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    cfg = Config()
    if args.watchdog_cycles is not None:
        try:
            cfg = load_config(None, {"controller": {"watchdog_cycles": args.watchdog_cycles}})
        except UserError as exc:
            parser.error(str(exc))  # one line, exit 2
    out = Path(tempfile.mkdtemp(prefix="host-stall-"))
    rows: list[tuple[str, StallOutcome]] = []
    for mode, gamma, period_s in SETTINGS:
        for envelope in (False, True):
            for name, at_s in points(mode, gamma, period_s).items():
                for stall_ms in STALLS_MS:
                    o = await run_stall_trial(cfg, mode, gamma, period_s, stall_ms, at_s, out, envelope=envelope)
                    rows.append((name, o))
    ok = all(o.safe for _, o in rows if o.envelope)
    if args.json:
        print(json.dumps({"rows": [{"point": n, **o.as_dict()} for n, o in rows], "pass": ok}, default=str))
        return 0 if ok else 1
    print(f"{'setting':<16} {'envelope':>8} {'worst v/v_plan':>14} {'worst F/F_model':>15} {'unsafe rows':>11}")
    for mode, _, period_s in SETTINGS:
        for envelope in (False, True):
            sel = [o for _, o in rows if o.mode == mode.value and o.period_s == period_s and o.envelope == envelope]
            v = max((o.speed_ratio for o in sel if o.speed_ratio == o.speed_ratio), default=float("nan"))
            f = max(o.force_ratio for o in sel)
            bad = sum(not o.safe for o in sel)
            print(
                f"{mode.value + f' {period_s * 1e3:g} ms':<16} {'on' if envelope else 'off':>8} {v:>14.3f} "
                f"{f:>15.3f} {bad:>5}/{len(sel)}"
            )
    print()
    print(
        f"{'setting':<16} {'env':>3} {'point':>6} {'stall':>6} {'status':>9} {'v_c m/s':>8} {'peak N':>7} "
        f"{'model N':>7} {'safe':>5}"
    )
    for name, o in rows:
        print(
            f"{o.mode + f' {o.period_s * 1e3:g} ms':<16} {'on' if o.envelope else 'off':>3} {name:>6} "
            f"{o.stall_ms:>4g}ms {o.status:>9} {o.contact_speed_m_s:>8.3f} {o.peak_force_n:>7.1f} "
            f"{o.model_peak_force_n:>7.1f} {o.safe!s:>5}"
        )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(rt.run(main()))
