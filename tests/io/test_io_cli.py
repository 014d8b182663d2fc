"""The mesh/info/render/import commands on a Typer app built here (cli/main.py wires them)."""
import importlib.util
import json
import sys
import types
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from taichi_thorax.io.meshes import load_mesh, read_manifest, save_mesh
from thorax_cli.errors import ThoraxGroup

ROOT = Path(__file__).resolve().parents[2]


def _load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_syn = _load("_cli_synth", Path(__file__).with_name("test_io_synthetic.py"))
_imp = _load("_cli_import", Path(__file__).with_name("test_io_import.py"))
from thorax_cli import mesh_cmds  # noqa: E402


@pytest.fixture()
def app():
    a = typer.Typer(cls=ThoraxGroup)  # the `thorax` app's error handler
    mesh_cmds.register(a)
    return a


runner = CliRunner()


def test_info_json_and_table(app, tmp_path, monkeypatch):
    monkeypatch.setenv("THORAX_MESH_DIR", str(tmp_path))
    m = _syn.synthetic_thorax()
    save_mesh(m, tmp_path / "coarse.vtu")
    r = runner.invoke(app, ["info", "coarse", "--json"])
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout)
    for key in ("n_nodes", "n_tets", "parts", "springs", "cage", "quality"):
        assert key in info
    assert info["n_tets"] == m.n_tets
    assert set(info["parts"]["lung"]) >= {"n_tets", "volume_m3", "mass_kg"}
    assert set(info["cage"]) >= {"width_mm", "depth_mm", "height_mm"}
    assert set(info["quality"]) >= {"min_volume_m3", "min_dihedral_deg", "max_aspect"}
    assert info["springs"]["eic_dorsal"] == len(m.springs_of("eic_dorsal"))
    r = runner.invoke(app, ["info", str(tmp_path / "coarse.vtu")])
    assert r.exit_code == 0, r.output
    for word in ("parts", "spring sets", "eic_lateral", "rib cage", "dihedral", "marker_1"):
        assert word in r.stdout


def test_missing_mesh_is_one_clear_error(app, tmp_path, monkeypatch):
    monkeypatch.setenv("THORAX_MESH_DIR", str(tmp_path))
    r = runner.invoke(app, ["info", "fine"])
    assert r.exit_code == 1
    assert "thorax mesh --mesh fine" in r.output and "Traceback" not in r.output


def test_render(app, tmp_path):
    p = save_mesh(_syn.synthetic_thorax(), tmp_path / "m.vtu")
    r = runner.invoke(app, ["render", str(p), "--out", str(tmp_path / "png")])
    assert r.exit_code == 0, r.output
    pngs = sorted((tmp_path / "png").glob("*.png"))
    assert len(pngs) == 6 and all(q.stat().st_size > 10_000 for q in pngs)


