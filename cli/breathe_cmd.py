"""`thorax breathe` and `thorax validate`: the settling-plus-breathing study."""
from __future__ import annotations

import json
from pathlib import Path

import typer

from .options import json_option, mesh_option, out_option


def _config(config: Path | None, mesh: str | None, sets=()):
    """The study's config: the file (or the defaults), then --mesh, then each --set in order."""
    from taichi_thorax.config import load_toml, parse_config, with_overrides
    from taichi_thorax.studies.breathe import BreatheConfig

    source = str(config or "<defaults>")
    cfg = load_toml(BreatheConfig, config) if config else BreatheConfig()
    if mesh:
        cfg = parse_config(BreatheConfig, {**cfg.editable_dict(), "mesh": mesh}, source)
    return with_overrides(cfg, sets or (), source)


def _preflight(cfg, config: Path | None) -> None:
    """The mesh, its parts and landmarks and the muscle sets, checked from the mesh's sidecar
    before Taichi starts (studies.preflight)."""
    from taichi_thorax.studies.preflight import check_study_mesh

    check_study_mesh(cfg.mesh, cfg.muscles, str(config or "<defaults>"), parts=("soft_tissue", "mattress"),
                     markers=True)


def _run(cfg, out: Path, resume: bool, threads: int, arch: str, config: Path | None = None,
         overwrite: bool = False):
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from taichi_thorax.solver import init_taichi
    from taichi_thorax.studies.breathe import run_breathe

    _preflight(cfg, config)
    init_taichi(arch, threads or None)
    from rich.console import Console

    # the bar on stderr: stdout carries the table or, with --json, only the JSON
    with Progress(TextColumn("[bold]{task.fields[stage]}"), BarColumn(),
                  TextColumn("{task.fields[sim]} ms"), TextColumn("{task.fields[sps]} steps/s"),
                  TextColumn("energy err {task.fields[err]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                  console=Console(stderr=True)) as bar:
        task = bar.add_task("run", total=cfg.protocol.settle_ms + cfg.protocol.breathe_ms, stage="loading the mesh",
                            sim="0", sps="-", err="-")

        def progress(d):  # set-up phases first (report_phase: no steps yet), then the stages
            running = d["steps_per_s"] > 0
            bar.update(task, completed=d["time_s"] * 1e3, stage=d["stage"], sim=f"{d['time_s'] * 1e3:.0f}",
                       sps=f"{d['steps_per_s']:.0f}" if running else "-",
                       err=f"{d['energy_error']:.2%}" if running else "-")

        return run_breathe(cfg, out, resume=resume, overwrite=overwrite, progress=progress)


def _resume_hint(cfg, config: Path | None, out: Path, threads: int, arch: str, sets=()) -> str:
    """The command that continues this run: the same config, overrides, mesh and folder (a hint
    without them would resume with another config, which the run folder refuses)."""
    import shlex

    args = ["thorax", "breathe"] + (["--config", str(config)] if config else []) + ["--mesh", str(cfg.mesh)]
    args += [a for s in (sets or ()) for a in ("--set", s)]
    args += ["--out", str(out)] + (["--threads", str(threads)] if threads else [])
    args += (["--arch", arch] if arch != "cpu" else []) + ["--resume"]
    return shlex.join(args)


def register(app: typer.Typer) -> None:
    @app.command()
    def breathe(
        mesh: str = mesh_option(help="coarse | default | fine | path to a mesh file "
                                     "[default: the config's mesh, else default]"),
        config: Path = typer.Option(None, exists=False, help="study config (TOML); see runs/breathe.toml"),
        out: Path = out_option(help="run folder (default runs/breathe-<mesh>)"),
        resume: bool = typer.Option(False, "--resume", help="continue a stopped run from its checkpoint"),
        overwrite: bool = typer.Option(False, "--overwrite", help="delete the folder's earlier results and "
                                                                  "start again"),
        threads: int = typer.Option(0, min=0, help="CPU threads (0: all cores)"),
        arch: str = typer.Option("cpu", help="cpu | cuda | auto"),
        sets: list[str] = typer.Option(None, "--set", help="override a config key, KEY=VALUE with a dotted key "
                                                           "and a TOML value (repeatable), e.g. --set "
                                                           "protocol.activation_scale=0.06"),
        as_json: bool = json_option("print summary.json instead of the table"),
    ) -> None:
        """Settling (2000 ms) then one chest breath (1000 ms); markers vs the experiment."""
        from rich.console import Console

        from taichi_thorax.studies.breathe import Interrupted

        con = Console()
        cfg = _config(config, mesh, sets)  # errors: the one handler of cli/errors.py
        out = out or Path("runs") / f"breathe-{Path(cfg.mesh).stem}"
        try:
            summary = _run(cfg, out, resume, threads, arch, config, overwrite=overwrite)
        except KeyboardInterrupt as err:  # Ctrl-C (130) or SIGTERM (Terminated, 143)
            con.print(f"stopped; resume with: {_resume_hint(cfg, config, out, threads, arch, sets)}", style="yellow",
                      markup=False, highlight=False, soft_wrap=True)
            raise typer.Exit(getattr(err, "exit_code", 130))
        except Interrupted as err:
            con.print(f"[yellow]{err}")
            raise typer.Exit(130)
        if as_json:
            from taichi_thorax.io.atomic import json_default

            typer.echo(json.dumps(summary, indent=2, default=json_default))
            return
        _print_summary(con, summary, out)

    @app.command()
    def validate(
        mesh: str = mesh_option(help="coarse | default | fine | path [default: the config's mesh, else default]"),
        config: Path = typer.Option(None, help="study config (TOML)"),
        out: Path = out_option(help="run folder (default runs/validate-<mesh>)"),
        as_json: bool = json_option("print the comparison as JSON"),
        threads: int = typer.Option(0, min=0),
        resume: bool = typer.Option(False, "--resume", help="continue a stopped run from its checkpoint"),
        overwrite: bool = typer.Option(False, "--overwrite", help="delete the folder's earlier results first"),
        sets: list[str] = typer.Option(None, "--set", help="override a config key, KEY=VALUE with a dotted key "
                                                           "and a TOML value (repeatable), e.g. --set "
                                                           "protocol.activation_scale=0.06"),
    ) -> None:
        """Run the breathing study and report the 16 marker quantities against the experiment."""
        from rich.console import Console

        cfg = _config(config, mesh, sets)
        out = out or Path("runs") / f"validate-{Path(cfg.mesh).stem}"
        summary = _run(cfg, out, resume, threads, "cpu", config, overwrite=overwrite)
        if as_json:
            typer.echo(json.dumps({"comparison": summary["comparison"], "n_within_1sd": summary["n_within_1sd"],
                                   "n_same_sign": summary["n_same_sign"]}, indent=2))
        else:
            _print_summary(Console(), summary, out)

    _convergence(app)


def _convergence(app: typer.Typer) -> None:
    @app.command()
    def convergence(
        meshes: str = typer.Option("coarse,default,fine", help="comma-separated meshes, coarse to fine"),
        config: Path = typer.Option(None, help="study config (TOML)"),
        out: Path = out_option(Path("runs") / "convergence", help="folder for the runs and the table"),
        threads: int = typer.Option(0, min=0),
        resume: bool = typer.Option(False, help="reuse finished runs in OUT and resume stopped ones"),
        overwrite: bool = typer.Option(False, "--overwrite", help="delete earlier runs in OUT and run each again"),
        sets: list[str] = typer.Option(None, "--set", help="override a config key, KEY=VALUE with a dotted key "
                                                           "and a TOML value (repeatable), e.g. --set "
                                                           "protocol.activation_scale=0.06"),
        as_json: bool = json_option("print the table as JSON"),
    ) -> None:
        """Mesh convergence: the breathing study on each mesh and the change of the 16 amplitudes.

        Each mesh runs in OUT/<mesh name> (a mesh file's stem when a path is given)."""
        from rich.console import Console
        from rich.table import Table

        from taichi_thorax.studies.convergence import run_convergence

        con = Console()
        cfgs = {m.strip(): _config(config, m.strip(), sets) for m in meshes.split(",") if m.strip()}
        table = run_convergence(cfgs, out, lambda cfg, folder, again: _run(cfg, folder, again, threads, "cpu", config,
                                                                           overwrite=overwrite),
                                resume=resume, check=lambda cfg: _preflight(cfg, config),
                                on_reuse=lambda n, f: con.print(f"{n}: reusing the finished run in {f}"))
        if as_json:
            typer.echo(json.dumps(table, indent=2))
            return
        t = Table(title="marker amplitudes [mm] by mesh (and change from the previous mesh)")
        t.add_column("quantity")
        for name, n_tets in zip(table["meshes"], table["n_tets"]):
            t.add_column(f"{name} ({n_tets} tets)", justify="right")
        for key, vals in table["amplitudes_mm"].items():
            cells = [f"{vals[0]:.2f}"] + [f"{v:.2f} ({v - p:+.2f})" for p, v in zip(vals, vals[1:])]
            t.add_row(key.replace("_", " "), *cells)
        con.print(t)


def _print_summary(con, summary: dict, out: Path) -> None:
    from rich.table import Table

    t = Table(title=f"markers: simulated vs experiment ({summary['n_within_1sd']}/16 within 1 SD, "
                    f"{summary['n_same_sign']}/16 same sign)")
    for c in ("marker", "component", "simulated mm", "exp mean mm", "exp SD mm", "within 1 SD"):
        t.add_column(c)
    for r in summary["comparison"]:
        t.add_row(r["marker"], r["component"], f"{r['simulated_mm']:.2f}",
                  "-" if r["exp_mean_mm"] is None else f"{r['exp_mean_mm']:.2f}",
                  "-" if r["exp_sd_mm"] is None else f"{r['exp_sd_mm']:.2f}", str(r.get("within_1sd", "-")))
    con.print(t)
    tm = summary["timing"]
    con.print(f"wall {tm['wall_s']:.1f} s, {tm['steps']} steps, dt {tm['dt_s'] * 1e6:.1f} us, "
              f"{tm['steps_per_s']:.0f} steps/s; results in {out}")
