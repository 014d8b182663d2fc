"""Checks of a study's mesh and config that need only the mesh's JSON sidecar.

They run before Taichi starts, a run folder is written or the mesh is loaded, so a wrong mesh
name, a mesh without the study's parts or landmarks, or a misspelled muscle set fails at once
with a message naming the file, not after the setup (or, for `thorax convergence`, after the
first meshes have run).
"""
from __future__ import annotations

from pathlib import Path

from ..config import ConfigError
from ..io.meshes import read_sidecar, resolve_mesh
from ..model.muscles import MuscleConfig, unknown_set_keys
from .assemble import StudyError
from .markers import check_markers


def check_study_mesh(mesh: str, muscles: MuscleConfig, config_source: str = "<config>", *,
                     parts: tuple[str, ...] = (), markers: bool = False) -> Path:
    """The resolved mesh file, after checking it has `parts`, the markers' landmarks (`markers`)
    and a spring set for every muscle set named in `muscles`.

    Raises MeshNotFoundError or MeshError (the mesh file), StudyError (the missing parts or
    landmarks) or ConfigError naming `config_source` and the muscle-set key.
    """
    path = resolve_mesh(mesh)
    side = read_sidecar(path)
    names = list(side.get("part_names", []))
    missing = [p for p in parts if p not in names]
    if missing:
        raise StudyError(f"{path}: the mesh has no part(s) {missing}; it has {names}. A user mesh "
                         "needs a part map (thorax import).")
    if markers:
        check_markers(side.get("landmarks", {}), str(path))
    unknown, valid = unknown_set_keys(muscles, side.get("spring_set_names", ()))
    if unknown:
        raise ConfigError("\n".join(f"{config_source}: key 'muscles.{k}': no muscle set of that name; valid "
                                    f"names: {', '.join(valid)}" for k in unknown))
    return path
