"""The `thorax` command. Each command lives in its own small module and registers here."""
from __future__ import annotations

import typer

from .errors import ThoraxGroup

app = typer.Typer(
    cls=ThoraxGroup,  # every command runs in the one error handler (cli/errors.py)
    name="thorax",
    help="taichi-thorax: supine chest breathing on an open model with a Taichi explicit solver.",
    no_args_is_help=True,
    add_completion=False,
    # help texts are plain: their [default: ...] and [section] brackets are not rich markup
    rich_markup_mode=None,
)


def _version(value: bool) -> None:
    if value:
        from taichi_thorax.versions import version_text

        typer.echo(version_text())
        raise typer.Exit()


@app.callback()
def main(
    debug: bool = typer.Option(False, "--debug", help="show the traceback of an error instead of its one-line "
                                                     "message (or set THORAX_DEBUG=1)"),
    version: bool = typer.Option(False, "--version", is_eager=True, callback=_version,
                                 help="the version, and the installed against the tested dependency versions"),
    verbose: bool = typer.Option(False, "--verbose", help="show Taichi's banner and start-up lines"),
) -> None:
    """Run `thorax COMMAND --help` for the options of each command."""
    import os

    if verbose:
        os.environ["THORAX_VERBOSE"] = "1"
    else:  # read by taichi when it is first imported, which every command does after this
        os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "False")


def _register() -> None:
    # One import per command module; each module defines `register(app)`.
    from . import activation_cmd, bench_cmd, breathe_cmd, export_cmd, mesh_cmds, params_cmds, ribs_cmd

    for mod in (mesh_cmds, breathe_cmd, ribs_cmd, params_cmds, bench_cmd, activation_cmd, export_cmd):
        mod.register(app)


_register()

if __name__ == "__main__":
    app()
