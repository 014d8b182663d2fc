"""`thorax breathe` and `thorax validate`: the settling-plus-breathing study.

A study's config is a file (`--config`) or a preset (`--preset NAME`: runs/NAME.toml of the
repository, studies.presets); `--preset` and `--config` exclude each other, and `thorax breathe`
with neither runs the main study, the physiological preset (STUDY.md §4.1). `thorax breathe
--control` adds the run with no drive (studies.control); `thorax validate` with neither runs both
presets and shows them side by side."""
from __future__ import annotations

import json
from pathlib import Path

import typer

from .options import json_option, mesh_option, out_option


def _source(config: Path | None, preset: str | None) -> tuple[Path | None, str | None]:
    """(config file, preset name) of the command line: the preset's file for --preset; a
    UsageError (exit 2) when both are given, or the preset is not there (studies.presets)."""
    from taichi_thorax.errors import UsageError
    from taichi_thorax.studies.presets import preset_path

    if config is not None and preset is not None:
        raise UsageError(f"--preset {preset} and --config {config} exclude each other; give one")
    if preset is not None:
        return preset_path(preset), preset
    return config, None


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
         overwrite: bool = False, preset: str | None = None, control: bool = False):
    """Run the study of `cfg` into `out` with a progress bar; control: the control run of `cfg`
    into OUT/control instead (studies.control.run_control: the main run must have finished).
    Returns the (main) summary."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from taichi_thorax.solver import init_taichi
    from taichi_thorax.studies.breathe import run_breathe

    study = run_breathe
    if control:
        from taichi_thorax.studies.control import run_control as study
    _preflight(cfg, config)
    init_taichi(arch, threads or None)
    from rich.console import Console

    # the bar on stderr: stdout carries the table or, with --json, only the JSON
    with Progress(TextColumn("[bold]{task.fields[stage]}"), BarColumn(),
                  TextColumn("{task.fields[sim]} ms"), TextColumn("{task.fields[sps]} steps/s"),
                  TextColumn("energy err {task.fields[err]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                  console=Console(stderr=True)) as bar:
        task = bar.add_task("run", total=cfg.protocol.settle_ms + cfg.protocol.breathe_ms,
                            stage="control: loading the mesh" if control else "loading the mesh",
                            sim="0", sps="-", err="-")

        def progress(d):  # set-up phases first (report_phase: no steps yet), then the stages
            running = d["steps_per_s"] > 0
            stage = f"control: {d['stage']}" if control else d["stage"]
            bar.update(task, completed=d["time_s"] * 1e3, stage=stage, sim=f"{d['time_s'] * 1e3:.0f}",
                       sps=f"{d['steps_per_s']:.0f}" if running else "-",
                       err=f"{d['energy_error']:.2%}" if running else "-")

        return study(cfg, out, resume=resume, overwrite=overwrite, progress=progress, preset=preset)


def _resume_hint(cfg, config: Path | None, out: Path, threads: int, arch: str, sets=(), preset: str | None = None,
                 control: bool = False) -> str:
    """The command that continues this run: the same config (or preset), overrides, mesh and
    folder (a hint without them would resume with another config, which the run folder refuses)."""
    import shlex

    source = ["--preset", preset] if preset else (["--config", str(config)] if config else [])
    args = ["thorax", "breathe"] + source + ["--mesh", str(cfg.mesh)]
    args += [a for s in (sets or ()) for a in ("--set", s)]
    args += ["--out", str(out)] + (["--threads", str(threads)] if threads else [])
    args += (["--arch", arch] if arch != "cpu" else []) + (["--control"] if control else []) + ["--resume"]
    return shlex.join(args)


def _default_out(kind: str, cfg, preset: str | None) -> Path:
    """runs/<kind>-<mesh>, or runs/<kind>-<preset>-<mesh> for a preset (two presets do not share one)."""
    return Path("runs") / "-".join([kind, *([preset] if preset else []), Path(cfg.mesh).stem])


def register(app: typer.Typer) -> None:
    @app.command()
    def breathe(
        mesh: str = mesh_option(help="coarse | default | fine | path to a mesh file "
                                     "[default: the config's mesh, else default]"),
        config: Path = typer.Option(None, exists=False, help="study config (TOML); see runs/breathe.toml"),
        preset: str = typer.Option(None, "--preset", help="a named config, runs/NAME.toml of the repository: "
                                                          "physiological (the main study) or paper (the "
                                                          "paper's drive, the intercostals alone); not with "
                                                          "--config [default: physiological, unless --config]"),
        out: Path = out_option(help="run folder (default runs/breathe-<mesh>, with --preset "
                                    "runs/breathe-<preset>-<mesh>)"),
        resume: bool = typer.Option(False, "--resume", help="continue a stopped run from its checkpoint"),
        overwrite: bool = typer.Option(False, "--overwrite", help="delete the folder's earlier results and "
                                                                  "start again"),
        threads: int = typer.Option(0, min=0, help="CPU threads (0: all cores)"),
        arch: str = typer.Option("cpu", help="cpu | cuda | auto"),
        sets: list[str] = typer.Option(None, "--set", help="override a config key, KEY=VALUE with a dotted key "
                                                           "and a TOML value (repeatable), e.g. --set "
                                                           "protocol.activation_scale=0.06"),
        control: bool = typer.Option(False, "--control", help="then run the same config with no drive (every "
                                                              "muscle activation 0, Pdi 0) into OUT/control, "
                                                              "resumable, and report its drift in summary.json"),
        as_json: bool = json_option("print summary.json instead of the table"),
    ) -> None:
        """Settling (2000 ms) then one chest breath (1000 ms); markers vs the experiment."""
        from rich.console import Console

        from taichi_thorax.studies.breathe import Interrupted

        con = Console()
        if config is None and preset is None:
            from taichi_thorax.studies.presets import MAIN_PRESET

            preset = MAIN_PRESET
        config, preset = _source(config, preset)  # errors: the one handler of cli/errors.py
        cfg = _config(config, mesh, sets)
        out = out or _default_out("breathe", cfg, preset)
        try:
            summary = _run(cfg, out, resume, threads, arch, config, overwrite=overwrite, preset=preset)
            if control:
                summary = _run(cfg, out, resume, threads, arch, config, overwrite=overwrite, preset=preset,
                               control=True)
        except KeyboardInterrupt as err:  # Ctrl-C (130) or SIGTERM (Terminated, 143)
            hint = _resume_hint(cfg, config, out, threads, arch, sets, preset, control)
            con.print(f"stopped; resume with: {hint}", style="yellow",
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
        preset: str = typer.Option(None, "--preset", help="a named config, runs/NAME.toml: physiological or "
                                                          "paper; not with --config [default: neither, both "
                                                          "presets side by side]"),
        out: Path = out_option(help="run folder (default runs/validate-<mesh>; both presets: "
                                    "OUT/physiological and OUT/paper)"),
        as_json: bool = json_option("print the comparison as JSON (both presets: one entry each)"),
        threads: int = typer.Option(0, min=0),
        resume: bool = typer.Option(False, "--resume", help="continue a stopped run from its checkpoint"),
        overwrite: bool = typer.Option(False, "--overwrite", help="delete the folder's earlier results first"),
        sets: list[str] = typer.Option(None, "--set", help="override a config key, KEY=VALUE with a dotted key "
                                                           "and a TOML value (repeatable), e.g. --set "
                                                           "protocol.activation_scale=0.06"),
    ) -> None:
        """Run the breathing study and report the 16 marker quantities against the experiment.

        Without --preset or --config: both presets, physiological then paper, into
        OUT/physiological and OUT/paper, shown side by side."""
        from rich.console import Console

        if config is None and preset is None:
            _validate_presets(mesh, sets, out, as_json, threads, resume, overwrite)
            return
        config, preset = _source(config, preset)
        cfg = _config(config, mesh, sets)
        out = out or _default_out("validate", cfg, None)
        summary = _run(cfg, out, resume, threads, "cpu", config, overwrite=overwrite, preset=preset)
        if as_json:
            typer.echo(json.dumps({"comparison": summary["comparison"], "n_within_1sd": summary["n_within_1sd"],
                                   "n_same_sign": summary["n_same_sign"]}, indent=2))
        else:
            _print_summary(Console(), summary, out)

    _convergence(app)


def _validation(summary: dict) -> dict:
    """What `thorax validate --json` gives per preset when it runs both."""
    return {"comparison": summary["comparison"], "n_within_1sd": summary["n_within_1sd"],
            "n_same_sign": summary["n_same_sign"], "volumes_ml": summary.get("volumes_ml"),
            "diaphragm": {k: (summary.get("diaphragm") or {}).get(k) for k in ("dome_excursion_mm",
                                                                              "abdominal_pressure_Pa")}}


def _validate_presets(mesh: str | None, sets, out: Path | None, as_json: bool, threads: int, resume: bool,
                      overwrite: bool) -> None:
    """`thorax validate` with neither --preset nor --config: each preset (studies.presets.PRESETS)
    into OUT/<name>, every config and mesh checked before the first run; one table or JSON."""
    from rich.console import Console

    from taichi_thorax.studies.presets import PRESETS, preset_path

    paths = {name: preset_path(name) for name in PRESETS}
    cfgs = {name: _config(p, mesh, sets) for name, p in paths.items()}
    for name, cfg in cfgs.items():
        _preflight(cfg, paths[name])
    out = out or _default_out("validate", cfgs[PRESETS[0]], None)
    summaries = {name: _run(cfg, out / name, resume, threads, "cpu", paths[name], overwrite=overwrite, preset=name)
                 for name, cfg in cfgs.items()}
    from taichi_thorax.studies.presets import write_preset_comparison

    write_preset_comparison(summaries, out)
    if as_json:
        from taichi_thorax.io.atomic import json_default

        typer.echo(json.dumps({n: _validation(s) for n, s in summaries.items()}, indent=2, default=json_default))
        return
    _print_side_by_side(Console(), summaries, out)


def _print_side_by_side(con, summaries: dict, out: Path) -> None:
    """One table: each marker quantity's experiment mean +- SD and each preset's value (* within
    1 SD), then the counts, the lung volume rise and the rib-cage share of the chest wall."""
    from rich.table import Table

    names = list(summaries)
    t = Table(title="marker amplitudes in mm: experiment and each preset (* within 1 SD)")
    for c in ("marker", "component", "experiment mean ± SD", *names):
        t.add_column(c, justify="left" if c in ("marker", "component") else "right")
    rows = {n: s["comparison"] for n, s in summaries.items()}
    for i, r in enumerate(rows[names[0]]):
        exp = "-" if r["exp_mean_mm"] is None else f"{r['exp_mean_mm']:.2f} ± {r['exp_sd_mm']:.2f}"
        cells = [f"{rows[n][i]['simulated_mm']:.2f}{' *' if rows[n][i].get('within_1sd') else ''}" for n in names]
        t.add_row(r["marker"], r["component"], exp, *cells)

    def fmt(v, spec: str, scale: float = 1.0) -> str:
        return "-" if v is None else format(v * scale, spec)

    t.add_section()
    t.add_row("within 1 SD", "", "", *(f"{summaries[n]['n_within_1sd']}/16" for n in names))
    t.add_row("same sign", "", "", *(f"{summaries[n]['n_same_sign']}/16" for n in names))
    # the two volume rows compare with the calibration targets of STUDY.md §4.3, not the experiment
    t.add_row("lung volume rise", "mL", "target 450 (350-600)",
              *(fmt(summaries[n].get("lung_volume_rise_ml"), ".0f") for n in names))
    t.add_row("rib-cage share", "%", "target 40-60",
              *(fmt((summaries[n].get("volumes_ml") or {}).get("rib_cage_share"), ".0f", 100.0) for n in names))
    t.add_row("dome excursion", "mm", "target 10-20",
              *(fmt((summaries[n].get("diaphragm") or {}).get("dome_excursion_mm"), ".1f") for n in names))
    con.print(t)
    con.print(f"results in {', '.join(str(out / n) for n in names)}; chart {out / 'presets_vs_experiment.png'}")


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
    v = summary.get("volumes_ml") or {}

    def ml(key: str) -> str:
        return "-" if v.get(key) is None else f"{v[key]:.0f}"

    share = v.get("rib_cage_share")
    con.print(f"volume changes to end-inspiration, mL: lung {ml('lung')}, RCp {ml('rcp')}, RCa {ml('rca')}, "
              f"abdomen {ml('abdomen')}; rib-cage share {'-' if share is None else f'{share:.0%}'}",
              markup=False, highlight=False)
    ctl = summary.get("control")
    if ctl:
        con.print(f"control run (no drive, {out / ctl['out']}): largest marker drift {ctl['max_abs_mm']:.2f} mm",
                  markup=False, highlight=False)
    tm = summary["timing"]
    con.print(f"wall {tm['wall_s']:.1f} s, {tm['steps']} steps, dt {tm['dt_s'] * 1e6:.1f} us, "
              f"{tm['steps_per_s']:.0f} steps/s; results in {out}")
