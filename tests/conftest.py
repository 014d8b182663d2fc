"""Shared fixtures: Taichi is initialised on the CPU backend, afresh for each test module.

With pytest-xdist workers (`-n N`), each worker runs Taichi on one thread (THORAX_THREADS=1, which
the subprocesses the tests start inherit): N processes each spinning up a thread pool of all cores
would oversubscribe the machine, and Taichi's pool spin-waits.
"""
import os

import pytest

if os.environ.get("PYTEST_XDIST_WORKER") and not os.environ.get("THORAX_THREADS"):
    os.environ["THORAX_THREADS"] = "1"

from taichi_thorax.solver import init_taichi, reset_taichi


@pytest.fixture(scope="session")
def synthetic_study_mesh(tmp_path_factory):
    """A small synthetic thorax (tests/io/test_io_synthetic.py) saved once per test run: every
    part, body, landmark and spring set the breathing study needs, at a fraction of the coarse
    mesh's cost, for the tests of the run folder, stops and resumes."""
    import importlib.util
    from pathlib import Path

    from taichi_thorax.io.meshes import save_mesh

    spec = importlib.util.spec_from_file_location(
        "synthetic_thorax", Path(__file__).resolve().parent / "io" / "test_io_synthetic.py")
    syn = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(syn)
    path = tmp_path_factory.mktemp("synthetic") / "syn.vtu"
    save_mesh(syn.synthetic_thorax(), path)
    return path


@pytest.fixture(scope="session")
def synthetic_study_mesh_with_rib_tips(synthetic_study_mesh, tmp_path_factory):
    """The synthetic thorax with the rib-tip landmarks (rib_7..12_tip_left/right: each rib's last
    node) that the diaphragm's costal insertions need."""
    from dataclasses import replace

    from taichi_thorax.io.meshes import load_mesh, save_mesh

    mesh = load_mesh(synthetic_study_mesh)
    lm = dict(mesh.landmarks)
    for k in range(7, 13):
        for side in ("left", "right"):
            lm[f"rib_{k}_tip_{side}"] = int(mesh.bodies[f"rib_{k}_{side}"].body_nodes[-1])
    path = tmp_path_factory.mktemp("synthetic_tips") / "syn_tips.vtu"
    save_mesh(replace(mesh, landmarks=lm), path)
    return path


@pytest.fixture(scope="session", autouse=True)
def taichi_cpu():
    """ti.init for the suite (with reset_taichi below, the only places tests start Taichi)."""
    return init_taichi("cpu")


@pytest.fixture(scope="module", autouse=True)
def taichi_fresh_per_module(taichi_cpu):
    """A fresh runtime per test module. The study tests build dozens of solvers, each with its own
    fields and kernels, and one runtime holding the whole suite's can crash with a segmentation
    fault near its end (seen on a fresh clone). No module fixture keeps Taichi objects across modules."""
    yield reset_taichi()
