"""The options every command spells the same way: `--mesh/-m`, `--out/-o`, `--json`."""
from __future__ import annotations

import typer

MESH_HELP = "coarse | default | fine | path to a mesh file"


def mesh_option(default=None, help: str = MESH_HELP):
    return typer.Option(default, "--mesh", "-m", help=help)


def out_option(default=None, help: str = "output folder"):
    return typer.Option(default, "--out", "-o", help=help)


def json_option(help: str = "print the result as JSON instead of tables"):
    return typer.Option(False, "--json", help=help)


def hidden_mesh_argument():
    """The positional MESH that `info` and `render` took before `--mesh`; still read, not shown."""
    return typer.Argument(None, hidden=True, metavar="[MESH]")


def pick_mesh(option: str | None, positional: str | None, command: str) -> str:
    from taichi_thorax.errors import UsageError

    if option and positional and option != positional:
        raise UsageError(f"thorax {command}: two meshes given ({positional!r} and --mesh {option!r}); give one")
    mesh = option or positional
    if not mesh:
        raise UsageError(f"thorax {command}: which mesh? give --mesh coarse|default|fine|PATH")
    return mesh
