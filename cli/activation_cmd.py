"""`thorax activation`: plot A(t) per set and the Hill force-length laws; print alpha per set and space."""
from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command()
    def activation(
        out: Path = typer.Option(Path("."), "--out", "-o", help="folder for activation.png and force_length.png"),
        config: Path = typer.Option(None, "--config", help="TOML with a MuscleConfig (default: built-in)"),
    ) -> None:
        """A(t) of each muscle set and f_a / F_PE against stretch as PNG, and the alpha table."""
        from rich.console import Console
        from rich.table import Table

        from taichi_thorax.config import load_toml
        from taichi_thorax.model.muscles import N_SPACES, MuscleConfig, alpha_table, muscle_sets
        from taichi_thorax.render.activation import plot_activation_curves, plot_force_length

        cfg = load_toml(MuscleConfig, config) if config is not None else MuscleConfig()
        out.mkdir(parents=True, exist_ok=True)
        base = config.parent if config is not None else None
        try:
            p1 = plot_activation_curves(cfg, out / "activation.png", base)
        except ValueError as err:
            typer.echo(f"activation table: {err}", err=True)
            raise typer.Exit(2)
        p2 = plot_force_length(cfg, out / "force_length.png")
        names, rows = alpha_table(cfg)
        t = Table(title="alpha per set and intercostal space (STUDY.md §3)")
        t.add_column("set")
        t.add_column("role")
        for k in range(1, N_SPACES + 1):
            t.add_column(str(k), justify="right")
        for n, r in zip(names, rows):
            role = cfg.curves[n].role if n in cfg.curves else "-"
            t.add_row(n, role, *[f"{a:.3f}" for a in r])
        con = Console()
        if con.width < 110:  # keep the nine spaces readable in narrow terminals and pipes
            con = Console(width=110)
        con.print(t)
        # the default model's sets without a space table (taichi_thorax.muscle_sets): space 0
        space0 = [ms.name for ms in muscle_sets(default=True) if ms.name not in cfg.alpha]
        if space0:
            con.print(f"alpha_other {cfg.alpha_other:g} for the springs outside the intercostal spaces: "
                      f"{', '.join(space0)}")
        tm = cfg.timing
        con.print(f"breath {tm.breath_s * 1e3:.0f} ms from t = {tm.start_s * 1e3:.0f} ms, inspiration "
                  f"{tm.t_insp_s * 1e3:.0f} ms; F_max {cfg.hill.F_max:g} N, C_sh {cfg.hill.C_sh:g}, C_PE {cfg.hill.C_PE:g}")
        con.print(f"wrote {p1} and {p2}")
