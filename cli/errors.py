"""The one error handler of every `thorax` command.

`ThoraxGroup` runs each command; an error it catches is printed as one line to stderr, `error:
MESSAGE`, and the command exits with status 1 (2 for a config or usage error), never with a
traceback. `--debug` (or THORAX_DEBUG=1) re-raises instead, for the traceback. Usage errors of the
command line itself (typer's own) pass through unchanged.
"""
from __future__ import annotations

import errno
import os
from pathlib import Path

import typer
from typer.core import TyperGroup
from typer.exceptions import TyperException


def debug_wanted(ctx: typer.Context | None = None) -> bool:
    """--debug on the command line, or THORAX_DEBUG set to anything but '' or 0."""
    while ctx is not None and ctx.parent is not None:
        ctx = ctx.parent
    if ctx is not None and ctx.params.get("debug"):
        return True
    return os.environ.get("THORAX_DEBUG", "").strip() not in ("", "0")


def _os_message(e: OSError) -> str:
    what = e.strerror or str(e)
    if e.filename is None:
        return what
    p = Path(os.fsdecode(e.filename))
    if e.filename2 is not None:
        p = Path(f"{p} -> {os.fsdecode(e.filename2)}")
    if isinstance(e, NotADirectoryError):
        # the message names the file that stands where a folder is needed, not only the path
        blocker = next((q for q in (p, *p.parents) if q.exists() and not q.is_dir()), None)
        return (f"cannot use {p}: {blocker} is a file, not a folder; choose another path" if blocker
                else f"cannot use {p}: {what}")
    if isinstance(e, PermissionError) or e.errno == errno.EROFS:
        return f"cannot write or read {p}: {what}; check its permissions (an --out folder must be writable)"
    if isinstance(e, IsADirectoryError):
        return f"{p} is a folder, but a file is needed here"
    if isinstance(e, FileNotFoundError):
        return f"{p} does not exist"
    return f"{p}: {what}"


def describe(exc: BaseException) -> tuple[str, int] | None:
    """(message, exit status) of an error meant for the user, or None for anything else."""
    from taichi_thorax.errors import ThoraxError

    if isinstance(exc, ThoraxError):
        return str(exc), exc.exit_code
    # the project's own error classes not (yet) derived from ThoraxError (run folders, solver)
    # carry messages written for the user as well
    if type(exc).__module__.startswith("taichi_thorax."):
        return str(exc), 1
    if isinstance(exc, UnicodeDecodeError):
        return f"a file is not UTF-8 text ({exc})", 1
    if isinstance(exc, OSError):
        return _os_message(exc), 1
    return None


class ThoraxGroup(TyperGroup):
    """The `thorax` group: every command runs inside the one error handler."""

    def invoke(self, ctx: typer.Context):
        try:
            return super().invoke(ctx)
        except (TyperException, typer.Exit, typer.Abort):
            raise  # typer's usage errors and exits print and exit as before
        except Exception as exc:
            if debug_wanted(ctx):
                raise
            found = describe(exc)
            if found is None:  # not an error the code raises on purpose: say how to see more
                found = (f"{type(exc).__name__}: {exc} (an unexpected error; rerun with --debug or "
                         f"THORAX_DEBUG=1 for the traceback)", 1)
            msg, code = found
            typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
            raise typer.Exit(code) from None
