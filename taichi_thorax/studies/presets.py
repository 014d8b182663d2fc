"""Named study configs (presets): `runs/<name>.toml` in the repository, read like any `--config`.

STUDY.md §4.1 defines two: `physiological`, the main study (the intercostals, the scalenes and
an active diaphragm), and `paper`, the paper's drive (the intercostals alone). A run made from a
preset records its name in summary.json (`preset`); the name is not part of the config, so the
same run resumes from `--preset NAME` or from `--config runs/NAME.toml`.
"""
from __future__ import annotations

from pathlib import Path

from ..errors import UsageError

PRESETS = ("physiological", "paper")  # the order `thorax validate` runs and shows them in
MAIN_PRESET = PRESETS[0]  # what `thorax breathe` runs without --preset or --config


def presets_dir() -> Path:
    """The repository's runs/ folder, found from the package (the repository root is the folder
    above taichi_thorax/), so a preset resolves the same from any working directory."""
    import taichi_thorax

    return Path(taichi_thorax.__file__).resolve().parents[1] / "runs"


def found_presets(folder: Path | None = None) -> list[str]:
    """The names of the TOML files in `folder` (presets_dir()) that are breathing-study configs
    (runs/ also holds the parameter studies' spec files, which are not)."""
    from ..config import ConfigError, load_toml
    from .breathe import BreatheConfig

    folder = folder or presets_dir()
    names = []
    for p in sorted(folder.glob("*.toml")):
        try:
            load_toml(BreatheConfig, p)
        except ConfigError:
            continue
        names.append(p.stem)
    return names


def preset_path(name: str, folder: Path | None = None) -> Path:
    """runs/<name>.toml; UsageError naming the preset, the path and the presets found when it is
    not there (or the name is not a plain file name)."""
    folder = folder or presets_dir()
    path = folder / f"{name}.toml"
    if not name or Path(name).name != name or name.startswith(".") or not path.is_file():
        found = found_presets(folder)
        raise UsageError(f"preset {name!r}: no file {path}; the presets found in {folder}: "
                         f"{', '.join(found) if found else 'none'}")
    return path


def write_preset_comparison(summaries: dict[str, dict], out: Path) -> Path:
    """OUT/presets_vs_experiment.png: each preset's 16 amplitudes beside the experiment's
    (render.breath_plots.preset_bars); summaries: {preset: its summary.json}."""
    from ..render.breath_plots import preset_bars

    title = "Breathing amplitude by preset: " + ", ".join(
        f"{n} {s['n_within_1sd']}/16 within 1 SD, {s['n_same_sign']}/16 signs" for n, s in summaries.items())
    return preset_bars({n: s["comparison"] for n, s in summaries.items()}, Path(out) / "presets_vs_experiment.png",
                       title)
