"""The abort reason a trial gives for a controller fault names the cause in words."""

from __future__ import annotations

from dmadrive.events import ControllerFaulted, DeadlineMissed
from dmadrive.experiments.trial import _abort_sentence
from dmadrive.protocol import Fault


def test_a_watchdog_fault_says_that_late_commands_trip_it_too() -> None:
    why = _abort_sentence(ControllerFaulted(node_id=1, role="sun", faults=Fault.WATCHDOG))
    assert why.startswith("sun controller faulted: WATCHDOG (")
    assert "after the next SYNC is stale" in why


def test_other_faults_are_named_as_they_are() -> None:
    why = _abort_sentence(ControllerFaulted(node_id=2, role="ring", faults=Fault.WATCHDOG | Fault.SPEED_ENVELOPE))
    assert why == "ring controller faulted: WATCHDOG|SPEED_ENVELOPE"


def test_a_fault_right_after_the_host_skipped_cycles_names_the_host_stall() -> None:
    fault = ControllerFaulted(node_id=1, role="sun", faults=Fault.WATCHDOG)
    why = _abort_sentence(fault, [DeadlineMissed(23, 75, 52), fault], 0.001)
    assert why.startswith("sun controller faulted: WATCHDOG (the host was not running for 52 cycles, 52 ms")
    # one cycle skipped is not a stall
    assert "not running" not in _abort_sentence(fault, [DeadlineMissed(23, 24, 1)], 0.001)
