"""The settled posture (STUDY.md §4 stage 1, issue of the pelvis end): how far the back sinks into
the mattress under the sternum and under the umbilicus, and the tilt that difference gives.

- **Sinkage** [mm]: the posterior displacement (-dX, gravity along -X) from the reference shape
  to the settled state of the back skin node (mesh node set `back_skin`) nearest the midline at
  the height of marker 1 (the sternum) and of marker 4 (the umbilicus), in the reference shape.
- **Tilt** [deg]: atan of (umbilicus sinkage - sternum sinkage) over their cranio-caudal distance;
  positive when the caudal end sinks further (the trunk turns head-up about a left-right axis).
The body starts just touching the foam (the mattress top at the most posterior skin node), so the
sinkage includes the foam's compression and any sag of the back's tissue.
"""
from __future__ import annotations

import math

import numpy as np


def back_node_under(mesh, z_m: float) -> int | None:
    """The `back_skin` node nearest (Y 0, Z z_m) in the reference shape, or None without the set."""
    back = mesh.node_sets.get("back_skin") if mesh.node_sets else None
    if back is None or not len(back):
        return None
    x = mesh.node_x[np.asarray(back, np.int64)]
    return int(np.asarray(back)[np.argmin(x[:, 1] ** 2 + (x[:, 2] - z_m) ** 2)])


def settled_posture(mesh, x0: np.ndarray, x_settled: np.ndarray | None) -> dict | None:
    """{sinkage_mm: {sternum, umbilicus}, tilt_deg, nodes} from reference x0 to x_settled (n, 3)
    [m]; None when the state, the markers or the back skin set are missing."""
    if x_settled is None or not all(f"marker_{m}" in mesh.landmarks for m in (1, 4)):
        return None
    z1 = float(mesh.node_x[mesh.landmarks["marker_1"], 2])
    z4 = float(mesh.node_x[mesh.landmarks["marker_4"], 2])
    n1, n4 = back_node_under(mesh, z1), back_node_under(mesh, z4)
    if n1 is None or n4 is None:
        return None
    sink = {k: float(-(x_settled[n, 0] - x0[n, 0]) * 1e3) for k, n in (("sternum", n1), ("umbilicus", n4))}
    dz = float(x0[n1, 2] - x0[n4, 2])
    tilt = math.degrees(math.atan2((sink["umbilicus"] - sink["sternum"]) * 1e-3, dz)) if dz > 0 else None
    return {"sinkage_mm": sink, "tilt_deg": tilt, "nodes": {"sternum": n1, "umbilicus": n4}}
