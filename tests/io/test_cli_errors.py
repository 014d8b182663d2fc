"""Every ordinary mistake gets one clear message and a non-zero exit from `thorax`, never a traceback.

Each case runs the real `thorax` app (cli/main.py) in-process and checks the exit status, that
the error went through the handler (SystemExit, no "Traceback") and that the message names the
file, key, element or folder. None of them starts a study: the checks fire before the run.
"""
import dataclasses
import errno
import importlib.util
import json
import os
import pathlib
import subprocess
import sys
from pathlib import Path

import meshio
import numpy as np
import pytest
from typer.testing import CliRunner

from taichi_thorax.errors import UsageError
from taichi_thorax.geometry.box import box_mesh
from taichi_thorax.io.meshes import file_sha256, save_mesh, sidecar_path
from thorax_cli.main import app

ROOT = Path(__file__).resolve().parents[2]
RANDOM = bytes(np.random.default_rng(19).integers(0, 256, 400, dtype=np.uint8)) + b"\x92\xff"


def _load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_syn = _load("_err_synth", Path(__file__).with_name("test_io_synthetic.py"))
runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def fails(r, code, *words):
    """The command exited with `code` through the handler, and its message names every word."""
    assert r.exit_code == code, r.output
    assert isinstance(r.exception, SystemExit), repr(r.exception)  # not an escaped exception
    assert "Traceback" not in r.output
    assert "error:" in r.output
    for w in words:
        assert str(w) in r.output, (w, r.output)


@pytest.fixture(autouse=True)
def no_study(monkeypatch):
    """A check that failed to fire would start a study: stop it at once instead."""
    import taichi_thorax.studies.breathe as breathe

    real = breathe.run_breathe

    def guarded(cfg, out, **kw):
        if not getattr(guarded, "allowed", False):
            raise AssertionError("the study started")
        return real(cfg, out, **kw)

    monkeypatch.setattr(breathe, "run_breathe", guarded)
    monkeypatch.delenv("THORAX_DEBUG", raising=False)
    monkeypatch.delenv("THORAX_THREADS", raising=False)
    return guarded


@pytest.fixture()
def study_mesh(tmp_path):
    """A small valid study mesh (parts, markers, spring sets) in its own folder."""
    return save_mesh(_syn.synthetic_thorax(), tmp_path / "syn" / "syn.vtu")


