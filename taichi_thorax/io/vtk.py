"""VTK time series for ParaView: one `.vtu` per frame plus a `.pvd` collection.

Each frame is written atomically, and the `.pvd` is rewritten (atomically) after every frame, so
a stopped run leaves a valid series of the frames it finished.

Conventions of every frame (open the `.pvd` in ParaView):

- points are the deformed coordinates [m] at the frame's time, so the series moves as it plays;
- point data are the node fields the study gives, each name ending in its SI unit; by
  convention `displacement_m` is the displacement from the reference configuration (the mesh
  as read): the points already hold it, so ParaView's Warp By Vector on it would double the
  motion (apply it to the reference mesh, or not at all);
- cells: the tets, then, when the series has springs, one line cell per spring in the same
  `.vtu` (there is no separate spring file). Cell data `part_id` and the per-tet fields (von
  Mises stress) are -1 (integer fields) or 0 on the lines; the line fields (muscle force) are 0
  on the tets;
- field data: `part_id:<name>`, one Int32 value per part, the `part_id` that part's tets carry
  (one number per part rather than one String array of names: meshio, which reads no String
  arrays, still reads the frames), and `TimeValue`, the frame's time;
- times are in seconds, in the `.pvd`'s `timestep` and in `TimeValue`.
"""
from __future__ import annotations

import re
from pathlib import Path
from xml.sax.saxutils import quoteattr

import meshio
import numpy as np

from ..errors import ThoraxError
from .atomic import atomic_path, atomic_write_text


class VtkSeriesError(ThoraxError, ValueError):
    """An existing series cannot be continued; the message names its .pvd file."""


class VtkSeries:
    """Collects frames of one mesh into `<folder>/<name>.pvd` and `<folder>/<name>_NNNN.vtu`."""

    def __init__(self, folder: str | Path, name: str, tet_nodes: np.ndarray, cell_data: dict | None = None,
                 line_nodes: np.ndarray | None = None, part_names: tuple[str, ...] = ()):
        """tet_nodes (n_tets, 4) int; cell_data {name: (n_tets, ...)} written in every frame;
        line_nodes (n_lines, 2) int or None; part_names: the names of the values of cell data
        `part_id` (part k is `part_names[k]`), written as field data."""
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.name = name
        self.tet_nodes = np.asarray(tet_nodes, np.int64)
        self.static_cell_data = {k: np.asarray(v) for k, v in (cell_data or {}).items()}
        self.line_nodes = None if line_nodes is None else np.asarray(line_nodes, np.int64)
        self.part_names = tuple(part_names)
        self.frames: list[tuple[float, str]] = []
        self._load_existing()

    def _load_existing(self) -> None:
        """On resume, keep the frames the .pvd already lists, up to the first whose file is gone
        (frame k is always `<name>_k.vtu`, so the next frame written takes the first free slot)."""
        pvd = self.folder / f"{self.name}.pvd"
        if not pvd.is_file():
            return
        import xml.etree.ElementTree as ET

        try:
            rows = [(float(ds.get("timestep")), ds.get("file")) for ds in ET.parse(pvd).getroot().iter("DataSet")]
        except (ET.ParseError, TypeError, ValueError) as err:
            raise VtkSeriesError(f"{pvd}: cannot be read ({err}); delete the folder {self.folder} to write "
                             "its frames again, or rerun with --overwrite") from None
        for t, f in rows:
            if not f or not (self.folder / f).is_file():
                break
            self.frames.append((t, f))

    def truncate_after(self, time_s: float, tol_s: float = 1e-9) -> None:
        """Forget frames later than time_s + tol_s (a resumed run rewrites them).

        The .pvd stores times exactly (repr), so the frame written at a checkpoint's time compares
        equal to it; tol_s (a fraction of a step) also covers the 9 significant digits older
        series stored, which could round a frame's time above the checkpoint's.
        """
        self.frames = [(t, f) for t, f in self.frames if t <= time_s + tol_s]
        self._write_pvd()

    def write(self, time_s: float, points: np.ndarray, point_data: dict, cell_data: dict | None = None,
              line_data: dict | None = None) -> Path:
        """Write one frame at time_s [s]; points (n, 3) [m]."""
        k = len(self.frames)
        fname = f"{self.name}_{k:04d}.vtu"
        cd = {**self.static_cell_data, **(cell_data or {})}
        cells = [("tetra", self.tet_nodes)]
        cell_arrays = {key: [np.asarray(v)] for key, v in cd.items()}
        if self.line_nodes is not None and len(self.line_nodes):
            cells.append(("line", self.line_nodes))
            n_lines = len(self.line_nodes)
            for key in cell_arrays:
                a = np.asarray(cd[key])
                # springs have no part: -1 for integer tags (part_id), 0 for tet-only fields
                fill = -1 if np.issubdtype(a.dtype, np.integer) else 0
                cell_arrays[key].append(np.full((n_lines,) + a.shape[1:], fill, a.dtype))
            for key, v in (line_data or {}).items():
                v = np.asarray(v)
                cell_arrays[key] = [np.zeros((len(self.tet_nodes),) + v.shape[1:], v.dtype), v]
        mesh = meshio.Mesh(np.asarray(points, np.float64), cells,
                           point_data={k: np.asarray(v) for k, v in point_data.items()}, cell_data=cell_arrays)
        field = {f"part_id:{p}": np.array([k], np.int32) for k, p in enumerate(self.part_names)}
        field["TimeValue"] = np.array([float(time_s)])
        with atomic_path(self.folder / fname) as tmp:
            mesh.write(tmp, file_format="vtu", binary=True, compression="zlib")
            _add_field_data(tmp, field)
        self.frames.append((float(time_s), fname))
        self._write_pvd()
        return self.folder / fname

    def _write_pvd(self) -> None:
        # repr: the shortest text that reads back as the same float (a resume compares these times)
        rows = "\n".join(f'    <DataSet timestep="{float(t)!r}" group="" part="0" file={quoteattr(f)}/>'
                         for t, f in self.frames)
        text = ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
                f"  <Collection>\n{rows}\n  </Collection>\n</VTKFile>\n")
        atomic_write_text(self.folder / f"{self.name}.pvd", text)


_GRID_TAG = re.compile(rb"<UnstructuredGrid[^>]*>")


def _add_field_data(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Insert `<FieldData>` with `arrays` (1-D Int32 or Float64, ASCII) at the head of the
    UnstructuredGrid of the .vtu at `path` (meshio's VTU writer writes no field data)."""
    rows = []
    for name, a in arrays.items():
        a = np.asarray(a).reshape(-1)
        if np.issubdtype(a.dtype, np.integer):
            kind, text = "Int32", " ".join(str(int(v)) for v in a)
        else:
            kind, text = "Float64", " ".join(repr(float(v)) for v in a)
        rows.append(f'<DataArray type="{kind}" Name={quoteattr(name)} NumberOfTuples="{a.size}" '
                    f'format="ascii">{text}</DataArray>')
    data = path.read_bytes()
    m = _GRID_TAG.search(data)
    if m is None:
        raise VtkSeriesError(f"{path}: no <UnstructuredGrid> element to put the field data in")
    block = ("\n<FieldData>\n" + "\n".join(rows) + "\n</FieldData>").encode()
    path.write_bytes(data[:m.end()] + block + data[m.end():])
