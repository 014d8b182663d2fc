"""`thorax sweep`, `thorax sensitivity`, `thorax calibrate` and `thorax compress`."""
from __future__ import annotations

import json
from pathlib import Path

import typer

SCHEDULER = typer.Option(None, "--scheduler", help="address of a running Dask scheduler, e.g. tcp://HOST:8786 "
                                                   "[default: a LocalCluster on this machine]")
WORKERS = typer.Option(None, "--workers", min=0, help="LocalCluster workers [default: cores / threads per case]; "
                                                      "0: run the cases one by one in this process, without Dask")
THREADS = typer.Option(None, "--threads-per-case", min=1, help="Taichi CPU threads of one case [default: the "
                                                               "spec's threads_per_case]")
RESUME = typer.Option(False, "--resume", help="continue a stopped study: finished cases are reused, stopped "
                                              "ones resume from their checkpoints")
OVERWRITE = typer.Option(False, "--overwrite", help="delete the folder's earlier study first")
AS_JSON = typer.Option(False, "--json", help="print the study's summary as JSON")


def _study(spec: Path, command: str, threads: int | None):
    from taichi_thorax.params.spec import load_study

    study = load_study(spec, command)
    if threads:
        study.spec = study.spec.model_copy(update={"threads_per_case": threads})
    return study


def _run(command: str, spec: Path, out: Path | None, scheduler, workers, threads, resume, overwrite, as_json,
         **kw) -> None:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from taichi_thorax.params.executor import Executor

    con = Console(stderr=as_json)
    study = _study(spec, command, threads)  # errors: the one handler of cli/errors.py
    out = out or Path("runs") / f"{command}-{spec.stem}"
    from taichi_thorax.params.calibrate import run_calibrate
    from taichi_thorax.params.sensitivity import run_sensitivity
    from taichi_thorax.params.sweep import run_sweep

    runner = {"sweep": run_sweep, "sensitivity": run_sensitivity, "calibrate": run_calibrate}[command]
    with Executor(scheduler, workers, study.spec.threads_per_case) as ex:
        con.print(f"{command}: {study.kind.name} cases in {out}; " +
                  ("in this process" if ex.serial else f"{ex.slots} Dask workers, dashboard {ex.dashboard}"),
                  markup=False, highlight=False, soft_wrap=True)
        with Progress(TextColumn(f"[bold]{command}"), BarColumn(), MofNCompleteColumn(),
                      TextColumn("{task.fields[last]}"), TimeElapsedColumn(), console=con) as bar:
            task = bar.add_task(command, total=None, last="")

            def progress(n, total, name, result):
                state = result.get("status", "?")
                bar.update(task, completed=n, total=total, last=f"case {name} {state}")
                if state != "finished":
                    con.print(f"case {name}: {result.get('error', state)}", style="yellow", markup=False)

            try:
                summary = runner(study, out, ex, resume=resume, overwrite=overwrite, progress=progress, **kw)
            except KeyboardInterrupt as err:
                con.print(f"stopped; continue with the same command and --resume (folder {out})", style="yellow",
                          markup=False, highlight=False, soft_wrap=True)
                raise typer.Exit(getattr(err, "exit_code", 130))
    if as_json:
        typer.echo(json.dumps(summary, indent=2, default=str))
    else:
        _print(con, command, summary, out)


def _print(con, command: str, s: dict, out: Path) -> None:
    from rich.table import Table

    if command == "sensitivity" and s.get("ranking"):
        t = Table(title=f"Morris ranking ({s['runs']} runs, {s['trajectories']} trajectories)")
        t.add_column("parameter")
        t.add_column("score", justify="right")
        for r in s["ranking"]:
            t.add_row(r["parameter"], f"{r['score']:.3f}")
        con.print(t)
    if command == "calibrate" and "best_params" in s:
        con.print(f"best trial {s['best_trial']} (objective {s['best_objective']:.4g}): "
                  + ", ".join(f"{k} = {v:.6g}" for k, v in s["best_params"].items()), markup=False)
        con.print(f"best config: {s.get('best_config')}", markup=False)
    failed = s.get("failed") or []
    if failed:
        con.print(f"{len(failed)} case(s) did not finish: {', '.join(failed)} (see cases.csv)", style="yellow")
    con.print(f"results in {out}", markup=False)


