"""SIGTERM and SIGHUP stop a run the way Ctrl-C does.

A lab's supervisor (systemd, a batch scheduler, ``timeout``, a closed terminal) stops a
program with SIGTERM or SIGHUP, not SIGINT. Left at their defaults these kill the process
where it stands: no zero-torque COMMAND, no DISABLE, a ``status.json`` that still says
"running". :func:`like_ctrl_c` routes them into the SIGINT path instead, so one code path
(the running trial's cancellation, the actuator's safe stop, the run folder's "aborted")
serves every way of stopping; :func:`stop_reason` tells that path which it was.

Why call the SIGINT handler rather than raise: inside ``asyncio.run`` the handler is the
runner's, which cancels the main task (the trial sees ``CancelledError`` at its next
``await`` and unwinds through its ``finally`` blocks); an exception raised from a signal
handler would instead surface wherever the interpreter happened to be, possibly inside
the event loop's own machinery.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from types import FrameType

#: the signals handled like Ctrl-C (SIGHUP is absent on Windows)
STOP_SIGNALS: tuple[signal.Signals, ...] = tuple(
    s for s in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None)) if s is not None
)

_received: int | None = None


def received() -> int | None:
    """The first SIGTERM or SIGHUP received inside :func:`like_ctrl_c`, or None (Ctrl-C
    is not noted: it keeps Python's own handler)."""
    return _received


def stop_reason() -> str:
    """What a stopped trial records as its reason: "terminated" after SIGTERM or SIGHUP,
    "interrupted" otherwise (Ctrl-C, or a cancellation from the caller)."""
    return "terminated" if _received in STOP_SIGNALS else "interrupted"


def exit_code() -> int:
    """The shell's convention, 128 + the signal number: 130 for SIGINT, 143 for SIGTERM,
    129 for SIGHUP."""
    return 128 + (_received if _received is not None else int(signal.SIGINT))


def _on_stop_signal(signum: int, frame: FrameType | None) -> None:
    global _received
    if _received is None:
        _received = signum
    handler = signal.getsignal(signal.SIGINT)
    if callable(handler):
        handler(int(signal.SIGINT), frame)  # asyncio's runner cancels its task; else KeyboardInterrupt
    else:
        raise KeyboardInterrupt


@contextlib.contextmanager
def like_ctrl_c() -> Iterator[None]:
    """Within the block, SIGTERM and SIGHUP behave as SIGINT (and the signal is
    remembered for :func:`stop_reason`). Main thread only; elsewhere a no-op."""
    global _received
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _received = None
    previous = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    # SIGINT keeps Python's default handler: asyncio.run installs its own (which cancels
    # the main task) only over that one, and a SIGTERM then reaches it too.
    for s in STOP_SIGNALS:
        signal.signal(s, _on_stop_signal)
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
