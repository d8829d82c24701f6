"""The fault matrix of issue 10: every fault against the simulated bench, one row each.

Each row says what was expected, what was observed, whether it passed, and the figures
that decided it (cycles to zero torque, contact speed, peak force, data lost, exit code,
the error text). The rows and their judging live in :mod:`dmadrive.experiments.fault_matrix`
(the fast ones also run as tests: tests/test_fault_matrix.py). Exit 0 only when every row
that ran passed.

    python scripts/fault_matrix.py [--fast] [--only NAME] [--json]

``--fast``: the rows CI runs (lockstep, fuzzing, bad configuration; not the real-time
signal rows). ``--only NAME``: the rows whose name contains NAME (case-insensitive; repeat).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from dmadrive import rt
from dmadrive.experiments.fault_matrix import ROWS, Row, run_rows


def _fmt(v: object, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def table(rows: list[Row]) -> str:
    lines = [
        f"{'fault':<48} {'pass':<5} {'cyc0':>4} {'v_c m/s':>7} {'peak N':>7} {'lost ms':>7} {'exit':>4} "
        f"{'wall s':>6}  observed"
    ]
    for r in rows:
        lines.append(
            f"{r.fault[:48]:<48} {'yes' if r.passed else 'NO':<5} {_fmt(r.cycles_to_zero_torque, 'd'):>4} "
            f"{_fmt(r.contact_speed_m_s, '.3f'):>7} {_fmt(r.peak_force_n, '.1f'):>7} "
            f"{_fmt(r.data_lost_ms, '.0f'):>7} {_fmt(r.exit_code, 'd'):>4} {r.wall_s:>6.1f}  {r.observed}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    parser.add_argument("--fast", action="store_true", help="only the rows CI runs")
    parser.add_argument("--only", action="append", default=[], metavar="NAME", help="rows whose name contains NAME")
    parser.add_argument("--json", action="store_true", help='print {"rows": [...], "pass": bool}')
    args = parser.parse_args(argv)
    specs = [
        s
        for s in ROWS
        if (not args.fast or s.fast) and (not args.only or any(o.lower() in s.name.lower() for o in args.only))
    ]
    if not specs:
        print(f"error: --only: no row matches {args.only!r}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="fault-matrix-") as out:
        rows = rt.run(run_rows(specs, Path(out)))
    ok = all(r.passed for r in rows)
    if args.json:
        print(json.dumps({"rows": [r.as_dict() for r in rows], "pass": ok}, default=str))
    else:
        print(table(rows))
        print(f"\n{sum(r.passed for r in rows)} of {len(rows)} rows pass")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
