"""A probe, in its own process, of whether this machine kept time during a real-time test.

A real-time path can only be judged on a machine that ran it in real time. On a shared
virtual machine the whole VM is sometimes descheduled for tens of milliseconds or more;
then the controllers rightly report a lost host, or the firmware's watchdog trips, and
the figures say nothing about the code. The probe is a bare 1 ms sleep loop in a separate
interpreter (so it measures the operating system and the VM, not this process's GIL) that
reports the longest it overslept.
"""

from __future__ import annotations

import subprocess
import sys
from types import TracebackType

_PROBE = r"""
import sys, time, threading
worst = 0.0
stop = threading.Event()
def run():
    global worst
    while not stop.is_set():
        t = time.perf_counter()
        time.sleep(0.001)
        worst = max(worst, time.perf_counter() - t - 0.001)
threading.Thread(target=run, daemon=True).start()
sys.stdout.write("ready\n"); sys.stdout.flush()
sys.stdin.read()
stop.set()
print(worst)
"""


class StallProbe:
    """``with StallProbe() as probe: ...`` then ``probe.worst_stall_s``."""

    def __init__(self) -> None:
        self.worst_stall_s = 0.0
        self._proc: subprocess.Popen[str] | None = None

    def __enter__(self) -> StallProbe:
        self._proc = subprocess.Popen(
            [sys.executable, "-c", _PROBE], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )
        assert self._proc.stdout is not None
        self._proc.stdout.readline()
        return self

    def __exit__(self, *exc: type[BaseException] | BaseException | TracebackType | None) -> None:
        assert self._proc is not None
        out, _ = self._proc.communicate("", timeout=10)
        self.worst_stall_s = float(out.strip() or "nan")