BOX = box_mesh(2, 2, 2, size=(200.0, 200.0, 200.0))
HALVES = np.where(np.arange(BOX.n_tets) < BOX.n_tets // 2, 1, 2)  # tags 1 and 2


def _box_vtu(folder, tags, name="user.vtu"):
    """A 2 x 2 x 2 box of tets (mm) with cell data 'tag' (one value per tet, any dtype)."""
    p = folder / name
    meshio.write(p, meshio.Mesh(BOX.node_x, [("tetra", BOX.tet_nodes)], cell_data={"tag": [np.asarray(tags)]}))
    return p


# ------------------------------------------------------------------ meshes and configs

def test_validate_and_convergence_with_a_misspelled_mesh(tmp_path):
    fails(run("validate", "--mesh", "corse", "--out", tmp_path / "v"), 1, "corse", "thorax mesh")
    fails(run("convergence", "--meshes", "corse", "--out", tmp_path / "c"), 1, "corse")
    # every mesh is checked before the first one runs
    fails(run("convergence", "--meshes", "coarse,corse", "--out", tmp_path / "c2"), 1, "corse")
    assert not (tmp_path / "c2" / "coarse").exists()


def test_validate_and_convergence_with_a_bad_config(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("protocol = 3\n")
    for cmd in (["validate"], ["convergence", "--meshes", "coarse"]):
        fails(run(*cmd, "--config", bad, "--out", tmp_path / "o"), 2, "bad.toml", "'protocol'")
    bad.write_text("[protocol]\nsettle_mss = 10\n")
    fails(run("validate", "--config", bad), 2, "bad.toml", "protocol.settle_mss", "unknown key")


def test_random_bytes_as_a_config_or_a_part_map(tmp_path):
    rnd = tmp_path / "random.toml"
    rnd.write_bytes(RANDOM)
    for cmd in (["validate"], ["breathe"], ["activation", "--out", tmp_path / "a"]):
        fails(run(*cmd, "--config", rnd), 2, "random.toml", "not UTF-8")
    mesh_p = _box_vtu(tmp_path, HALVES)
    fails(run("import", mesh_p, rnd, "--out", tmp_path / "o.vtu"), 1, "random.toml", "not UTF-8")


def test_a_sidecar_of_random_bytes(tmp_path):
    p = save_mesh(_syn.synthetic_thorax(), tmp_path / "m.vtu")
    sidecar_path(p).write_bytes(RANDOM)
    fails(run("info", p), 1, "m.json", "not UTF-8", "not valid JSON")


def test_a_truncated_vtu_whose_sidecar_matches(tmp_path):
    """meshio calls sys.exit on a file no reader takes; the message names the file instead."""
    p = save_mesh(_syn.synthetic_thorax(), tmp_path / "m.vtu")
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    side = json.loads(sidecar_path(p).read_text())
    side["vtu_sha256"] = file_sha256(p)
    sidecar_path(p).write_text(json.dumps(side))
    fails(run("info", p), 1, str(p), "truncated")
    fails(run("render", p, "--out", tmp_path / "png"), 1, str(p), "truncated")


def test_import_rejects_non_integer_cell_tags(tmp_path):
    """Float tags 1.5 and 2.5 were truncated to 1 and 2, which put the cells in the wrong parts."""
    tags = HALVES.astype(float)
    tags[7], tags[30] = 1.5, 2.5
    mesh_p = _box_vtu(tmp_path, tags)
    pm = tmp_path / "map.toml"
    pm.write_text("[parts]\nsoft_tissue = 1\nmattress = 2\n")
    fails(run("import", mesh_p, pm, "--out", tmp_path / "o.vtu"), 1, "'tag'", "element 7", "1.5", "map.toml")
    assert not (tmp_path / "o.vtu").exists()
    # whole numbers stored as floats are still tags
    mesh_p = _box_vtu(tmp_path, HALVES.astype(float))
    r = run("import", mesh_p, pm, "--out", tmp_path / "o.vtu")
    assert r.exit_code == 0, r.output


# ------------------------------------------------------------------ folders

@pytest.mark.parametrize("cmd", ["activation", "render", "validate", "breathe"])
def test_an_out_folder_below_a_file(tmp_path, study_mesh, no_study, cmd):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    out = blocker / "sub"
    no_study.allowed = True  # the run folder is made before any step
    args = {"activation": ["activation"], "render": ["render", study_mesh],
            "validate": ["validate", "--mesh", study_mesh], "breathe": ["breathe", "--mesh", study_mesh]}[cmd]
    # the run folder's own message (io.runs) names the folder; the handler's also the file in the way
    words = [str(out)] + (["is a file, not a folder"] if cmd in ("activation", "render") else [])
    fails(run(*args, "--out", out), 1, *words)


def test_a_read_only_out_folder(tmp_path, monkeypatch):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    if os.access(ro, os.W_OK):  # root writes anywhere: let the file system refuse as it would
        real = pathlib.Path.mkdir

        def mkdir(self, *a, **kw):
            if ro in self.parents:
                raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(self))
            return real(self, *a, **kw)

        monkeypatch.setattr(pathlib.Path, "mkdir", mkdir)
    try:
        fails(run("activation", "--out", ro / "plots"), 1, str(ro / "plots"), "Permission denied", "writable")
    finally:
        ro.chmod(0o700)


# ------------------------------------------------------------------ the breathing study's inputs

def test_breathe_on_an_imported_mesh_without_landmarks(tmp_path):
    """The mesh imports fine, but the study needs the eight markers: named before the run starts
    (it was `KeyError: 'marker_1'`)."""
    mesh_p = _box_vtu(tmp_path, HALVES.astype(np.int32))
    pm = tmp_path / "map.toml"
    pm.write_text('[mesh]\nunits = "mm"\n[parts]\nsoft_tissue = 1\nmattress = 2\n')
    user = tmp_path / "user_model.vtu"
    r = run("import", mesh_p, pm, "--out", user)
    assert r.exit_code == 0, r.output
    out = tmp_path / "run"
    fails(run("breathe", "--mesh", user, "--out", out), 1, str(user), "marker_1", "marker_8", "[landmarks]")
    assert not out.exists()


def test_a_misspelled_muscle_set(tmp_path, study_mesh):
    cfg = tmp_path / "typo.toml"
    cfg.write_text("[muscles.alpha]\neic_laterl = [0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5]\n")
    fails(run("validate", "--config", cfg, "--mesh", study_mesh, "--out", tmp_path / "o"), 2,
          "typo.toml", "muscles.alpha.eic_laterl", "eic_lateral, eic_dorsal")
    cfg.write_text("[muscles.curves.iic_parasternl]\nonset = 0.1\n")
    fails(run("breathe", "--config", cfg, "--mesh", study_mesh, "--out", tmp_path / "o"), 2,
          "muscles.curves.iic_parasternl", "iic_parasternal")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("value", ["nan", "inf", "1e308"])
def test_gravity_must_be_finite_and_in_range(tmp_path, value):
    cfg = tmp_path / "g.toml"
    cfg.write_text(f"[solver]\ngravity_m_s2 = [{value}, 0.0, 0.0]\n")
    fails(run("validate", "--config", cfg), 2, "g.toml", "solver.gravity_m_s2")


def test_thorax_threads_not_a_number(tmp_path, study_mesh, monkeypatch):
    monkeypatch.setenv("THORAX_THREADS", "abc")
    fails(run("validate", "--mesh", study_mesh, "--out", tmp_path / "o"), 2, "THORAX_THREADS", "'abc'")
    from taichi_thorax.solver import init_taichi

    with pytest.raises(UsageError, match="THORAX_THREADS"):  # also once Taichi is running
        init_taichi("cpu")


# ------------------------------------------------------------------ the handler itself

def test_debug_shows_the_exception_and_usage_errors_are_unchanged(tmp_path, monkeypatch):
    r = run("--debug", "validate", "--mesh", "corse")
    assert type(r.exception).__name__ == "MeshNotFoundError"
    monkeypatch.setenv("THORAX_DEBUG", "1")
    assert type(run("info", "corse").exception).__name__ == "MeshNotFoundError"
    monkeypatch.delenv("THORAX_DEBUG")
    r = run("validate", "--no-such-option")
    assert r.exit_code == 2 and "No such option" in r.output and "Traceback" not in r.output


def test_the_installed_command_prints_no_traceback(tmp_path):
    """The real process: typer's pretty traceback must not appear either."""
    env = {**os.environ, "THORAX_MESH_DIR": str(tmp_path), "NO_COLOR": "1"}
    env.pop("THORAX_DEBUG", None)
    exe = Path(sys.executable).with_name("thorax")
    cmd = [str(exe)] if exe.is_file() else [sys.executable, "-m", "thorax_cli.main"]
    p = subprocess.run([*cmd, "info", "corse"], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert p.returncode == 1, p.stderr
    assert "Traceback" not in p.stdout + p.stderr and "╭" not in p.stderr
    assert p.stderr.startswith("error: mesh 'corse'"), p.stderr


# ------------------------------------------------------------------ elements numbered as in the file

def test_an_inverted_tet_is_named_by_its_number_in_the_file():
    """The cartilage tets leave the mesh (model.cartilage) before the model is built; the inverted
    tet is still reported by its index in the file (6356 was reported as 5984)."""
    from taichi_thorax.model.build import ModelError
    from taichi_thorax.studies.assemble import ModelConfig, assemble
    from taichi_thorax.studies.breathe import load_study_mesh

    mesh, _ = load_study_mesh("coarse")
    cart = mesh.tets_of("cartilage")
    soft = mesh.tets_of("soft_tissue")
    e = int(soft[soft > cart.min()][-1])  # a soft-tissue tet after some cartilage tets
    assert (cart < e).sum() > 0
    t = mesh.tet_nodes.copy()
    t[e, [1, 2]] = t[e, [2, 1]]
    with pytest.raises(ModelError, match=rf"tet {e} \(part 'soft_tissue'\) is inverted"):
        assemble(dataclasses.replace(mesh, tet_nodes=t), ModelConfig())
