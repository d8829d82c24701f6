"""Real-time helpers for the control loop: the event loop's timers, scheduling policy and
garbage collection.

The event loop first, because it is not optional below a few ms: asyncio's default loop on
Linux waits in ``epoll_wait``, whose timeout is whole milliseconds, and Python rounds it up
so as never to wake early. A wait for a cycle's deadline 0.4 ms away then lasts 1 ms: at
1 kHz the host wakes after the next SYNC has come, every time a frame is missing. It only
shows when a frame does not come (a frame wakes the loop at once), which is exactly when
the deadline matters. :func:`new_event_loop` gives a loop on ``select``, whose timeout is
in microseconds (a handful of descriptors, so ``select`` costs no more than ``epoll``);
:func:`run` runs a coroutine on one, as ``asyncio.run`` does. Every command of the CLI
uses it; a program of your own should too (``dmadrive.rt.run(main())``), and the
:class:`~dmadrive.actuator.Actuator` warns when its loop rounds timers to a millisecond.

The other two are not needed for correctness. On a lab host they remove two sources of late
cycles:

* the scheduler: a SCHED_FIFO thread runs before every normal (SCHED_OTHER) thread on its
  core, so a compiler or a browser cannot delay a cycle. It needs CAP_SYS_NICE (root, or
  ``rtprio`` in /etc/security/limits.conf, or ``setcap cap_sys_nice+ep`` on the
  interpreter). Where it is not permitted, :func:`request_fifo` says so and why, and the
  loop runs on the normal scheduler.
* the cyclic garbage collector: a generation-2 collection of a large heap can pause the
  interpreter for milliseconds at an unpredictable moment. :func:`gc_paused` collects
  once, freezes everything that survived (so later collections do not scan it) and
  disables automatic collection until the loop ends. The cycle code creates no reference
  cycles, so memory does not grow meanwhile; other code that runs in the same loop and
  does create cycles keeps its garbage until the end of the block. :func:`gc_disabled`
  only disables automatic collection, with no collection first: for a lockstep cycle, which
  has no deadline to protect, but whose own collections (the young generations, and a full
  one every few trials as the trial's objects age) cost about a tenth of its time.

The scheduling policy applies to the calling thread and to the threads it starts
afterwards (Linux threads inherit it): request it before opening the CAN link, so that
python-can's reader thread runs SCHED_FIFO too. Both are undone on exit. Measured effect on
this project's machine: ``scripts/benchmarks/cycle_timing.py`` prints it.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import os
import selectors
import sys
from collections.abc import Coroutine, Iterator
from dataclasses import dataclass
from typing import Any, TypeVar

_T = TypeVar("_T")

DEFAULT_FIFO_PRIORITY = 40
"""SCHED_FIFO priority (1..99): above every normal thread, below the kernel's threaded
interrupt handlers (50 on PREEMPT_RT), which must keep delivering the CAN frames we wait for."""


def new_event_loop() -> asyncio.AbstractEventLoop:
    """An asyncio event loop whose timers keep microseconds (``select``, not ``epoll``),
    where the platform has ``select`` for sockets; else the platform's default loop.

    ``select`` watches descriptors below FD_SETSIZE (1024) only: right for a control
    process (a trial holds about ten, and closes them), not for a server of thousands of
    connections; such a program keeps its own loop and runs the cycle in a process of its
    own."""
    if sys.platform == "win32":
        return asyncio.new_event_loop()
    return asyncio.SelectorEventLoop(selectors.SelectSelector())


def run(main: Coroutine[Any, Any, _T], *, debug: bool | None = None) -> _T:
    """Run ``main`` to completion on a fresh :func:`new_event_loop`, as ``asyncio.run`` does
    (cancels what is left, shuts down async generators and the default executor)."""
    with asyncio.Runner(debug=debug, loop_factory=new_event_loop) as runner:
        return runner.run(main)


def timer_resolution_s(loop: asyncio.AbstractEventLoop) -> float:
    """How finely ``loop`` can wait, s: 1e-3 for a selector loop on ``epoll``/``poll``
    (whole milliseconds), 1e-6 for one on ``select``, NaN when it cannot tell."""
    selector = getattr(loop, "_selector", None)  # asyncio's selector loops keep it here
    if selector is None:
        return float("nan")
    if isinstance(selector, selectors.SelectSelector):
        return 1e-6
    names = ("EpollSelector", "PollSelector", "DevpollSelector")
    ms_selectors = tuple(getattr(selectors, name) for name in names if hasattr(selectors, name))
    if isinstance(selector, ms_selectors):
        return 1e-3
    return float("nan")


@dataclass(frozen=True)
class RealtimeStatus:
    """What :func:`request_fifo` obtained. ``message`` is one line meant for the user."""

    granted: bool
    policy: str
    priority: int
    message: str


def request_fifo(priority: int = DEFAULT_FIFO_PRIORITY) -> RealtimeStatus:
    """Ask for SCHED_FIFO at ``priority`` (1..99) for the calling thread.

    Never raises for a refusal: the returned status says whether it was granted and, if
    not, why and how to allow it. Raises ``ValueError`` for a priority out of range.
    """
    if not hasattr(os, "sched_setscheduler"):
        return RealtimeStatus(False, "SCHED_OTHER", 0, f"SCHED_FIFO is not available on {sys.platform}")
    lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not lo <= priority <= hi:
        raise ValueError(f"SCHED_FIFO priority must be in {lo}..{hi}, got {priority}")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return RealtimeStatus(
            False,
            "SCHED_OTHER",
            0,
            f"SCHED_FIFO priority {priority} not permitted (needs CAP_SYS_NICE: run as root, set "
            "'rtprio' in /etc/security/limits.conf, or setcap cap_sys_nice+ep on the interpreter); "
            "running on the normal scheduler",
        )
    except OSError as exc:
        return RealtimeStatus(False, "SCHED_OTHER", 0, f"SCHED_FIFO priority {priority} refused: {exc.strerror}")
    return RealtimeStatus(True, "SCHED_FIFO", priority, f"running SCHED_FIFO at priority {priority}")


@contextlib.contextmanager
def fifo_scheduling(priority: int = DEFAULT_FIFO_PRIORITY, *, enabled: bool = True) -> Iterator[RealtimeStatus]:
    """Run the block under SCHED_FIFO if permitted; restore the previous policy after.

    Yields the :class:`RealtimeStatus` so the caller can print its ``message``.
    """
    if not enabled or not hasattr(os, "sched_getscheduler"):
        yield RealtimeStatus(False, "SCHED_OTHER", 0, "real-time scheduling not requested")
        return
    old_policy = os.sched_getscheduler(0)
    old_param = os.sched_getparam(0)
    status = request_fifo(priority)
    try:
        yield status
    finally:
        if status.granted:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, old_policy, old_param)


@contextlib.contextmanager
def gc_paused(*, enabled: bool = True) -> Iterator[None]:
    """Keep the cyclic garbage collector out of the block (see the module docstring).

    Collects once before (so the pause happens now, not mid-loop), freezes the survivors,
    disables automatic collection, and on exit unfreezes and restores the previous
    setting. Reference counting still frees everything acyclic immediately.
    """
    if not enabled:
        yield
        return
    was_enabled = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.unfreeze()
        if was_enabled:
            gc.enable()


@contextlib.contextmanager
def gc_disabled() -> Iterator[None]:
    """Automatic collection off for the block and restored after; nothing collected before
    (see the module docstring). Reference counting still frees everything acyclic."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


@contextlib.contextmanager
def realtime_section(
    *, fifo: bool = False, priority: int = DEFAULT_FIFO_PRIORITY, gc_off: bool = True
) -> Iterator[RealtimeStatus]:
    """Both helpers at once, for wrapping a control loop. Yields the scheduling status."""
    with fifo_scheduling(priority, enabled=fifo) as status, gc_paused(enabled=gc_off):
        yield status
