"""CPU share of `dmadrive console` at its 10 Hz refresh, in a real terminal (tmux).

Records one long lockstep trial (13 s of bench time), then runs `dmadrive console` in a
detached tmux window (160 x 50) three ways: on a run folder whose trial.mcap holds no
message (the baseline: textual's own idle cost at the same refresh), replaying the trial
in real time (every recorded message), and on live telemetry of the same trial served at
1x from this process (decimated as a running trial's is). Reads the console process's CPU
time from /proc over a window after start-up. Prints the share of one core.

    python scripts/benchmarks/console.py [--seconds 4] [--startup 4]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from dmadrive.config import Config
from dmadrive.experiments import TrialSpec, run_trial
from dmadrive.mcap_log import McapLog
from dmadrive.model import Mode

TICKS = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS  # utime + stime


def _console_pid(session: str) -> int:
    out = subprocess.run(
        ["tmux", "list-panes", "-t", session, "-F", "#{pane_pid}"], capture_output=True, text=True, check=True
    )
    return int(out.stdout.split()[0])


def publish_live(run: Path, stop: threading.Event) -> str:
    """Serve the recording as live telemetry (decimated like a running trial's), 1x real time."""
    from dmadrive.mcap_log import read_mcap
    from dmadrive.telemetry import Telemetry

    server = Telemetry(port=0)
    content = read_mcap(run / "trial.mcap")
    msgs = sorted(((content.channels[m.channel_id].topic, m) for m in content.messages), key=lambda x: x[1].log_time)

    def pump() -> None:
        t0_wall, t0_log = time.monotonic(), msgs[0][1].log_time
        for topic, m in msgs:
            if stop.is_set():
                break
            delay = (m.log_time - t0_log) * 1e-9 - (time.monotonic() - t0_wall)
            if delay > 0:
                time.sleep(delay)
            server.publish(topic, m.log_time, m.publish_time, m.data)
        stop.wait()
        server.close()

    threading.Thread(target=pump, daemon=True).start()
    return server.url


def measure(run: Path | str, seconds: float, session: str, startup_s: float) -> float:
    cmd = f"{sys.executable} -m dmadrive console {run}"
    subprocess.run(["tmux", "new-session", "-d", "-s", session, "-x", "160", "-y", "50", cmd], check=True)
    try:
        pid = _console_pid(session)
        time.sleep(startup_s)  # start-up (imports, reading the recording) is not the steady state
        c0, t0 = _cpu_s(pid), time.monotonic()
        time.sleep(seconds)
        c1, t1 = _cpu_s(pid), time.monotonic()
        return (c1 - c0) / (t1 - t0)
    finally:
        subprocess.run(["tmux", "kill-session", "-t", session], check=False)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--startup", type=float, default=4.0, help="wait this long before measuring, s")
    args = ap.parse_args()
    if shutil.which("tmux") is None:
        sys.exit("tmux is needed (apt-get install tmux)")
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Config()
        cfg.experiment.record_after_contact_s = 12.0
        res = asyncio.run(run_trial(cfg, TrialSpec(Mode.SDA_SUN, None, 0.001), Path(tmp)))
        empty = Path(tmp) / "empty"
        empty.mkdir()
        McapLog(empty / "trial.mcap", []).close()
        (empty / "status.json").write_text('{"status": "completed"}')
        idle = measure(empty, args.seconds, "dmadrive-console-idle", args.startup)
        busy = measure(Path(res.run_dir), args.seconds, "dmadrive-console-busy", args.startup)
        stop = threading.Event()
        url = publish_live(Path(res.run_dir), stop)
        live = measure(f"--url {url}", args.seconds, "dmadrive-console-live", args.startup)
        stop.set()
    print(f"console at 10 Hz, {args.seconds:g} s window, share of one core:")
    print(f"  idle (empty recording)          {idle * 100:5.1f} %")
    print(f"  replaying a 1 kHz trial (1x)    {busy * 100:5.1f} %   (every recorded message, ~11 000 a second)")
    print(f"  live telemetry of that trial    {live * 100:5.1f} %   (decimated to ~100 Hz a channel, as a run sends)")


if __name__ == "__main__":
    main()
