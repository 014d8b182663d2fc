"""The spec file of a parameter study (`thorax sweep|sensitivity|calibrate SPEC.toml`).

One TOML for the three commands: which study, its base config and fixed overrides, the outputs
to tabulate, and the section of the command run. Every key a spec names (a fixed override, a
case's value, a parameter at both bounds) is applied to the study's config and validated before
the first case starts, so a misspelt key fails at once and names the spec file.

    study = "breathe"                      # a registered study kind (studies/kinds.py)
    config = "breathe.toml"                # optional base config, relative to the spec file
    threads_per_case = 1                   # Taichi CPU threads of one case
    outputs = ["lung_volume_rise_ml"]      # summary.json paths for the table (default: the kind's)
    [set]                                  # dotted keys applied to every case
    mesh = "coarse"
    [[parameters]]                         # sensitivity and calibrate: the ranges
    key = "materials.soft_tissue.E_pa"
    low = 5e3
    high = 2e4
    log = false
    [[targets]]                            # calibrate: value +- sd, weighted
    key = "lung_volume_rise_ml"
    value = 450.0
    sd = 100.0
    [sweep]                                # a grid (every combination) and/or a list of cases
    grid = { "protocol.activation_scale" = [0.04, 0.06] }
    cases = [{ "materials.soft_tissue.E_pa" = 9e3 }]
    plot_x = "protocol.activation_scale"
    [sensitivity]                          # Morris: trajectories, levels, seed
    [calibrate]                            # Optuna TPE: trials, startup trials, seed
"""
from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

from pydantic import Field, model_validator

from ..config import Config, ConfigError, load_toml, parse_config, read_toml, with_values
from ..studies.kinds import study_kind

DottedKey = Field(pattern=r"^[A-Za-z0-9_]+(\.[A-Za-z0-9_]+)*$", description="a dotted config key")


class Parameter(Config):
    """A parameter's range: `key` from `low` to `high` (uniform, or uniform in log with `log`)."""

    key: str = DottedKey
    low: float
    high: float
    log: bool = Field(default=False, description="sample uniformly in log(value)")

    @model_validator(mode="after")
    def _range(self):
        if not self.low < self.high:
            raise ValueError(f"parameter {self.key}: low ({self.low}) must be below high ({self.high})")
        if self.log and self.low <= 0:
            raise ValueError(f"parameter {self.key}: log = true needs low > 0 (got {self.low})")
        return self


class Target(Config):
    """A calibration target: the summary path `key` should read `value` +- `sd`; the objective
    adds weight * ((y - value) / sd)^2."""

    key: str = DottedKey
    value: float
    sd: float = Field(default=1.0, gt=0.0, description="the tolerance, in the key's unit")
    weight: float = Field(default=1.0, ge=0.0, le=1e6)


class SweepSection(Config):
    grid: dict[str, list[Any]] = Field(default_factory=dict, description="key -> values; every combination")
    cases: list[dict[str, Any]] = Field(default_factory=list, description="cases given one by one")
    plot_x: str | None = Field(default=None, description="the key on the plot's x axis (default: the first)")
    plot_y: list[str] = Field(default_factory=list, description="outputs to plot (default: the first four)")

    def combinations(self) -> list[dict[str, Any]]:
        keys = list(self.grid)
        grid = [dict(zip(keys, vals)) for vals in itertools.product(*(self.grid[k] for k in keys))] if keys else []
        return grid + [dict(c) for c in self.cases]


class SensitivitySection(Config):
    trajectories: int = Field(default=4, ge=2, le=1000, description="Morris trajectories r (runs: r (k + 1))")
    levels: int = Field(default=4, ge=2, le=32, description="Morris grid levels p (even)")
    seed: int = Field(default=1, ge=0, le=2**31)
    plot_outputs: list[str] = Field(default_factory=list, description="outputs of the mu*-sigma plot "
                                                                      "(default: up to six)")

    @model_validator(mode="after")
    def _even(self):
        if self.levels % 2:
            raise ValueError(f"sensitivity.levels must be even (got {self.levels})")
        return self


class CalibrateSection(Config):
    trials: int = Field(default=40, ge=1, le=100000, description="trials in all (a resumed study counts "
                                                                  "those done)")
    startup_trials: int = Field(default=10, ge=1, le=10000, description="random trials before TPE")
    seed: int = Field(default=1, ge=0, le=2**31)
    study_name: str = Field(default="thorax", min_length=1, max_length=200)


class StudySpec(Config):
    study: str = Field(default="breathe", description="the study kind each case runs")
    config: str | None = Field(default=None, description="base config TOML, relative to the spec file")
    threads_per_case: int = Field(default=1, ge=1, le=256, description="Taichi CPU threads per case")
    set: dict[str, Any] = Field(default_factory=dict, description="dotted key -> value, every case")
    outputs: list[str] = Field(default_factory=list, description="summary paths tabulated")
    parameters: list[Parameter] = Field(default_factory=list)
    targets: list[Target] = Field(default_factory=list)
    sweep: SweepSection | None = None
    sensitivity: SensitivitySection | None = None
    calibrate: CalibrateSection | None = None


class Study:
    """A loaded spec: the kind, the base config (file + [set]) and the spec's own folder."""

    def __init__(self, spec: StudySpec, source: str, base_dir: Path):
        self.spec, self.source = spec, source
        self.kind = study_kind(spec.study)
        cfg = self.kind.config()
        if spec.config:
            path = (base_dir / spec.config) if not Path(spec.config).is_absolute() else Path(spec.config)
            cfg = load_toml(self.kind.config, path)
        self.base = with_values(cfg, spec.set, f"{source} [set]")
        self.outputs = list(spec.outputs) or list(self.kind.key_figures)

    def config_for(self, values: dict[str, Any], label: str = "case"):
        """The base config with a case's values (ConfigError names the spec and the key)."""
        return with_values(self.base, values, f"{self.source} {label}")

    def resolved(self) -> dict:
        """What the study folder stores and a resume compares: the spec and its base config."""
        return {"spec": self.spec.to_dict(), "base_config": self.base.to_dict()}


def load_study(path: str | Path, command: str) -> Study:
    """Read and check a spec for `command` (sweep | sensitivity | calibrate)."""
    path = Path(path)
    spec = parse_config(StudySpec, read_toml(path, what="study spec"), str(path))
    study = Study(spec, str(path), path.parent)
    if command == "sweep":
        cases = (spec.sweep or SweepSection()).combinations()
        if not cases:
            raise ConfigError(f"{path}: [sweep] needs a grid or cases")
        for i, case in enumerate(cases):
            study.config_for(case, f"[sweep] case {i + 1}")
    elif command in ("sensitivity", "calibrate"):
        if not spec.parameters:
            raise ConfigError(f"{path}: {command} needs [[parameters]] with key, low and high")
        keys = [p.key for p in spec.parameters]
        if len(set(keys)) != len(keys):
            raise ConfigError(f"{path}: a parameter is declared twice in {keys}")
        for p in spec.parameters:
            for bound in (p.low, p.high):
                study.config_for({p.key: bound}, f"[[parameters]] {p.key}")
        if command == "calibrate" and not spec.targets:
            raise ConfigError(f"{path}: calibrate needs [[targets]] with key, value and sd")
    else:
        raise ValueError(command)
    if study.kind.check is not None:  # the mesh, its parts and landmarks, before any worker starts
        study.kind.check(study.base, str(path))
    return study
