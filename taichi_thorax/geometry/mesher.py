"""gmsh (OpenCASCADE) meshing of the trunk: one conforming tet mesh with embedded bone curves.

Representation (why)
--------------------
Thin bone solids force tiny tets (24 rib solids of 8 x 12 mm fragmented into the trunk mesh only
at element sizes <= 5 mm). Bones are rigid by default, so every bone is a *curve network embedded
in the soft-tissue volume* (OCC boolean fragments embed lower-dimensional entities automatically):

- ribs: their Holcombe centreline; vertebrae: a short segment on the body axis (60% of the body
  height) plus a segment to the spinous tip; sternum: its midline (manubrium, body, xiphoid) plus
  one transverse segment per costal notch.
- The mesh nodes on those curves follow the bone as a rigid body (`RigidBodySpec.body_nodes`).
  Element size at the bones is `h_bone`, independent of the bone's real thickness.
- Costal cartilage is elastic: the *narrow region of tets around its centreline* (every tet
  with its centroid within CARTILAGE_RADIUS_MM = 7 mm of it, i.e. a ~14 mm tube like the real
  cartilage at every resolution, plus every tet touching the rib-tip or costal-notch node). The
  centreline itself is not embedded (the lower cartilages 8-10 run a few mm from the rib and
  cartilage above, and embedded curves that close give sliver tets); it drives the size field
  (h_cart near it). Its rib end shares the rib tip node (a rib body node), its sternal end the
  costal-notch node (a sternum body node); 8-10 merge into the tube of the cartilage above. So
  rib -> cartilage -> sternum is one chain of shared nodes.
- Element size at the cartilage is `h_cart` (>= 5 mm), which sets the explicit step of the
  cartilage (c_p = sqrt((lambda + 2 mu) / rho) ~ 310 m/s for E 49 MPa, nu 0.4, rho 1100); the
  smallest cartilage altitude is recorded in meta (`cartilage_min_altitude_mm`).

Soft-tissue volumes (lofted OCC solids): the trunk envelope (skin and flesh: 'soft_tissue'), two
lungs ('lung'), the abdominal viscera ('viscera') and the abdominal-wall muscle band
('abdominal_wall'), fragmented into one conforming mesh. The wall band runs from the pelvis up to
just above the costal margin (its top follows the front view of cartilages 7-10 and rib 10); the
soft-tissue tets within TENDON_MM of the margin cartilage and below it are added to the wall (the
'tendon'), so wall tets share nodes with the cartilage tets of ribs 7-10 all along the margin.

gmsh runs single-threaded (General.NumThreads=1) with fixed algorithms, so a resolution always
gives the same arrays.

Modules: `trunk_shape` fits the skin and organ sections to the skeleton (numpy); `trunk_cad` builds
the OCC solids and bone curves from them and checks every boolean by its volumes; `mesh_sizes`
sets gmsh's size fields and meshing options; this module runs the tries of MESH_ATTEMPTS and reads
the mesh back.
"""
from __future__ import annotations

import os
import re
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .anatomy import Anatomy
from .mesh_sizes import CARTILAGE_RADIUS_MM, RESOLUTIONS, set_mesh_options, set_size_fields
from .trunk_cad import GROUPS, AttemptFailed, ShiftedOcc, build_bone_curves, build_volumes, fragment_volumes
from .trunk_shape import body_shape, margin_polyline, obstacle_points, organ_sections

# CARTILAGE_RADIUS_MM, RESOLUTIONS, margin_polyline and obstacle_points are re-exported:
# generate.py takes them from here with mesh_trunk and TENDON_MM
__all__ = ["CARTILAGE_RADIUS_MM", "MESH_ATTEMPTS", "RESOLUTIONS", "TENDON_MM", "AttemptFailed", "RawMesh",
           "margin_polyline", "mesh_trunk", "obstacle_points"]

TENDON_MM = 16.0  # [mm] reach of the wall's tendon region from the margin cartilage (generate.py tags it)


@dataclass
class RawMesh:
    """The raw gmsh mesh of the trunk, in mm, before the parts are tagged (generate.py)."""

    node_x: np.ndarray  # (n, 3) f64 [mm]
    tet_nodes: np.ndarray  # (m, 4) i64
    tet_group: np.ndarray  # (m,) i32: 0 soft, 1 lung, 2 viscera, 3 wall (trunk_cad.GROUPS)
    curve_nodes: dict[str, np.ndarray]  # curve group name -> i64 node indices
    point_nodes: dict[str, int]  # embedded named point -> node index
    stats: dict  # timings [s] of the CAD, the fragment and the meshing
    mesh_options: dict = field(default_factory=dict)  # the MESH_ATTEMPTS entry that meshed
    organs: dict = field(default_factory=dict)  # trunk_shape.organ_sections [mm], as the CAD used them


