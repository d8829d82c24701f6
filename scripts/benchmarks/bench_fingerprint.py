"""Fingerprints of the simulated bench alone over 16 configurations: a check that a speed-up
of the bench (plant, controllers, PRMS device) left its output unchanged, bit for bit.

lockstep_fingerprint.py covers two whole trials at the default configuration; the bench
has paths those trials never take (gravity re-evaluated every sub-step on a tilted bench,
other periods and sub-step counts, a shorter velocity window, no current-loop lag, the ideal
bench, wire and serial faults, a stiff target). Each case here boots the bench, enables
both controllers and sends one COMMAND a cycle from a scripted host: speed control toward
the target on the plant's truth, zero torque from just before contact (a passive impact),
then a small push back (a stuck motor under a steady torque). Per case it prints a SHA-256
of every frame toward the host (id, data, timestamp, error flag), the plant's truth after
every cycle (every float by repr) and the PRMS byte stream, with the contact phases and the
final force as a readable check. Run it on two versions and diff:

    git archive main | tar -x -C /tmp/main_src
    PYTHONPATH=/tmp/main_src python scripts/benchmarks/bench_fingerprint.py > main.txt
    python scripts/benchmarks/bench_fingerprint.py > here.txt
    diff main.txt here.txt && echo identical

    python scripts/benchmarks/bench_fingerprint.py [CASE ...]   # some cases only
"""

from __future__ import annotations

import hashlib
import math
import sys
from typing import Any

import can

from dmadrive import protocol as proto
from dmadrive.config import load_config
from dmadrive.model import Mode
from sim_backend.bench import SimBench

CASES: dict[str, tuple[str, dict[str, Any]]] = {
    "sda-sun": ("sda-sun", {}),
    "dma": ("dma", {"experiment": {"gamma": 0.2}}),
    "sda-ring": ("sda-ring", {}),
    "ideal-dma": ("dma", {"sim": {"ideal": True}}),
    "tilt90-sda-sun": ("sda-sun", {"bench": {"tilt_deg": 90.0}}),
    "tilt30-dma": ("dma", {"bench": {"tilt_deg": 30.0}}),
    "T2ms-dma": ("dma", {"experiment": {"period_ms": 2.0}}),
    "T5ms-sda-sun": ("sda-sun", {"experiment": {"period_ms": 5.0}}),
    "T0.5ms-dma": ("dma", {"experiment": {"period_ms": 0.5}}),
    "sub7-dma": ("dma", {"sim": {"substeps": 7}}),
    "win0.4-dma": ("dma", {"sim": {"velocity_window_s": 0.0004}}),
    "win0-sda-sun": ("sda-sun", {"sim": {"velocity_window_s": 0.0}}),
    "lag0-dma": ("dma", {"sim": {"current_loop_tau_s": 0.0}}),
    "enc0-dma": ("dma", {"sim": {"encoder_counts_per_rev": 0}}),
    "faults-dma": (
        "dma",
        {"sim": {"faults": {"prms_corrupt_rate": 0.02, "prms_drop_rate": 0.02, "can_drop_rate": 0.03}}},
    ),
    "kh150k-sda-sun": ("sda-sun", {"target": {"k_h_n_per_m": 150000.0}}),
}


def run(mode: str, over: dict[str, Any]) -> tuple[str, int, float, float]:
    """(digest, contact phases, final PRMS force N, first contact s or -1) of one case."""
    cfg = load_config(None, over)
    bench = SimBench(cfg, Mode(mode))
    core, plant = bench.core, bench.plant
    digest = hashlib.sha256()
    prms: list[bytes] = []
    bench.prms_sink.on_bytes = prms.append
    period = cfg.experiment.period_s

    def put(frames: list[can.Message]) -> None:
        for f in frames:
            digest.update(
                b"%d|%s|%r|%d\n" % (f.arbitration_id, bytes(f.data).hex().encode(), f.timestamp, f.is_error_frame)
            )

    put(core.poll(0.0))
    boot = max(80, math.ceil(0.06 / period))  # ticks past the controllers' 50 ms boot
    for k in range(1, boot):
        put(core.tick(k * period, k * period))
    put(core.deliver(proto.encode(proto.StateRequest(0, proto.StateRequestKind.ENABLE)), (boot - 1) * period + 1e-4))
    for k in range(boot, boot + int(1.5 / period)):
        put(core.tick(k * period, k * period))
        cycle = (core.cycle - 1) % proto.CYCLE_MODULUS
        truth = plant.truth()
        if truth["first_contact_t_s"] is None and truth["link_angle_rad"] < -0.03:
            tau = max(-0.05, min(0.05, 0.1 * (1.2 - truth["link_speed_rad_s"])))
        elif k - boot < int(1.0 / period):
            tau = 0.0
        else:
            tau = -0.004
        sun, ring = {"sda-sun": (tau, 0.0), "sda-ring": (0.0, tau)}.get(mode, (0.8 * tau, 0.2 * tau))
        put(core.deliver(proto.encode(proto.Command(cycle, sun, ring)), k * period + 0.3 * period))
        put(core.due_late_frames(k * period + 0.5 * period))
        digest.update(repr(sorted(plant.truth().items())).encode())
    digest.update(b"".join(prms))
    truth = plant.truth()
    first = truth["first_contact_t_s"]
    return digest.hexdigest()[:24], truth["contact_phases"], truth["prms_force_n"], -1.0 if first is None else first


def main() -> None:
    only = sys.argv[1:]
    unknown = [name for name in only if name not in CASES]
    if unknown:
        print(f"error: unknown case {unknown[0]!r}; the cases: {', '.join(CASES)}", file=sys.stderr)
        raise SystemExit(2)
    for name, (mode, over) in CASES.items():
        if only and name not in only:
            continue
        digest, phases, force, first = run(mode, over)
        print(f"{name:16s} {digest}  contact phases {phases}, F_s {force:.3f} N, first contact {first:.6f} s")


if __name__ == "__main__":
    main()
