"""The study kinds that parameter studies can run: one `StudyKind` plus `register` each.

A kind names its config class (the table `--set` edits), how to run one case into a run folder,
the check that runs before Taichi starts, whether a stopped case resumes, and the key figures of
its summary that a sweep tabulates by default (dotted paths into summary.json).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from ..config import Config

REGISTRY: dict[str, StudyKind] = {}


@dataclass(frozen=True)
class StudyKind:
    """name: as spec files write it; config: its config class; run(cfg, out, resume, overwrite)
    -> summary dict; check(cfg, source): raises a ThoraxError before Taichi starts (None: none);
    resumable: a stopped case continues from its checkpoint (else it starts again);
    key_figures: the summary paths a sweep's table shows."""

    name: str
    config: type[Config]
    run: Callable[[Config, Path, bool, bool], dict]
    check: Callable[[Config, str], None] | None = None
    resumable: bool = True
    key_figures: tuple[str, ...] = ()
    description: str = ""


def register(kind: StudyKind) -> StudyKind:
    if kind.name in REGISTRY:
        raise ValueError(f"study kind {kind.name!r} is already registered")
    REGISTRY[kind.name] = kind
    return kind


def study_kind(name: str) -> StudyKind:
    from ..config import ConfigError

    if name not in REGISTRY:
        raise ConfigError(f"unknown study {name!r}; the studies are {sorted(REGISTRY)}")
    return REGISTRY[name]


def summary_value(summary: dict, path: str) -> Any:
    """The value at a dotted path of a summary (`markers.3.normal_mm`); KeyError names the path."""
    node: Any = summary
    for part in path.split("."):
        if isinstance(node, dict) and part in node:
            node = node[part]
        elif isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        else:
            raise KeyError(path)
    return node


def numeric_figure(summary: dict, path: str) -> float:
    """A summary path as a float (NaN where the summary lacks it or holds no number)."""
    try:
        v = summary_value(summary, path)
    except KeyError:
        return math.nan
    if isinstance(v, bool):
        return float(v)
    return float(v) if isinstance(v, (int, float)) else math.nan


# ----------------------------------------------------------------------------- the kinds
def _run_breathe(cfg, out: Path, resume: bool, overwrite: bool) -> dict:
    from .breathe import run_breathe

    return run_breathe(cfg, out, resume=resume, overwrite=overwrite)


def _check_breathe(cfg, source: str) -> None:
    from .preflight import check_study_mesh

    check_study_mesh(cfg.mesh, cfg.muscles, source, parts=("soft_tissue", "mattress"), markers=True)


def _run_ribs(cfg, out: Path, resume: bool, overwrite: bool) -> dict:
    from .ribs import run_ribs

    return run_ribs(cfg, out, overwrite=overwrite or resume)


def _run_compress(cfg, out: Path, resume: bool, overwrite: bool) -> dict:
    from .compress import run_compress

    return run_compress(cfg, out, resume=resume, overwrite=overwrite)


def _register_builtin() -> None:
    from .breathe import BreatheConfig
    from .compress import CompressConfig
    from .ribs import RibsConfig

    markers = tuple(f"markers.{m}.{c}" for m in "12345678" for c in ("normal_mm", "tangential_mm"))
    register(StudyKind("breathe", BreatheConfig, _run_breathe, _check_breathe, True,
                       markers + ("lung_volume_rise_ml", "volumes_ml.rib_cage_share",
                                  "diaphragm.dome_excursion_mm", "diaphragm.abdominal_pressure_Pa",
                                  "n_within_1sd", "n_same_sign", "settling.residual_force_ratio",
                                  "timing.wall_s"),
                       "settling plus one breath; the 16 markers against the experiment"))
    register(StudyKind("ribs", RibsConfig, _run_ribs, None, False,
                       ("sternum_x_mm.mid", "ribs.3.pump_deg", "ribs.3.bucket_deg", "ribs.7.pump_deg",
                        "ribs.7.bucket_deg", "timing.wall_s"),
                       "a musculoskeletal-only rib experiment"))
    register(StudyKind("compress", CompressConfig, _run_compress, None, True,
                       ("top_displacement_mm", "strain", "lateral_stretch", "analytic.relative_error",
                        "timing.wall_s"),
                       "a material block under a plate's weight (the closed-form check)"))


_register_builtin()
