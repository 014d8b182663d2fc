"""`thorax ribs`: the musculoskeletal-only rib experiments (STUDY.md §6)."""
from __future__ import annotations

from pathlib import Path

import typer

from .options import json_option, out_option

from taichi_thorax.muscle_sets import muscle_set, rib_portions


def _portions_help() -> str:
    """The portions with their sets, from the sets' declarations (taichi_thorax.muscle_sets)."""
    out = []
    for p, sets in rib_portions().items():
        if p == "all":
            out.append("all (every intercostal portion)")
            continue
        notes = [" + ".join(sets)] if sets != (p,) else []
        if not all(muscle_set(n).default for n in sets):
            notes.append("not in the shipped meshes")
        out.append(f"{p} ({', '.join(notes)})" if notes else p)
    return " | ".join(out)


def register(app: typer.Typer) -> None:
    @app.command()
    def ribs(
        activate: str = typer.Option("eic_lateral", help=_portions_help()),
        flare: bool = typer.Option(True, "--flare/--no-flare", help="lower-rib flare geometry"),
        mesh: str = typer.Option("coarse", "--mesh", "-m",
                                 help="coarse | default | fine (the shipped musculoskeletal-only mesh of that "
                                      "resolution) | path to a musculoskeletal-only mesh file"),
        resolution: str = typer.Option(None, "--resolution", hidden=True),
        config: Path = typer.Option(None, help="config (TOML) with the keys of RibsConfig"),
        out: Path = out_option(help="run folder (default runs/ribs-<activate>-<flare>)"),
        threads: int = typer.Option(0, min=0, help="CPU threads (0: all cores)"),
        overwrite: bool = typer.Option(False, "--overwrite", help="delete the folder's earlier results first"),
        sets: list[str] = typer.Option(None, "--set", help="override a config key, KEY=VALUE with a dotted key "
                                                           "and a TOML value (repeatable), e.g. --set "
                                                           "protocol.ramp_ms=200"),
        as_json: bool = json_option("print summary.json instead of the table"),
    ) -> None:
        """Activate one portion from FRC toward TLC with the spine clamped; sternum and rib motion,
        pump and bucket angles against Wilson 1987, force couples, cartilage stress."""
        from rich.console import Console
        from rich.table import Table

        from taichi_thorax.config import load_toml, parse_config, with_overrides
        from taichi_thorax.solver import init_taichi
        from taichi_thorax.studies.ribs import RibsConfig, run_ribs

        con = Console(stderr=as_json)
        base = load_toml(RibsConfig, config).model_dump() if config else {}  # errors: cli/errors.py
        if mesh in ("coarse", "default", "fine"):
            base.update(resolution=resolution or mesh)
        else:
            base.update(mesh=str(mesh), **({"resolution": resolution} if resolution else {}))
        base.update(activate=activate, flare=flare)
        cfg = with_overrides(parse_config(RibsConfig, base, str(config or "<options>")), sets or (),
                             str(config or "<options>"))
        init_taichi("cpu", threads or None)
        out = out or Path("runs") / f"ribs-{activate}-{'flare' if flare else 'noflare'}"
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        t_end_ms = cfg.protocol.ramp_ms + cfg.protocol.hold_ms
        try:
            with Progress(TextColumn("[bold]{task.fields[stage]}"), BarColumn(), TextColumn("{task.fields[sim]} ms"),
                          TextColumn("{task.fields[sps]} steps/s"), TimeElapsedColumn(), TimeRemainingColumn(),
                          console=con, transient=as_json) as bar:
                task = bar.add_task("ribs", total=t_end_ms, stage="loading the mesh", sim="0", sps="-")

                def progress(d):
                    bar.update(task, completed=d["time_s"] * 1e3, stage=d["stage"], sim=f"{d['time_s'] * 1e3:.0f}",
                               sps=f"{d['steps_per_s']:.0f}" if d["steps_per_s"] else "-")

                s = run_ribs(cfg, out, overwrite=overwrite, progress=progress)
        except KeyboardInterrupt as err:  # Ctrl-C (130) or SIGTERM (Terminated, 143); no checkpoint here
            con.print(f"stopped; the experiment has no checkpoint: run it again into {out} with --overwrite",
                      style="yellow", markup=False, highlight=False, soft_wrap=True)
            raise typer.Exit(getattr(err, "exit_code", 130))
        if as_json:
            import json

            typer.echo(json.dumps(s, indent=2))
            return
        t = Table(title=f"{activate}: sternum X [mm] " + ", ".join(f"{k} {v:.2f}" for k, v in s["sternum_x_mm"].items()))
        for c in ("rib", "lateral y mm", "pump deg", "bucket deg"):
            t.add_column(c, justify="right")
        for k, r in s["ribs"].items():
            t.add_row(k, f"{r['y_mm']:.2f}", f"{r['pump_deg']:.2f}", f"{r['bucket_deg']:.2f}")
        con.print(t)
        tm = s["timing"]
        con.print(f"wall {tm['wall_s']:.1f} s, {tm['steps']} steps ({tm['steps_per_s']:.0f}/s); results in {out}")
