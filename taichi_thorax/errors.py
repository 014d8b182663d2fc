"""The project's error base: every error meant for the user derives from `ThoraxError`.

The `thorax` command prints a ThoraxError as one message and exits with its `exit_code`, never
with a traceback (cli/errors.py). The concrete errors keep their older bases too (MeshError is
still a ValueError, MeshNotFoundError a FileNotFoundError), so code that catches those still works.
"""
from __future__ import annotations


class ThoraxError(Exception):
    """An error the user can act on; its message names the file, key, element or folder."""

    exit_code = 1


class UsageError(ThoraxError, ValueError):
    """A wrong option or environment setting (exit status 2, as for a command-line usage error)."""

    exit_code = 2


class BackendError(ThoraxError, RuntimeError):
    """The compute backend asked for is not available on this machine."""