# OpenCASCADE's booleans and gmsh's surface meshing of these lofts are sensitive to the last bits
# of their input: rounding the anatomy to one grid or another (2^-6 ... 2^-30 mm) makes the wall
# band's intersection with its prism come out right (1.48 L) or wrong (8.9-16 L, the band filled
# in), and the tet mesher accept or reject the surface mesh ("overlapping facets", two surface
# triangles folded onto each other where fragments meet at a grazing angle). So each try is
# checked (the volumes of every boolean, then the mesher), and a failed one is repeated with the
# whole CAD shifted by a fraction of a micrometre, which gives OCC and gmsh other bits for the
# same geometry; the mesh is shifted back. The input is bit-identical on every CPU
# (anatomy.quantize), so every machine takes the same path to the same mesh; the try used goes
# into the mesh meta ('mesh_options').
# The ladder starts at k = 1: the unshifted CAD (k = 0) fails the viscera fragment's volume check,
# while k = 1 meshes coarse, default and both musculoskeletal-only coarse meshes at the first try.
MESH_ATTEMPTS = tuple({"cad_shift_mm": (0.7e-3 * k, 0.3e-3 * k, 0.5e-3 * k)} for k in range(1, 11))


def _generate(gmsh, vkind: dict[int, int]) -> None:
    """Mesh in 3D; AttemptFailed (gmsh's message and the parts of the surfaces it names) when the
    tet mesher rejects the surface mesh."""
    try:
        gmsh.model.mesh.generate(3)
    except Exception as e:  # gmsh raises a bare Exception carrying its last error
        where = []
        for t in sorted({int(t) for t in re.findall(r"surface (\d+)", str(e))}):
            up, _ = gmsh.model.getAdjacencies(2, t)
            parts = sorted({GROUPS[vkind[int(v)]] for v in up if int(v) in vkind})
            where.append(f"surface {t} ({' / '.join(parts)})")
        raise AttemptFailed(f"{e} [{', '.join(where) or 'no surface named'}]") from None


def mesh_trunk(anat: Anatomy, resolution: str) -> RawMesh:
    """Build the OCC model, mesh it, return the raw arrays (mm). Each MESH_ATTEMPTS entry is tried
    in turn on a freshly built model (gmsh does not mesh again after a failed 3D pass); MeshError
    when none works."""
    import gmsh

    from .mesh import MeshError

    failures = []
    for i, opts in enumerate(MESH_ATTEMPTS):
        t0 = time.perf_counter()
        try:
            raw = _mesh_trunk_once(gmsh, anat, resolution, i)
            raw.mesh_options["failed_attempts"] = failures
            return raw
        except AttemptFailed as e:
            failures.append(f"attempt {i} {opts} ({time.perf_counter() - t0:.0f} s): {e}")
            if gmsh.isInitialized():  # a failed 3D pass leaves gmsh unable to mesh again until restarted
                gmsh.finalize()
    raise MeshError(
        f"gmsh {gmsh.__version__} could not mesh the {resolution} trunk with any of its "
        f"{len(MESH_ATTEMPTS)} settings:\n  " + "\n  ".join(failures) +
        "\nTry another resolution, or THORAX_GMSH_VERBOSE=1 for gmsh's log, and report it with "
        "`thorax --version`.")


