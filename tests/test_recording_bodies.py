"""The cycle's trial.mcap bodies: each float as its repr, null for NaN and infinities, in
every combination (the recorder checks the sum of a body's floats, then each value)."""

from __future__ import annotations

import itertools
import math
import random
from pathlib import Path
from types import SimpleNamespace

from dmadrive.mcap_log import read_mcap
from dmadrive.recording import TrialRecorder


def _j(x: float) -> str:
    return repr(x) if math.isfinite(x) else "null"


def _expected(res: SimpleNamespace, tau: tuple[float, float], theta: float, omega: float, est: float) -> dict:
    """The bodies as the recorder wrote them before its %-templates (f-strings, value by value)."""
    fb, cmd, tm = res.sun, res.command, res.timing
    return {
        "/sun/feedback": (
            f'{{"cycle":{fb.cycle},"position_rad":{_j(fb.position_rad)},'
            f'"velocity_rad_s":{_j(fb.velocity_rad_s)},"current_a":{_j(fb.current_a)},'
            f'"status":{int(fb.status)},"received_s":{_j(fb.received_s)}}}'
        ),
        "/command": (
            f'{{"cycle":{cmd.cycle},"tau_sun_nm":{_j(cmd.tau_sun_nm)},"tau_ring_nm":{_j(cmd.tau_ring_nm)},'
            f'"sent":{"true" if cmd.sent else "false"}}}'
        ),
        "/observer": (
            f'{{"cycle":{res.cycle},"estimate_n":{_j(est)},"tau_sun_nm":{_j(tau[0])},'
            f'"tau_ring_nm":{_j(tau[1])},"link_angle_rad":{_j(theta)},"link_speed_rad_s":{_j(omega)}}}'
        ),
        "/cycle/timing": (
            f'{{"cycle":{res.cycle},"sync_s":{_j(tm.sync_s)},"feedback_s":{_j(tm.feedback_s)},'
            f'"command_s":{_j(tm.command_s)},"latency_s":{_j(tm.latency_s)},'
            f'"deadline_s":{_j(tm.deadline_s)},"returned_s":{_j(tm.returned_s)},'
            f'"events":{len(res.events)}}}'
        ),
    }


def _cases() -> list[list[float]]:
    rng = random.Random(11)
    special = [math.nan, math.inf, -math.inf, 1e308, -1e308, 0.0, -0.0, 5e-324]
    cases = []
    # +inf beside -inf (a NaN sum), two huge finite values (an infinite sum of finite terms),
    # one special value in each place, random mixtures
    for a, b in itertools.product(special, repeat=2):
        cases.append([a, b] + [rng.uniform(-10, 10) for _ in range(15)])
    for i in range(17):
        for sp in special:
            v = [rng.uniform(-1e3, 1e3) for _ in range(17)]
            v[i] = sp
            cases.append(v)
    for _ in range(100):
        cases.append([rng.choice(special) if rng.random() < 0.2 else rng.uniform(-1e6, 1e6) for _ in range(17)])
    return cases


def test_cycle_bodies_match_value_by_value_formatting(tmp_path: Path) -> None:
    rec = TrialRecorder(tmp_path)
    expected: list[dict] = []
    for k, v in enumerate(_cases()):
        fb = SimpleNamespace(
            cycle=k % 256, position_rad=v[0], velocity_rad_s=v[1], current_a=v[2], status=3, received_s=v[3]
        )
        res = SimpleNamespace(
            cycle=k % 256,
            sun=fb,
            ring=None,
            command=SimpleNamespace(
                cycle=(k - 1) % 256, tau_sun_nm=v[4], tau_ring_nm=v[5], sent_s=0.001 * k, sent=bool(k % 2)
            ),
            timing=SimpleNamespace(
                sync_s=v[6], feedback_s=v[7], command_s=v[8], latency_s=v[9], deadline_s=v[10], returned_s=v[11]
            ),
            events=(),
        )
        meas = SimpleNamespace(position_rad=1.0, velocity_rad_s=0.0, current_a=0.0)
        tau = (v[12], v[13])
        rec.cycle(res, meas, meas, tau, v[14], v[15], v[16])
        expected.append(_expected(res, tau, v[14], v[15], v[16]))
    stats = rec.close()
    assert stats["error"] is None
    content = read_mcap(tmp_path / "trial.mcap")
    got: dict[str, list[str]] = {}
    for m in content.messages:
        got.setdefault(content.channels[m.channel_id].topic, []).append(m.data.decode())
    for topic in ("/sun/feedback", "/command", "/observer", "/cycle/timing"):
        assert got[topic] == [e[topic] for e in expected], topic
