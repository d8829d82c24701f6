"""The abort reason a trial gives for a controller fault names the cause in words."""

from __future__ import annotations

from dmadrive.events import ControllerFaulted
from dmadrive.experiments.trial import _abort_sentence
from dmadrive.protocol import Fault


def test_a_watchdog_fault_says_that_late_commands_trip_it_too() -> None:
    why = _abort_sentence(ControllerFaulted(node_id=1, role="sun", faults=Fault.WATCHDOG))
    assert why.startswith("sun controller faulted: WATCHDOG (")
    assert "after the next SYNC is stale" in why


def test_other_faults_are_named_as_they_are() -> None:
    why = _abort_sentence(ControllerFaulted(node_id=2, role="ring", faults=Fault.WATCHDOG | Fault.SPEED_ENVELOPE))
    assert why == "ring controller faulted: WATCHDOG|SPEED_ENVELOPE"
