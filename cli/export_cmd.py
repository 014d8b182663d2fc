"""`thorax export`: the model as an input deck for FEBio or LS-DYNA / OpenRadioss (docs/export.md)."""
from __future__ import annotations

import json
from pathlib import Path

import typer

from .options import MESH_HELP, json_option, mesh_option, out_option, pick_mesh


def register(app: typer.Typer) -> None:
    @app.command()
    def export(
        positional: str = typer.Argument(None, metavar="MESH", help=MESH_HELP + " [default: coarse]"),
        mesh: str = mesh_option(help=MESH_HELP + " (the same as MESH)"),
        fmt: str = typer.Option(..., "--format", help="febio (FEBio 4 .feb) | lsdyna (LS-DYNA keyword .k, "
                                                      "also read by OpenRadioss)"),
        out: Path = out_option(..., help="the deck's file"),
        config: Path = typer.Option(None, help="breathing-study config (TOML), as for thorax breathe"),
        sets: list[str] = typer.Option(None, "--set", help="override a config key, KEY=VALUE with a dotted key "
                                                           "and a TOML value (repeatable), e.g. --set "
                                                           "materials.lung.E_pa=3e3"),
        as_json: bool = json_option(help="print the summary of counts as JSON"),
    ) -> None:
        """Write the model (mesh, materials, Hill muscles, bones, joints, contact, gravity, activation
        curves) with the breathing study's config as a FEBio or LS-DYNA deck."""
        from taichi_thorax.export import export_deck

        from .breathe_cmd import _config

        mesh = pick_mesh(mesh, positional or (None if mesh else "coarse"), "export")
        cfg = _config(config, mesh, sets)  # errors: the one handler of cli/errors.py
        summary = export_deck(mesh, fmt, out, cfg, config_source=str(config or "<defaults>"),
                              overrides=tuple(sets or ()))
        if as_json:
            typer.echo(json.dumps(summary, indent=2))
            return
        typer.echo(f"wrote {summary['file']} ({summary['format']}, {summary['bytes']} bytes): "
                   f"{summary['nodes']} nodes, {summary['tets']} tets, {summary['parts']} parts, "
                   f"{summary['discrete_springs']} muscle springs, {summary['rigid_bodies']} rigid bodies, "
                   f"{summary['joints']} joints, {summary['curves']} curves")
        typer.echo("not carried (docs/export.md):")
        for line in summary["not_carried"]:
            typer.echo(f"  - {line}")
