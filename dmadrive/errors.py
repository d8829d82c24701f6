"""Errors a user can act on.

A :class:`UserError` is bad input (a config value, a command-line option, a port that
does not exist). The command line prints its message on one line and exits 2, without a
traceback (with ``--json``: ``{"error": ..., "field": ...}`` on stdout); library callers
catch it like any other exception. The whole exit-code policy is in
:mod:`dmadrive.cli.common`.
"""

from __future__ import annotations


class DmadriveError(Exception):
    """Base class of every error dmadrive raises on purpose."""


class UserError(DmadriveError, ValueError):
    """Bad input from the user: the message names what is wrong and the rule it broke.

    ``field`` names the config field or command-line option at fault (``bench.payload_kg``,
    ``--out``) when the caller knows it; otherwise it is read from the message's
    ``field: rule`` form (see :func:`error_field`)."""

    def __init__(self, message: str, *, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


def error_field(exc: BaseException) -> str | None:
    """The field or option an error is about: its ``field`` attribute, else the text
    before the first ``": "`` of its message when that is one word (``--gamma``,
    ``bench.link_length_m``), else None."""
    field = getattr(exc, "field", None)
    if field:
        return str(field)
    head, sep, _ = str(exc).partition(": ")
    if sep and head and " " not in head and (head.startswith("-") or "." in head or head.isidentifier()):
        return head
    return None
