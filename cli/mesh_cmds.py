"""`thorax mesh`, `thorax info`, `thorax render`, `thorax import`: make, inspect, draw and import meshes.

    thorax mesh --mesh coarse|default|fine [--flare/--no-flare] [--soft-tissue/--no-soft-tissue]
                [--out PATH]
    thorax info --mesh MESH [--json]     MESH = coarse | default | fine | a .vtu path
    thorax render --mesh MESH --out DIR
    thorax import MESH_FILE PART_MAP.toml --out PATH.vtu

None of these needs Taichi. Library errors (a missing mesh, a bad part map) print one clear
message and exit with status 1 (the handler of cli/errors.py).
"""
from __future__ import annotations

import json
import sys
import time
from enum import Enum
from pathlib import Path
from typing import Optional

import typer

from .options import hidden_mesh_argument, json_option, mesh_option, out_option, pick_mesh


class Resolution(str, Enum):
    coarse = "coarse"
    default = "default"
    fine = "fine"


def _load(mesh: str):
    from taichi_thorax.io.mesh_file import load_mesh
    from taichi_thorax.io.mesh_manifest import resolve_mesh

    path = resolve_mesh(mesh)
    return path, load_mesh(path)


def _fmt(v, nd=3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if v != 0 and (abs(v) < 1e-3 or abs(v) >= 1e6):
            return f"{v:.3e}"
        return f"{v:.{nd}f}"
    return str(v)


def print_info(info: dict, path: Path | None = None) -> None:
    """The rich tables of `thorax info`."""
    from rich.console import Console
    from rich.table import Table

    con = Console()
    head = Table(title=f"thorax info: {path}" if path else "thorax info", show_header=False)
    head.add_column("figure")
    head.add_column("value", justify="right")
    rows = [("nodes", info["n_nodes"]), ("tets", info["n_tets"]), ("springs", info["n_springs"]),
            ("rigid bodies", len(info["bodies"])), ("joints", info["joints"]),
            ("body mass (no mattress) [kg]", _fmt(info["mass_body_kg"], 2)),
            ("mattress mass [kg]", _fmt(info["mass_mattress_kg"], 2))]
    rows += [(f"meta {k}", v) for k, v in info.get("meta", {}).items()]
    for k, v in rows:
        head.add_row(k, str(v))
    con.print(head)

    t = Table(title="parts")
    for c in ("part", "tets", "volume [L]", "density [kg/m3]", "mass [kg]", "rigid"):
        t.add_column(c, justify="left" if c == "part" else "right")
    for name, p in info["parts"].items():
        t.add_row(name, str(p["n_tets"]), _fmt(p["volume_m3"] * 1e3, 3), _fmt(p["density_kg_m3"], 0),
                  _fmt(p["mass_kg"], 3), "yes" if p["rigid"] else "")
    con.print(t)

    if info["springs"]:
        t = Table(title="spring sets")
        for c in ("set", "count", "left", "right", "midline", "per space"):
            t.add_column(c, justify="left" if c in ("set", "per space") else "right")
        for name, n in info["springs"].items():
            d = info["springs_detail"][name]
            t.add_row(name, str(n), str(d["left"]), str(d["right"]), str(d["midline"]),
                      " ".join(f"{s}:{c}" for s, c in d["by_space"].items()))
        con.print(t)

    if info["bodies"]:
        t = Table(title=f"rigid bodies ({len(info['bodies'])})")
        for c in ("body", "nodes", "mass [kg]", "com [mm]"):
            t.add_column(c, justify="left" if c == "body" else "right")
        for name, b in info["bodies"].items():
            t.add_row(name, str(b["n_nodes"]), _fmt(b["mass_kg"], 4),
                      "(" + ", ".join(f"{c:.1f}" for c in b["com_mm"]) + ")")
        con.print(t)

    t = Table(title="joints, markers, cage, quality", show_header=False)
    t.add_column("figure")
    t.add_column("value", justify="right")
    t.add_row("joints", f"{info['joints']} " + " ".join(f"{k}:{v}" for k, v in info["joints_by_kind"].items()))
    for k, v in info["markers"].items():
        t.add_row(k, "(" + ", ".join(f"{c:.1f}" for c in v) + ") mm")
    others = [k for k in info["landmarks"] if k not in info["markers"]]
    if others:
        t.add_row("other landmarks", f"{len(others)}: " + ", ".join(others[:8]) + (" ..." if len(others) > 8 else ""))
    cg = info["cage"]
    t.add_row("rib cage W x D x H [mm]", f"{_fmt(cg['width_mm'], 1)} x {_fmt(cg['depth_mm'], 1)} x "
                                         f"{_fmt(cg['height_mm'], 1)} ({cg['n_ribs']} ribs)")
    q = info["quality"]
    t.add_row("min tet volume [m3]", _fmt(q["min_volume_m3"]))
    t.add_row("dihedral min / max [deg]", f"{_fmt(q['min_dihedral_deg'], 2)} / {_fmt(q['max_dihedral_deg'], 2)}")
    t.add_row("aspect max / mean (regular = 1)", f"{_fmt(q['max_aspect'], 2)} / {_fmt(q['mean_aspect'], 2)}")
    t.add_row("inverted tets", str(q["n_inverted"]))
    con.print(t)


def register(app: typer.Typer) -> None:
    @app.command("mesh")
    def mesh_cmd(
        mesh: Resolution = typer.Option(None, "--mesh", "-m",
                                        help="the resolution to generate: coarse (about 39k tets: tests, quick "
                                             "looks) | default (about 95k) | fine  [default: default]"),
        resolution: Resolution = typer.Option(None, "--resolution", "-r", hidden=True),
        flare: bool = typer.Option(True, "--flare/--no-flare", help="rib flare of ribs 8-10"),
        soft_tissue: bool = typer.Option(True, "--soft-tissue/--no-soft-tissue",
                                         help="with soft tissue and mattress, or the musculoskeletal-only model"),
        out: Optional[Path] = typer.Option(None, "--out", "-o",
                                 help="output .vtu (default: meshes/<resolution>[_noflare][_msk].vtu)"),
        manifest: bool = typer.Option(True, "--manifest/--no-manifest",
                                      help="update manifest.json (checksums, counts) in the output folder"),
    ) -> None:
        """Generate the parametric thorax model and save it (compressed VTU + JSON sidecar)."""
        from taichi_thorax.errors import ThoraxError
        from taichi_thorax.io.mesh_file import save_mesh
        from taichi_thorax.io.mesh_manifest import default_mesh_path, write_manifest

        try:
            from taichi_thorax.geometry.generate import generate_model
        except ImportError as e:
            raise ThoraxError(f"the anatomical generator is not available ({e})") from None
        if mesh and resolution and mesh != resolution:
            from taichi_thorax.errors import UsageError

            raise UsageError(f"thorax mesh: --mesh {mesh.value} and --resolution {resolution.value}; give one")
        res = (mesh or resolution or Resolution.default).value
        path = Path(out) if out else default_mesh_path(res, flare, soft_tissue)
        t0 = time.perf_counter()
        mesh = generate_model(res, flare=flare, soft_tissue=soft_tissue)
        save_mesh(mesh, path)
        if manifest:
            write_manifest([path])
        dt = time.perf_counter() - t0
        springs = {n: int((mesh.spring_set == i).sum()) for i, n in enumerate(mesh.spring_set_names)}
        typer.echo(f"wrote {path} ({mesh.n_nodes} nodes, {mesh.n_tets} tets, {mesh.n_springs} springs "
                   f"{springs}, {len(mesh.bodies)} bodies) in {dt:.1f} s")

    @app.command("info")
    def info_cmd(
        positional: str = hidden_mesh_argument(),
        mesh: str = mesh_option(),
        as_json: bool = json_option(),
    ) -> None:
        """Parts (tets, volume, mass), spring sets, bodies, joints, markers, cage size, quality."""
        from taichi_thorax.io.info import mesh_info

        path, m = _load(pick_mesh(mesh, positional, "info"))
        info = mesh_info(m)
        if as_json:
            from taichi_thorax.io.atomic import json_default

            info = {"mesh": str(path), **info}
            typer.echo(json.dumps(info, indent=2, default=json_default))
            return
        print_info(info, path)

    @app.command("render")
    def render_cmd(
        positional: str = hidden_mesh_argument(),
        mesh: str = mesh_option(),
        out: Path = out_option(..., help="folder for the PNGs"),
        dpi: int = typer.Option(110, min=30, max=600),
        max_faces: int = typer.Option(40000, min=100, help="most surface triangles drawn per view"),
    ) -> None:
        """Offscreen PNGs: model front/side/section, rib cage, intercostal springs by portion."""
        from taichi_thorax.render.views import render_mesh

        path, m = _load(pick_mesh(mesh, positional, "render"))
        t0 = time.perf_counter()
        paths = render_mesh(m, out, dpi=dpi, max_faces=max_faces,
                            title=str(m.meta.get("resolution", path.stem)) + " mesh")
        typer.echo(f"rendered {len(paths)} PNGs in {time.perf_counter() - t0:.1f} s:")
        for p in paths:
            typer.echo(f"  {p}")

    @app.command("import")
    def import_cmd(
        mesh_file: Path = typer.Argument(..., help="any meshio-readable mesh with tetra cells"),
        part_map: Path = typer.Argument(..., help="TOML part map (parts, bodies, landmarks, joints, springs)"),
        out: Path = typer.Option(..., "--out", "-o", help="output .vtu (a JSON sidecar is written beside it)"),
        manifest: bool = typer.Option(False, "--manifest/--no-manifest", help="update manifest.json there"),
    ) -> None:
        """Import a user's mesh with a TOML part map into the thorax model format."""
        from taichi_thorax.io.mesh_file import save_mesh
        from taichi_thorax.io.mesh_import import import_mesh
        from taichi_thorax.io.mesh_manifest import write_manifest

        m = import_mesh(mesh_file, part_map)
        save_mesh(m, out)
        if manifest:
            write_manifest([out])
        imp = m.meta.get("import", {})
        typer.echo(f"imported {mesh_file} -> {out}: {m.n_nodes} nodes, {m.n_tets} tets in "
                   f"{len(m.part_names)} parts, {m.n_springs} springs, {len(m.bodies)} bodies, "
                   f"{len(m.joints)} joints, {len(m.landmarks)} landmarks")
        if imp.get("n_flipped"):
            typer.echo(f"  flipped {imp['n_flipped']} inverted tets")
        if imp.get("n_dropped_nodes"):
            typer.echo(f"  dropped {imp['n_dropped_nodes']} unused points")
        snaps = imp.get("snap_distance_m", {})
        if snaps:
            far = max(snaps, key=snaps.get)
            typer.echo(f"  landmarks/joints snapped to nodes; largest move {snaps[far] * 1e3:.2f} mm ({far})")


if __name__ == "__main__":  # pragma: no cover - a standalone app for trying the commands
    from thorax_cli.errors import ThoraxGroup

    _app = typer.Typer(cls=ThoraxGroup, no_args_is_help=True, add_completion=False)
    register(_app)
    _app(sys.argv[1:])