def test_import(app, tmp_path):
    mesh_p, _ = _imp._write_mesh(tmp_path, flip=(1,))
    pm = _imp._toml(tmp_path, _imp.PART_MAP)
    out = tmp_path / "out" / "user.vtu"
    r = runner.invoke(app, ["import", str(mesh_p), str(pm), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "flipped 1 inverted tets" in r.stdout
    assert load_mesh(out).part_names == ("soft_tissue", "sternum")
    bad = _imp._toml(tmp_path, "[parts]\nsoft_tissue = 1\nlung = 7\n", "bad.toml")
    r = runner.invoke(app, ["import", str(mesh_p), str(bad), "--out", str(out)])
    assert r.exit_code == 1 and "parts.lung" in r.output and "bad.toml" in r.output


def test_mesh_command_with_a_stand_in_generator(app, tmp_path, monkeypatch):
    calls = []

    def generate_model(resolution, flare=True, soft_tissue=True):
        calls.append((resolution, flare, soft_tissue))
        return _syn.synthetic_thorax()

    fake = types.ModuleType("taichi_thorax.geometry.generate")
    fake.generate_model = generate_model
    monkeypatch.setitem(sys.modules, "taichi_thorax.geometry.generate", fake)
    monkeypatch.setenv("THORAX_MESH_DIR", str(tmp_path))
    r = runner.invoke(app, ["mesh", "--resolution", "coarse", "--no-flare"])
    assert r.exit_code == 0, r.output
    assert calls == [("coarse", False, True)]
    assert (tmp_path / "coarse_noflare.vtu").is_file()
    assert "coarse_noflare.vtu" in read_manifest(tmp_path)["files"]
    out = tmp_path / "x" / "c.vtu"
    r = runner.invoke(app, ["mesh", "-r", "fine", "--out", str(out), "--no-manifest"])
    assert r.exit_code == 0 and out.is_file() and read_manifest(out.parent) is None
    r = runner.invoke(app, ["info", "coarse_noflare", "--json"])
    assert r.exit_code == 0 and json.loads(r.stdout)["n_tets"] > 0


def test_convergence_names_folders_by_mesh_stem_and_reuses_finished_runs(tmp_path):
    """A mesh given as a path runs in OUT/<stem> (not the path itself), and --resume reuses a
    finished run's summary instead of running it again."""
    from thorax_cli import breathe_cmd

    a = typer.Typer(cls=ThoraxGroup)  # the `thorax` app's error handler
    breathe_cmd.register(a)
    out = tmp_path / "conv"
    for name, shift in (("meshA", 0.0), ("meshB", 0.5)):
        f = out / name
        f.mkdir(parents=True)
        (f / "status.json").write_text(json.dumps({"state": "finished"}))
        markers = {str(m): {"normal_mm": 1.0 + shift, "tangential_mm": 2.0} for m in range(1, 9)}
        (f / "summary.json").write_text(json.dumps({"markers": markers, "mesh": {"n_tets": 10},
                                                    "timing": {"wall_s": 1.0}}))
    r = runner.invoke(a, ["convergence", "--meshes", f"{tmp_path}/x/meshA.vtu,meshB", "--out", str(out),
                          "--resume"])
    assert r.exit_code == 0, r.output
    assert "reusing the finished run" in r.output
    res = json.loads((out / "convergence.json").read_text())
    assert res["amplitudes_mm"]["normal_1"] == [1.0, 1.5]


def test_breathe_mesh_comes_from_the_config_unless_the_option_names_one(tmp_path, monkeypatch):
    """`thorax breathe --config runs/breathe_fine.toml` used to run the default mesh: the --mesh
    option's own default overrode the config's mesh key."""
    from thorax_cli import breathe_cmd as mod

    seen = []

    def fake_run(cfg, out, *args, **kwargs):
        seen.append((cfg.mesh, cfg.target_dt_s))
        raise ValueError("stop here")

    monkeypatch.setattr(mod, "_run", fake_run)
    a = typer.Typer(cls=ThoraxGroup)  # the `thorax` app's error handler
    mod.register(a)
    toml = tmp_path / "fine.toml"
    toml.write_text('mesh = "fine"\ntarget_dt_s = 6e-5\n')
    for args in (["--config", str(toml)], ["--config", str(toml), "--mesh", "coarse"], []):
        runner.invoke(a, ["breathe", *args, "--out", str(tmp_path / "run")])
    assert seen == [("fine", 6e-5), ("coarse", 6e-5), ("default", 4e-4)]


def test_the_shipped_study_configs_parse():
    """Every study config in runs/ is a valid BreatheConfig (unknown keys, types and ranges); the
    parameter-study specs there (a top-level `study` key) are checked by tests/test_examples.py."""
    import tomllib

    from taichi_thorax.config import parse_config
    from taichi_thorax.studies.breathe import BreatheConfig

    files = sorted((ROOT / "runs").glob("*.toml"))
    assert {p.name for p in files} >= {"breathe.toml", "breathe_fine.toml", "breathe_diaphragm.toml"}
    for p in files:
        data = tomllib.loads(p.read_text())
        if "study" in data:
            continue
        cfg = parse_config(BreatheConfig, data)
        assert cfg.protocol.breathe_ms > 0, p
    opt = parse_config(BreatheConfig, tomllib.loads((ROOT / "runs" / "breathe_diaphragm.toml").read_text()))
    assert opt.interfaces.sliding_parts == ("viscera",) and opt.diaphragm.pdi_kPa == 1.0


def test_every_command_has_help_with_its_brackets():
    """`thorax COMMAND --help` works for every command, and help texts are plain text: the
    bracketed parts ([default: ...], [sweep]) are shown, not read as rich markup and dropped."""
    import typer
    from typer.testing import CliRunner

    from thorax_cli.main import app as thorax_app

    names = sorted(typer.main.get_command(thorax_app).commands)
    assert {"breathe", "sweep", "sensitivity", "calibrate", "compress"} <= set(names)
    runner = CliRunner()
    for name in names:
        r = runner.invoke(thorax_app, [name, "--help"])
        assert r.exit_code == 0, (name, r.output)
    def text(cmd):  # whitespace folded: the help is wrapped to the terminal's width
        return " ".join(runner.invoke(thorax_app, [cmd, "--help"]).output.split())

    assert "[default: the config's mesh" in text("breathe")
    assert "[sweep]" in text("sweep")
