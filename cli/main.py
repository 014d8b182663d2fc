"""The `thorax` command. Each command lives in its own small module and registers here."""
from __future__ import annotations

import typer

app = typer.Typer(
    name="thorax",
    help="taichi-thorax: supine chest breathing on an open model with a Taichi explicit solver.",
    no_args_is_help=True,
    add_completion=False,
)


@app.callback()
def main() -> None:
    """Run `thorax COMMAND --help` for the options of each command."""


def _register() -> None:
    # One import per command module; each module defines `register(app)`.
    from . import activation_cmd, bench_cmd, breathe_cmd, mesh_cmds, ribs_cmd

    for mod in (mesh_cmds, breathe_cmd, ribs_cmd, bench_cmd, activation_cmd):
        mod.register(app)


_register()

if __name__ == "__main__":
    app()
