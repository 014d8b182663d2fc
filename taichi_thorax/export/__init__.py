"""Export the breathing study's model as an input deck for another solver (`thorax export`).

    export_deck(mesh, fmt, out, cfg, ...)   the mesh (a shipped name or a path) and a BreatheConfig
                                            -> a FEBio 4 file or an LS-DYNA keyword deck at `out`

Which module does what:
- `content`   what a deck carries, from the study's mesh preparation and model builders (numpy, SI)
- `febio`     the FEBio 4 file (febio_spec 4.0)
- `lsdyna`    the LS-DYNA keyword deck (OpenRadioss reads it too)
- `text`      fixed-width numbers, the header comment
docs/export.md gives the mapping of every material and element, and what each format cannot carry.
"""
from __future__ import annotations

from pathlib import Path

from .content import DeckContent, DeckSource, ExportError, deck_content

FORMATS = ("febio", "lsdyna")

__all__ = ["FORMATS", "DeckContent", "DeckSource", "ExportError", "deck_content", "export_deck", "render_deck"]


def render_deck(content: DeckContent, fmt: str) -> tuple[str, dict]:
    """(text, counts) of `content` in format `fmt` ('febio' | 'lsdyna')."""
    if fmt == "febio":
        from .febio import febio_deck, not_carried

        text, counts = febio_deck(content)
    elif fmt == "lsdyna":
        from .lsdyna import lsdyna_deck, not_carried

        text, counts = lsdyna_deck(content)
    else:
        raise ExportError(f"--format {fmt!r}: unknown deck format; the formats are {list(FORMATS)}")
    return text, {**counts, "not_carried": not_carried(content)}


def export_deck(mesh: str | Path, fmt: str, out: str | Path, cfg, config_source: str = "<defaults>",
                overrides: tuple[str, ...] = ()) -> dict:
    """Write the deck of `mesh` (a mesh name such as 'coarse' or a path) with the breathing study's
    config `cfg` in format `fmt` to `out`, atomically; returns a summary: the format, the file,
    its size [bytes] and the counts (nodes, tets, parts, discrete springs, rigid bodies, joints,
    curves) and what the format does not carry."""
    from ..io.atomic import atomic_write_text
    from ..io.meshes import load_mesh, read_sidecar, resolve_mesh

    if fmt not in FORMATS:
        raise ExportError(f"--format {fmt!r}: unknown deck format; the formats are {list(FORMATS)}")
    out = Path(out)
    _check_out(out, fmt)
    path = resolve_mesh(mesh)
    try:
        sha = read_sidecar(path).get("vtu_sha256")
    except ValueError:
        sha = None
    source = DeckSource(Path(path), sha, config_source, tuple(overrides), cfg.to_dict())
    content = deck_content(load_mesh(path), cfg, source)
    text, counts = render_deck(content, fmt)
    try:
        atomic_write_text(out, text)
    except OSError as err:
        raise ExportError(f"cannot write the deck to {out}: {err.strerror or err}") from None
    return {"format": fmt, "file": str(out), "bytes": len(text.encode("utf-8")), "mesh": str(path),
            "mesh_sha256": sha, **counts}


def _check_out(out: Path, fmt: str) -> None:
    """ExportError before any work when `out` cannot become the deck's file."""
    import os

    if out.is_dir():
        raise ExportError(f"--out {out} is a folder; give the deck's file name, e.g. "
                          f"{out / ('thorax.' + {'febio': 'feb', 'lsdyna': 'k'}[fmt])}")
    folder = next((p for p in out.absolute().parents if p.exists()), None)
    if folder is not None and not folder.is_dir():
        raise ExportError(f"cannot write the deck to {out}: {folder} is a file, not a folder")
    if folder is not None and not os.access(folder, os.W_OK | os.X_OK):
        raise ExportError(f"cannot write the deck to {out}: the folder {folder} is not writable")
