"""The generator's input is the same on every CPU, and a failed gmsh try moves on to the next.

numpy computes sin, cos, exp and power with SIMD code chosen by the CPU (AVX-512, AVX2, SSE), and
the paths differ in the last bits; gmsh turned such differences into a different mesh, or a
failed one, on another machine. A subprocess with numpy's SIMD dispatch switched off stands in for
that other machine here.
"""
import hashlib
import json
import os
import platform
import subprocess
import sys

import numpy as np
import pytest

from taichi_thorax.geometry import mesher
from taichi_thorax.geometry.trunk_cad import AttemptFailed, check_volume
from taichi_thorax.geometry.anatomy import GRID_MM, build_anatomy, quantize
from taichi_thorax.geometry.mesh import MeshError

_HASHES = """
import hashlib, json, numpy as np
from taichi_thorax.geometry.anatomy import build_anatomy, build_rib, build_spine, rib_head
from taichi_thorax.geometry import trunk_shape as M
from taichi_thorax.geometry.anatomy import quantize
a = build_anatomy(True)
spine = build_spine()
s = M.body_shape(a)
o = M.organ_sections(a, s)
def h(arrs, q=True):
    d = hashlib.sha256()
    for x in arrs:
        d.update(np.ascontiguousarray(quantize(x) if q else x).tobytes())
    return d.hexdigest()
out = {"anatomy": h([r.points for r in a.ribs.values()] + [c.points for c in a.cartilages.values()]
                    + [a.sternum] + [v.centre for v in a.vertebrae.values()], q=False),
       "sections": h([s.section(i) for i in range(len(s.z))]),
       "organs": h([x for v in o.values() for x in v]),
       "raw_ribs": h([build_rib(k, sd, rib_head(spine[f"T{k}"], sd), True).points
                      for k in range(1, 13) for sd in (-1, 1)], q=False)}
print(json.dumps(out))
"""


def _hashes(env_extra: dict) -> dict:
    env = {**os.environ, **env_extra}
    r = subprocess.run([sys.executable, "-c", _HASHES], env=env, capture_output=True, text=True, timeout=120)
    if r.returncode != 0:
        pytest.skip(f"numpy refused the SIMD setting {env_extra}: {r.stderr.strip()[-200:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _dispatched_features() -> list[str]:
    """numpy's CPU features beyond its baseline that this machine has (the dispatched ones)."""
    from numpy._core._multiarray_umath import __cpu_baseline__, __cpu_features__
    return [f for f, on in __cpu_features__.items() if on and f not in __cpu_baseline__]


def test_cad_input_is_identical_under_other_simd_paths():
    feats = _dispatched_features()
    if not feats:
        pytest.skip("numpy dispatches no SIMD extension beyond its baseline on this CPU")
    here = _hashes({})
    other = _hashes({"NPY_DISABLE_CPU_FEATURES": " ".join(feats)})
    # the anatomy handed to everything downstream, the skin sections and the organ sections:
    # the same bits with numpy's SIMD paths on and off
    for k in ("anatomy", "sections", "organs"):
        assert here[k] == other[k], k
    # without the grid the rib curves themselves differ in their last bits (on CPUs where numpy
    # dispatches SIMD transcendental functions; reported, not required)
    print("raw rib curves identical without the grid:", here["raw_ribs"] == other["raw_ribs"])


def test_quantize_is_exact_and_idempotent():
    x = np.array([0.1, -123.456789, 1e-12, 987.654321])
    q = quantize(x)
    assert np.array_equal(quantize(q), q)
    assert np.all(np.abs(q - x) <= 0.5 * GRID_MM)
    assert np.array_equal(np.round(q / GRID_MM), q / GRID_MM)  # exact multiples of the grid
    a = build_anatomy(True)
    for r in a.ribs.values():
        assert np.array_equal(quantize(r.points), r.points)


def test_failed_try_moves_on_and_is_recorded(monkeypatch):
    calls = []

    def fake_once(gmsh, anat, resolution, attempt):
        calls.append(attempt)
        if attempt == 0:
            raise AttemptFailed("Invalid boundary mesh (overlapping facets) on surface 7 surface 8")
        return mesher.RawMesh(np.zeros((4, 3)), np.array([[0, 1, 2, 3]]), np.zeros(1, np.int32), {}, {}, {},
                              {"attempt": attempt, **mesher.MESH_ATTEMPTS[attempt]})

    monkeypatch.setattr(mesher, "_mesh_trunk_once", fake_once)
    raw = mesher.mesh_trunk(None, "coarse")
    assert calls == [0, 1]
    assert raw.mesh_options["attempt"] == 1
    assert "overlapping facets" in raw.mesh_options["failed_attempts"][0]


def test_all_tries_failing_is_a_mesh_error_naming_the_surfaces(monkeypatch):
    def fake_once(gmsh, anat, resolution, attempt):
        raise AttemptFailed("Invalid boundary mesh (overlapping facets) on surface 7 surface 8 "
                            "[surface 7 (lung / soft_tissue), surface 8 (lung / soft_tissue)]")

    monkeypatch.setattr(mesher, "_mesh_trunk_once", fake_once)
    with pytest.raises(MeshError) as e:
        mesher.mesh_trunk(None, "coarse")
    msg = str(e.value)
    assert "coarse" in msg and "surface 7 (lung / soft_tissue)" in msg
    assert msg.count("attempt ") == len(mesher.MESH_ATTEMPTS)


def test_volume_check_catches_a_failed_boolean():
    check_volume("ok", 1.0005e6, 1e6)
    with pytest.raises(AttemptFailed, match="wall"):
        check_volume("wall", 8.86e6, 1.48e6)



_GENERATE = """
from taichi_thorax.geometry.generate import generate_model, geometry_sha256
print(geometry_sha256(generate_model("coarse")))
"""


def _has_avx512() -> bool:
    from numpy._core._multiarray_umath import __cpu_features__ as feats
    return all(feats.get(f) for f in ("AVX512F", "AVX512CD", "AVX512BW", "AVX512DQ", "AVX512VL"))


@pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64") or not _has_avx512(),
                    reason="needs an x86-64 CPU with AVX-512 (OpenBLAS's SkylakeX kernels)")
def test_generation_does_not_depend_on_the_blas_kernels():
    """numpy's OpenBLAS chooses its kernels by CPU when it loads, and its AVX-512 (SkylakeX)
    kernels round dot products otherwise than its AVX2 (Haswell) ones: computed with np.dot, the
    intercostals' attachment points came out in other bits on an AVX-512 CPU, and a fresh clone's
    coarse model no longer equalled the shipped one (made with the AVX2 kernels). A subprocess on
    the SkylakeX kernels must give the shipped model's checksum (it did not before the geometry's
    3-vector products became plain sums)."""
    from taichi_thorax.io.meshes import load_mesh, mesh_dir

    env = {**os.environ, "OPENBLAS_CORETYPE": "SkylakeX"}
    r = subprocess.run([sys.executable, "-c", _GENERATE], env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-800:]
    assert r.stdout.strip().splitlines()[-1] == load_mesh(mesh_dir() / "coarse.vtu").meta["geometry_sha256"]
