"""Errors shared across the core, in a module that imports nothing of the core.

The command line (:mod:`urplanner_core.cli`) prints these without a traceback; keeping them
here lets subcommand modules raise them without importing ``cli`` (which imports them).
"""

from __future__ import annotations


class UserError(Exception):
    """An error caused by the user's input; printed without a traceback."""
