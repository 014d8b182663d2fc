"""`thorax bench`: solver throughput on a generated tetrahedral box."""
from __future__ import annotations

import json
from pathlib import Path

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
        study: str = typer.Option(None, "--study", help="profile the breathing study's step on this mesh "
                                                        "(coarse | default | path) instead of the box"),
        preset: str = typer.Option("physiological", "--preset", help="with --study: the study's preset"),
        out: Path = typer.Option(None, "--out", help="with --study: the folder of its settled checkpoint "
                                                     "(default runs/bench-<preset>-<mesh>)"),
    ) -> None:
        """Tet force + integration throughput (M tet-steps/s) and peak memory; with --contact the
        contact cost per step on a 0.1 x 0.5 x 1.0 m foam mattress under an 11k-node skin; with
        --study the breathing study's step time by phase, beside its tets alone, from a settled
        state kept in --out (settled once, on the first run)."""
        from taichi_thorax.solver import init_taichi
        from taichi_thorax.studies.bench import run_bench

        if study is not None:
            _study(study, preset, out, steps, threads, arch, as_json)
            return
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


def _study(mesh: str, preset: str, out: Path | None, steps: int, threads: int, arch: str, as_json: bool) -> None:
    """`thorax bench --study`: studies.study_bench on the preset's config with --mesh `mesh`."""
    from rich.console import Console
    from rich.table import Table

    from taichi_thorax.config import load_toml, parse_config
    from taichi_thorax.solver import init_taichi
    from taichi_thorax.studies.breathe import BreatheConfig
    from taichi_thorax.studies.presets import preset_path
    from taichi_thorax.studies.study_bench import run_study_bench

    path = preset_path(preset)
    cfg = parse_config(BreatheConfig, {**load_toml(BreatheConfig, path).editable_dict(), "mesh": mesh}, str(path))
    out = out or Path("runs") / f"bench-{preset}-{Path(mesh).stem}"
    con = Console(stderr=True)
    init_taichi(arch, threads or None)
    r = run_study_bench(cfg, out, steps=steps, progress=None if as_json else lambda m: con.print(m, markup=False))
    if as_json:
        typer.echo(json.dumps(r, indent=2))
        return
    t = Table(title=f"thorax bench --study {mesh} ({preset}): {r['steps']} breath steps, {r['n_tets']} tets, "
                    f"{r['threads']} threads")
    t.add_column("phase")
    t.add_column("ms / step", justify="right")
    t.add_column("share", justify="right")
    total = sum(r["phases_s"].values())
    for k, v in r["phases_s"].items():
        t.add_row(k, f"{v * 1e3:.3f}", f"{100 * v / total:.1f} %")
    t.add_section()
    t.add_row("profiled step", f"{r['profiled_step_s'] * 1e3:.3f}", "")
    t.add_row("step_s (no clock; median of the pairs)", f"{r['step_s'] * 1e3:.3f}", "")
    t.add_row("tet_pass_s (tets, gather, integrate alone)", f"{r['tet_pass_s'] * 1e3:.3f}", "")
    t.add_row("ratio step / tet pass (median of the pairs)", f"{r['ratio']:.2f}", "")
    Console().print(t)