def _mesh_trunk_once(gmsh, anat: Anatomy, resolution: str, attempt: int) -> RawMesh:
    """One try of mesh_trunk with the gmsh options MESH_ATTEMPTS[attempt]."""
    par = RESOLUTIONS[resolution]
    shape = body_shape(anat)
    organs = organ_sections(anat, shape)
    shift = np.array(MESH_ATTEMPTS[attempt]["cad_shift_mm"])
    t0 = time.perf_counter()
    if not gmsh.isInitialized():
        gmsh.initialize(readConfigFiles=False, interruptible=False)
    verbose = int(os.environ.get("THORAX_GMSH_VERBOSE", "0"))
    gmsh.option.setNumber("General.Terminal", 1 if verbose else 0)
    gmsh.option.setNumber("General.NumThreads", 1)
    gmsh.option.setNumber("General.Verbosity", verbose or 1)
    gmsh.clear()
    gmsh.model.add("trunk")
    occ = ShiftedOcc(gmsh.model.occ, shift)
    try:
        vols, vol_kind = build_volumes(occ, anat, shape, organs)
        t_vol = time.perf_counter()
        curves, ptag = build_bone_curves(occ, anat)
        occ.synchronize()
        t_cur = time.perf_counter()
        # fragment the volumes among themselves, then embed the bone curves in the soft-tissue
        # volume (much faster than fragmenting ~250 curves with lofted surfaces)
        vkind = fragment_volumes(occ, vols, vol_kind)
        soft = [t for t, k in vkind.items() if k == 0]
        curve_out: dict[str, list[int]] = {}
        for name, c in curves:
            curve_out.setdefault(name, []).append(c)
        t_fv = time.perf_counter()
        if len(soft) != 1:
            raise RuntimeError(f"the soft tissue is not one volume: {soft}")
        # cartilage centrelines are NOT embedded: the lower cartilages (8-10) run close to the
        # rib and cartilage above (the costal margin is nearly a line), and embedded curves a few
        # mm apart give sliver tets. They only drive the size field; the cartilage tube is
        # tagged on the mesh by distance (generate.py).
        gmsh.model.mesh.embed(1, [c for n, c in curves if not n.startswith("cartilage")], 3, soft[0])
        set_size_fields(gmsh, par, curve_out, vkind, organs, shift)
        set_mesh_options(gmsh, par)
        t1 = time.perf_counter()
        _generate(gmsh, vkind)
        t2 = time.perf_counter()
        xyz, tets, grp, cnodes = _read_mesh(gmsh, vkind, curve_out, shift)
        stats = {"mesh_s": t2 - t1, "cad_s": t1 - t0, "volumes_s": t_vol - t0,
                 "curves_s": t_cur - t_vol, "fragment_s": t_fv - t_cur}
        mesh_options = {"attempt": attempt, **MESH_ATTEMPTS[attempt], "gmsh": gmsh.__version__}
    finally:
        gmsh.clear()
    return RawMesh(xyz, tets.astype(np.int64), grp, cnodes, _named_nodes(anat, ptag, xyz), stats, mesh_options,
                   organs)


def _read_mesh(gmsh, vkind: dict[int, int], curve_out: dict[str, list[int]], shift: np.ndarray):
    """The meshed model's arrays: node_x (n, 3) f64 [mm] shifted back by the try's `shift`, tet_nodes
    (m, 4) i64, tet_group (m,) i32 (the kind of the tet's volume) and, per curve group, the i64
    indices of its nodes. Only the nodes of tets are kept, renumbered in gmsh's tag order."""
    tags, xyz, _ = gmsh.model.mesh.getNodes()
    xyz = xyz.reshape(-1, 3) - shift
    order = np.argsort(tags)
    tags, xyz = tags[order], xyz[order]
    idx = np.full(int(tags.max()) + 1, -1, np.int64)
    idx[tags] = np.arange(len(tags))
    tets, grp = [], []
    for t, k in sorted(vkind.items()):
        et, _, en = gmsh.model.mesh.getElements(3, t)
        for e, nodes in zip(et, en):
            if e == 4:  # gmsh element type 4: the 4-node tetrahedron
                tt = idx[nodes.reshape(-1, 4)]
                tets.append(tt)
                grp.append(np.full(len(tt), k, np.int32))
    tets = np.concatenate(tets)
    grp = np.concatenate(grp)
    # drop nodes in no tet (free model points and the non-embedded cartilage curves)
    used = np.zeros(len(xyz), bool)
    used[tets.ravel()] = True
    new_id = np.full(len(xyz), -1, np.int64)
    new_id[used] = np.arange(used.sum())
    idx = np.where(idx >= 0, new_id[np.maximum(idx, 0)], -1)
    xyz = xyz[used]
    tets = new_id[tets]
    cnodes = {}
    for name, ts in curve_out.items():
        ids = []
        for t in ts:
            nt, _, _ = gmsh.model.mesh.getNodes(1, t, includeBoundary=True)
            ids.append(idx[nt])
        ids = np.unique(np.concatenate(ids)) if ids else np.zeros(0, np.int64)
        cnodes[name] = ids[ids >= 0]
    return xyz, tets, grp, cnodes


def _named_nodes(anat: Anatomy, ptag: dict[str, int], node_x: np.ndarray) -> dict[str, int]:
    """The node nearest to each named point of the CAD (build_bone_curves), placed at its exact
    position in the anatomy; node_x (n, 3) [mm]."""
    tree = cKDTree(node_x)
    named = {}
    for nm in ptag:
        base, what = nm.rsplit("/", 1)
        if what == "head":
            p = anat.ribs[base].head
        elif what == "tip":
            p = anat.ribs[base].tip
        elif what == "notch":
            p = anat.notches[base]
        elif what == "end":
            p = anat.cartilages[base].points[-1]
        elif what == "jug":
            p = anat.sternum[0]
        else:
            continue
        _, i = tree.query(p)
        named[nm] = int(i)
    return named