def register(app: typer.Typer) -> None:
    @app.command()
    def sweep(spec: Path = typer.Argument(..., help="study spec (TOML) with a [sweep] grid or cases"),
              out: Path = typer.Option(None, "--out", "-o", help="study folder (default runs/sweep-<spec>)"),
              scheduler: str = SCHEDULER, workers: int = WORKERS, threads_per_case: int = THREADS,
              resume: bool = RESUME, overwrite: bool = OVERWRITE, as_json: bool = AS_JSON) -> None:
        """Run a list or grid of overrides of one study; cases.csv and sweep.png."""
        _run("sweep", spec, out, scheduler, workers, threads_per_case, resume, overwrite, as_json)

    @app.command()
    def sensitivity(spec: Path = typer.Argument(..., help="study spec (TOML) with [[parameters]] and "
                                                          "[sensitivity]"),
                    out: Path = typer.Option(None, "--out", "-o", help="study folder (default "
                                                                       "runs/sensitivity-<spec>)"),
                    scheduler: str = SCHEDULER, workers: int = WORKERS, threads_per_case: int = THREADS,
                    resume: bool = RESUME, overwrite: bool = OVERWRITE, as_json: bool = AS_JSON) -> None:
        """Morris screening (SALib) of the declared parameters: mu* and sigma per output, ranking."""
        _run("sensitivity", spec, out, scheduler, workers, threads_per_case, resume, overwrite, as_json)

    @app.command()
    def calibrate(spec: Path = typer.Argument(..., help="study spec (TOML) with [[parameters]] and [[targets]]"),
                  out: Path = typer.Option(None, "--out", "-o", help="study folder (default runs/calibrate-<spec>)"),
                  storage: str = typer.Option(None, "--storage", help="Optuna storage, an SQLAlchemy URL "
                                                                      "[default: sqlite:///OUT/study.db]"),
                  trials: int = typer.Option(None, "--trials", min=1, help="trials in all [default: the spec's]"),
                  scheduler: str = SCHEDULER, workers: int = WORKERS, threads_per_case: int = THREADS,
                  resume: bool = RESUME, overwrite: bool = OVERWRITE, as_json: bool = AS_JSON) -> None:
        """Optuna TPE over the declared parameters against the declared targets; best.toml."""
        _run("calibrate", spec, out, scheduler, workers, threads_per_case, resume, overwrite, as_json,
             storage=storage, trials=trials)

    @app.command()
    def compress(config: Path = typer.Option(None, help="config (TOML) with the keys of CompressConfig"),
                 out: Path = typer.Option(Path("runs") / "compress", "--out", "-o", help="run folder"),
                 resume: bool = typer.Option(False, "--resume", help="continue a stopped run"),
                 overwrite: bool = typer.Option(False, "--overwrite", help="delete the folder's results first"),
                 threads: int = typer.Option(1, min=0, help="CPU threads (0: all cores)"),
                 sets: list[str] = typer.Option(None, "--set", help="override a config key, KEY=VALUE (repeatable), "
                                                                    "e.g. --set material.E_pa=8e3"),
                 as_json: bool = AS_JSON) -> None:
        """A material block under a plate's weight: top displacement against the closed form (HyperFoam)."""
        from rich.console import Console

        from taichi_thorax.config import load_toml, with_overrides
        from taichi_thorax.solver import init_taichi
        from taichi_thorax.studies.compress import CompressConfig, run_compress

        cfg = load_toml(CompressConfig, config) if config else CompressConfig()
        cfg = with_overrides(cfg, sets or (), str(config or "<defaults>"))
        init_taichi("cpu", threads or None)
        s = run_compress(cfg, out, resume=resume, overwrite=overwrite)
        if as_json:
            typer.echo(json.dumps(s, indent=2))
            return
        a = s.get("analytic")
        Console().print(f"top displacement {s['top_displacement_mm']:.3f} mm (strain {s['strain']:.4f})"
                        + (f"; closed form {a['top_displacement_mm']:.3f} mm, error {a['relative_error']:+.2%}"
                           if a else "") + f"; results in {out}", markup=False, highlight=False)
