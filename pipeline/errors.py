"""Errors the pipeline raises for a user's mistake (exit code 2) as opposed to a bug (exit 1)."""

from __future__ import annotations


class InputError(Exception):
    """Bad input: a scene, a file or a parameter the user supplied is not usable.

    The message is one line meant for a person: it names the file (and the TOML key, line or
    frame where known) and says what was expected.  The command-line front end prints it
    without a traceback and exits with code 2.
    """


class InternalError(RuntimeError):
    """A check inside the pipeline failed: a bug, not the user's fault (exit code 1)."""
