"""The diaphragm's report (STUDY.md §4.3): the dome's excursion and the abdominal pressure.

- **Dome excursion** [mm]: the caudal displacement (-dZ) of the dome's top between two states,
  the mean over the viscera's surface nodes within 8 mm of its highest node in the reference
  mesh (model.diaphragm_muscle.dome_top_nodes: with the muscle these are the central tendon's
  nodes). M-mode ultrasound follows the dome's top the same way (quiet supine breathing
  18 +- 3 mm, Boussuges et al., Chest 2009). With a passive dome (the paper's drive) it is
  usually negative: the dome rises with the cage.
- **Abdominal pressure** [Pa]: the change of the volume-weighted mean pressure p = -tr(sigma)/3
  of the viscera's tets, sigma = P F^T / J from the part's material law (its numpy twin, the
  elastic part; the viscera have no Prony terms by default), F from the two positions. It stands
  for the gastric pressure of the physiology (quiet breathing raises it by a few cmH2O,
  0.1-0.5 kPa; e.g. De Troyer & Boriek, Compr Physiol 2011).
"""
from __future__ import annotations

import numpy as np

from ..model.diaphragm_muscle import dome_top_nodes


def dome_excursion_mm(x_from: np.ndarray, x_to: np.ndarray, top: np.ndarray) -> float | None:
    """Mean caudal displacement [mm] of the nodes `top` from positions x_from to x_to (n, 3) [m]."""
    if len(top) == 0:
        return None
    return float(-(x_to[top, 2] - x_from[top, 2]).mean() * 1e3)


def mean_pressure_pa(x: np.ndarray, x0: np.ndarray, tets: np.ndarray, material) -> float:
    """Volume-weighted mean of p = -tr(sigma)/3 [Pa] over `tets` (k, 4) at positions x (n, 3) [m]
    from reference x0, with `material` a registered kind (its numpy `pk1`)."""
    def edges(p):
        q = p[tets]
        return np.stack([q[:, 1] - q[:, 0], q[:, 2] - q[:, 0], q[:, 3] - q[:, 0]], axis=2)

    F = edges(np.asarray(x, np.float64)) @ np.linalg.inv(edges(np.asarray(x0, np.float64)))
    J = np.linalg.det(F)
    sigma = material.pk1(F) @ np.transpose(F, (0, 2, 1)) / J[:, None, None]
    p = -np.trace(sigma, axis1=1, axis2=2) / 3.0
    v = np.abs(np.linalg.det(edges(np.asarray(x, np.float64)))) / 6.0
    return float((p * v).sum() / v.sum())


def diaphragm_report(mesh, materials, x0: np.ndarray, x_settled: np.ndarray | None,
                     x_end_insp: np.ndarray | None, part: str = "viscera") -> dict:
    """{dome_excursion_mm, abdominal_pressure_Pa, dome_top_nodes} from settled to
    end-inspiration (None where a state or the part is missing). `materials`: the study's
    MaterialsConfig (its `part` entry gives the law)."""
    top = dome_top_nodes(mesh, part)
    out = {"dome_excursion_mm": None, "abdominal_pressure_Pa": None, "dome_top_nodes": int(len(top))}
    if x_settled is None or x_end_insp is None or not len(top):
        return out
    out["dome_excursion_mm"] = dome_excursion_mm(x_settled, x_end_insp, top)
    mat = getattr(materials, part, None)
    if mat is not None:
        tets = mesh.tet_nodes[mesh.tets_of(part)]
        out["abdominal_pressure_Pa"] = (mean_pressure_pa(x_end_insp, x0, tets, mat)
                                        - mean_pressure_pa(x_settled, x0, tets, mat))
    return out
