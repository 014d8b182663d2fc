"""`thorax bench`: solver throughput on a generated tetrahedral box."""
from __future__ import annotations

import json

import typer


def register(app: typer.Typer) -> None:
    @app.command()
    def bench(
        tets: int = typer.Option(100_000, min=1000, max=20_000_000, help="approximate tet count of the box"),
        steps: int = typer.Option(500, min=1, help="timed steps"),
        threads: int = typer.Option(0, min=0, help="CPU threads (0: all cores)"),
        arch: str = typer.Option("cpu", help="cpu | cuda | auto"),
        contact: bool = typer.Option(False, "--contact",
                                     help="also time body-mattress contact on a realistic mattress"),
        as_json: bool = typer.Option(False, "--json", help="print the figures as JSON"),
    ) -> None:
        """Tet force + integration throughput (M tet-steps/s) and peak memory; with --contact the
        contact cost per step on a 0.1 x 0.5 x 1.0 m foam mattress under an 11k-node skin."""
        from taichi_thorax.solver import init_taichi
        from taichi_thorax.studies.bench import run_bench

        init_taichi(arch, threads or None)
        r = run_bench(n_tets=tets, steps=steps)
        if contact:
            from taichi_thorax.studies.contact_bench import run_contact_bench

            c = run_contact_bench(mattress_cell_m=0.02, skin_spacing_m=0.005, steps=200)
            r["contact"] = {k: c[k] for k in ("contact_us_per_step", "us_per_step", "contact_fraction",
                                              "rebuild_us", "n_skin_nodes", "n_triangles") if k in c}
        if as_json:
            typer.echo(json.dumps(r, indent=2))
            return
        from rich.console import Console
        from rich.table import Table

        t = Table(title="thorax bench: neo-Hookean tets + gather + leapfrog, gravity")
        t.add_column("figure")
        t.add_column("value", justify="right")
        for k, v in (("arch", r["arch"]), ("threads", r["threads"]), ("nodes", r["n_nodes"]),
                     ("tets", r["n_tets"]), ("steps", r["steps"]), ("wall time [s]", f"{r['wall_s']:.3f}"),
                     ("time per step [us]", f"{r['us_per_step']:.1f}"),
                     ("M tet-steps/s", f"{r['M_tet_steps_per_s']:.2f}"),
                     ("peak memory [MB]", f"{r['peak_memory_mb']:.0f}")):
            t.add_row(k, str(v))
        for k, v in r.get("contact", {}).items():
            t.add_row(f"contact: {k}", f"{v:.4g}" if isinstance(v, float) else str(v))
        Console().print(t)
