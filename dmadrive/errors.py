"""Errors a user can act on.

A :class:`UserError` is bad input (a config value, a command-line option, a port that
does not exist). The command line prints its message on one line and exits 2, without a
traceback; library callers catch it like any other exception.
"""

from __future__ import annotations


class DmadriveError(Exception):
    """Base class of every error dmadrive raises on purpose."""


class UserError(DmadriveError, ValueError):
    """Bad input from the user: the message names what is wrong and the rule it broke."""
