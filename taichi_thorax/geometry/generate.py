"""`generate_model`: the parametric thorax-abdomen-mattress model as a TetMesh (SI units).

Pipeline: anatomy (numpy curves, mm) -> gmsh mesh of the trunk with embedded bone curves
(mesher) -> part tags (cartilage tube and abdominal-wall tendon regions are tagged on the mesh)
-> rigid bodies (bone curve nodes + exact extra nodes for muscle attachments and landmarks) ->
intercostal springs -> joints, landmarks, skin markers -> a structured foam mattress block under
the back -> metres.

Parts: soft_tissue, lung, viscera, abdominal_wall, cartilage, mattress. The mattress is a separate
body (no shared nodes); its top is at the most posterior skin node (the back just touches it)
and the ground plane is its bottom, meta['ground_x_m'].

Nodes that belong to no tet exist: the extra rigid-body nodes (intercostal attachments, bone
landmarks) and, in the musculoskeletal-only model (soft_tissue=False), the bone curve nodes. All
of them belong to exactly one rigid body, which carries the bone's mass and inertia from the
anatomy (rib: 8 x 12 mm elliptic section, 2000 kg/m^3; sternum: 12 mm plate, 2000 kg/m^3;
vertebra: body cylinder + 50% posterior elements at an effective 1200 kg/m^3).

Masses (meta['part_mass_kg']) use soft tissue 1100, lung 300, mattress foam 60 kg/m^3 (the
densities of taichi_thorax.io.info). A 77 kg, 1.75 m man has a trunk (neck base to hip, no arms)
of about 33-38 kg (de Leva 1996: 43.5% of body mass with the pelvis; Dempster: 49.7% with the
shoulders) and a thorax of about 19.5 kg (STUDY.md); see meta['mass_note'].
"""
from __future__ import annotations

import hashlib
import json
import time

import numpy as np
from scipy.spatial import cKDTree

from .anatomy import (Anatomy, build_anatomy, resample, rib_mass_properties, sternum_mass_properties,
                      vertebra_mass_properties, STERNUM_THICK_MM, VERTEBRAE)
from .box import box_mesh
from ..muscle_sets import SET_NAMES, BodyPoint, FibreContext, generated_fibres
from .landmarks import (MARKER_NORMALS, bone_landmark_points, costovertebral_joints,
                        intervertebral_joints, manubriosternal_joint, marker_targets)
from .mesh import MeshError, RigidBodySpec, TetMesh, orient_tets, tet_signed_volumes
from .cavity import pleural_cavity
from .trunk_shape import DIAPHRAGM_LAYER_MM, DOME_HEIGHT_MM, inside_sections
from .mesher import CARTILAGE_RADIUS_MM, RESOLUTIONS, TENDON_MM, margin_polyline, mesh_trunk, obstacle_points

VERSION = "6"  # 2: the pleural cavity joins the lungs; 3: the thin presternal pad; 4: the cartilage
# centrelines in the meta; 5: the anatomy on a 1 um grid and the gmsh attempt ladder (the same
# mesh on every CPU); 6: the diaphragm's dome and its layer (trunk_shape.dome_sections), the
# manubrium as a body hinged to the sternum's body
PART_NAMES = ("soft_tissue", "lung", "viscera", "abdominal_wall", "cartilage", "mattress")
DENSITY = {"soft_tissue": 1100.0, "lung": 300.0, "viscera": 1100.0, "abdominal_wall": 1100.0,
           "cartilage": 1100.0, "mattress": 60.0}
MATTRESS_MM = {"thickness": 120.0, "width": 700.0, "margin_z": 100.0}
CARTILAGE_E_PA, CARTILAGE_NU = 49e6, 0.4


def boundary_faces(tets: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(k, 3) outward-oriented boundary triangles of a tet mesh (faces used by one tet)."""
    f = np.concatenate([tets[:, [1, 2, 3]], tets[:, [0, 3, 2]], tets[:, [0, 1, 3]], tets[:, [0, 2, 1]]])
    opp = np.concatenate([tets[:, 0], tets[:, 1], tets[:, 2], tets[:, 3]])
    key = np.sort(f, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    sel = cnt[inv.ravel()] == 1
    f, opp = f[sel], opp[sel]
    n = np.cross(x[f[:, 1]] - x[f[:, 0]], x[f[:, 2]] - x[f[:, 0]])
    away = np.einsum("ij,ij->i", n, x[opp] - x[f[:, 0]])
    flip = away > 0
    f[flip] = f[flip][:, [0, 2, 1]]
    return f.astype(np.int32)


def _dense(points: np.ndarray, step: float = 1.0) -> np.ndarray:
    L = float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
    return resample(points, max(2, int(np.ceil(L / step)) + 1))


def tet_edge_stats(x: np.ndarray, tets: np.ndarray) -> dict:
    """Minimum edge length and minimum altitude (3V / max face area) [same unit as x]."""
    if not len(tets):
        return {"min_edge": None, "min_altitude": None}
    p = x[tets]
    pairs = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    e = np.stack([np.linalg.norm(p[:, j] - p[:, i], axis=1) for i, j in pairs], 1)
    faces = [(1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2)]
    a = np.stack([0.5 * np.linalg.norm(np.cross(p[:, b] - p[:, a_], p[:, c] - p[:, a_]), axis=1)
                  for a_, b, c in faces], 1)
    v = np.abs(tet_signed_volumes(x, tets))
    return {"min_edge": float(e.min()), "min_altitude": float((3 * v / a.max(1)).min())}


def min_dihedral_deg(x: np.ndarray, tets: np.ndarray) -> float:
    p = x[tets]
    faces = [(1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1)]
    n = []
    for a, b, c in faces:
        v = np.cross(p[:, b] - p[:, a], p[:, c] - p[:, a])
        n.append(v / np.linalg.norm(v, axis=1, keepdims=True))
    worst = 180.0
    for i in range(4):
        for j in range(i + 1, 4):
            cos = -np.einsum("ij,ij->i", n[i], n[j])
            worst = min(worst, float(np.degrees(np.arccos(np.clip(cos, -1, 1))).min()))
    return worst


def generate_model(resolution: str, flare: bool = True, soft_tissue: bool = True,
                   muscle_sets: tuple[str, ...] | None = None) -> TetMesh:
    """The model at `resolution` ('coarse' | 'default' | 'fine'); see the module docstring.

    muscle_sets: the generated muscle sets (taichi_thorax.muscle_sets), in the mesh's set order;
    default SET_NAMES, the sets of the shipped meshes."""
    if resolution not in RESOLUTIONS:
        raise ValueError(f"resolution must be one of {list(RESOLUTIONS)}, got {resolution!r}")
    t0 = time.perf_counter()
    anat = build_anatomy(flare)
    raw = mesh_trunk(anat, resolution)
    x = raw.node_x.copy()
    tets = orient_tets(x, raw.tet_nodes.astype(np.int32)).astype(np.int64)
    grp = raw.tet_group.copy()
    n_mesh = len(x)

    # --- cartilage: the tube of tets around each cartilage centreline -------------------------
    cart_names = sorted(anat.cartilages)
    ends = [raw.point_nodes[f"rib_{anat.cartilages[n].k}_{n.split('_')[2]}/tip"] for n in cart_names]
    ends += [raw.point_nodes[f"{n}/notch"] for n in cart_names if anat.cartilages[n].joins == "sternum"]
    cent = x[tets].mean(axis=1)
    dense_c = np.concatenate([_dense(anat.cartilages[n].points) for n in cart_names])
    dc, _ = cKDTree(dense_c).query(cent)
    touch = np.isin(tets, np.array(ends)).any(axis=1)
    is_cart = (touch | (dc < CARTILAGE_RADIUS_MM)) & ((grp == 0) | (grp == 3))
    cart_tet_nodes = np.unique(tets[is_cart])
    # the cartilage's own nodes: cartilage-tet nodes near each centreline
    h_c = RESOLUTIONS[resolution]["h_cart"]
    cart_nodes = {}
    for n in cart_names:
        d, _ = cKDTree(_dense(anat.cartilages[n].points)).query(x[cart_tet_nodes])
        cart_nodes[n] = cart_tet_nodes[d <= 0.6 * h_c]
    # --- tendon: soft tissue just below the costal margin joins the abdominal wall ------------
    marg = np.concatenate([_dense(margin_polyline(anat, s)) for s in (-1, 1)])
    dm, im = cKDTree(marg).query(cent)
    is_tendon = (grp == 0) & ~is_cart & (dm < TENDON_MM) & (cent[:, 2] < marg[im, 2] + 3.0)
    part = np.zeros(len(tets), np.int32)
    part[grp == 1] = 1
    part[grp == 2] = 2
    part[(grp == 3) | is_tendon] = 3
    part[is_cart] = 4
    # --- pleural cavity: the soft tissue inside the cage joins the lungs (geometry.cavity) ------
    cage = np.concatenate([anat.cage_points()] + [c.points for c in anat.cartilages.values()]
                          + [anat.sternum_polyline(60)])
    # the diaphragm layer over the dome stays soft tissue (trunk_shape.DIAPHRAGM_LAYER_MM)
    dome = raw.organs
    in_layer = (part == 0) & inside_sections(cent, dome["dome_layer"]) if soft_tissue else np.zeros(len(part), bool)
    in_cavity = pleural_cavity(cent, (part == 0) & ~in_layer, part == 1, cage, obstacle_points(anat))
    part[in_cavity] = 1

    # --- rigid bodies -------------------------------------------------------------------------
    body_nodes: dict[str, list[np.ndarray]] = {}
    for name in anat.ribs:
        body_nodes[name] = [raw.curve_nodes[name]]
    for v in VERTEBRAE:
        body_nodes[v] = [raw.curve_nodes[v]]
    # sternum: its curves plus every mesh node inside the sternum plate
    sp = anat.sternum_polyline(120)
    d_s, i_s = cKDTree(sp).query(x)
    lat_ok = np.abs(x[:, 1]) <= np.array([0.5 * anat.sternum_width(z) for z in sp[i_s, 2]]) + 1.0
    dxz = np.hypot(x[:, 0] - sp[i_s, 0], x[:, 2] - sp[i_s, 2])
    in_plate = lat_ok & (dxz <= 0.5 * STERNUM_THICK_MM + 1.0)
    body_nodes["sternum"] = [raw.curve_nodes["sternum"], np.flatnonzero(in_plate)]
    for k, lst in body_nodes.items():
        body_nodes[k] = [np.unique(np.concatenate(lst)).astype(np.int64)]
    owner = np.full(n_mesh, -1, np.int64)
    bnames = list(body_nodes)
    for bi, k in enumerate(bnames):
        ids = body_nodes[k][0]
        clash = ids[owner[ids] >= 0]
        if len(clash):
            raise MeshError(f"nodes {clash[:5].tolist()} belong to both {k} and {bnames[owner[clash[0]]]}")
        owner[ids] = bi

    # --- extra nodes: intercostal attachments and bone landmarks -------------------------------
    extra_x: list[np.ndarray] = []

    def add_node(body: str, p: np.ndarray) -> int:
        i = n_mesh + len(extra_x)
        extra_x.append(np.asarray(p, float))
        body_nodes[body].append(np.array([i]))
        return i

    # the muscle sets' fibres (muscle_sets.generated_fibres: their order numbers the extra nodes)
    set_names = SET_NAMES if muscle_sets is None else tuple(muscle_sets)
    ctx = FibreContext(anat, x, cart_nodes, set(np.flatnonzero(owner >= 0).tolist()))
    springs, s_set, s_space, s_side = [], [], [], []
    for set_id, f in generated_fibres(ctx, set_names):
        a = add_node(f.a.body, f.a.x_mm) if isinstance(f.a, BodyPoint) else f.a
        b = add_node(f.b.body, f.b.x_mm) if isinstance(f.b, BodyPoint) else f.b
        springs.append((a, b))
        s_set.append(set_id)
        s_space.append(f.space)
        s_side.append(f.side)
    landmarks: dict[str, int] = {}
    for name, (body, p) in bone_landmark_points(anat).items():
        landmarks[name] = add_node(body, p)
    for name in anat.ribs:
        k, side = name.split("_")[1], name.split("_")[2]
        landmarks[f"rib_{k}_head_{side}"] = raw.point_nodes[f"{name}/head"]
        landmarks[f"rib_{k}_tip_{side}"] = raw.point_nodes[f"{name}/tip"]
    for n in cart_names:
        k, side = n.split("_")[1], n.split("_")[2]
        c = anat.cartilages[n]
        if c.joins == "sternum":
            landmarks[f"rib_{k}_cartilage_tip_{side}"] = raw.point_nodes[f"{n}/notch"]
        else:  # the free cartilage node nearest the junction with the cartilage above
            cand = np.array([i for i in cart_tet_nodes if owner[i] < 0])
            landmarks[f"rib_{k}_cartilage_tip_{side}"] = int(cand[np.argmin(
                np.linalg.norm(x[cand] - c.points[-1], axis=1))])
    x_all = np.concatenate([x, np.array(extra_x)]) if extra_x else x

    # --- skin, markers ----------------------------------------------------------------------------
    skin_tris = boundary_faces(tets, x_all)
    skin = np.unique(skin_tris).astype(np.int64)
    tn = np.cross(x_all[skin_tris[:, 1]] - x_all[skin_tris[:, 0]], x_all[skin_tris[:, 2]] - x_all[skin_tris[:, 0]])
    tn /= np.linalg.norm(tn, axis=1, keepdims=True)
    back = np.unique(skin_tris[tn[:, 0] < -0.5]).astype(np.int64)
    targets = marker_targets(anat, x_all[skin])
    stree = cKDTree(x_all[skin])
    for name, p in targets.items():
        landmarks[name] = int(skin[stree.query(p)[1]])

    # --- mattress ---------------------------------------------------------------------------------
    x_top = float(x_all[skin, 0].min())
    T, W = MATTRESS_MM["thickness"], MATTRESS_MM["width"]
    zlo = float(x_all[:, 2].min()) - MATTRESS_MM["margin_z"]
    zhi = float(x_all[:, 2].max()) + MATTRESS_MM["margin_z"]
    nx, ny, nz = RESOLUTIONS[resolution]["mattress_cells"]
    mat = box_mesh(nx, ny, nz, size=(T, W, zhi - zlo), origin=(x_top - T, -0.5 * W, zlo), part="mattress")
    off = len(x_all)

    # --- assemble ---------------------------------------------------------------------------------
    bodies_nodes = {k: np.unique(np.concatenate(v)).astype(np.int32) for k, v in body_nodes.items()}
    # the manubrium is a body of its own above the sternal angle, hinged to the body of the
    # sternum (landmarks.manubriosternal_joint); the 2nd costal notch, at the angle, stays below
    st = bodies_nodes["sternum"]
    upper = x_all[st, 2] > anat.sternum[1, 2] + 1e-6
    bodies_nodes["manubrium"], bodies_nodes["sternum"] = st[upper], st[~upper]
    node_sets: dict[str, np.ndarray] = {}
    if soft_tissue:
        node_x = np.concatenate([x_all, mat.node_x]) * 1e-3
        tet_nodes = np.concatenate([tets, mat.tet_nodes + off]).astype(np.int32)
        tet_part = np.concatenate([part, np.full(mat.n_tets, PART_NAMES.index("mattress"), np.int32)])
        node_sets["skin"] = skin.astype(np.int32)
        node_sets["back_skin"] = back.astype(np.int32)
        node_sets["mattress_top"] = (mat.node_sets["xmax"] + off).astype(np.int32)
        node_sets["mattress_bottom"] = (mat.node_sets["xmin"] + off).astype(np.int32)
        mt = boundary_faces(mat.tet_nodes, mat.node_x)
        mn = np.cross(mat.node_x[mt[:, 1]] - mat.node_x[mt[:, 0]], mat.node_x[mt[:, 2]] - mat.node_x[mt[:, 0]])
        mattress_top_tris = (mt[mn[:, 0] > 0] + off).astype(np.int32)
        part_names = PART_NAMES
        remap = None
    else:
        keep_t = part == PART_NAMES.index("cartilage")
        used = np.zeros(len(x_all), bool)
        used[tets[keep_t].ravel()] = True
        for v in bodies_nodes.values():
            used[v] = True
        used[np.array(springs).ravel()] = True
        remap = np.full(len(x_all), -1, np.int64)
        remap[used] = np.arange(used.sum())
        node_x = x_all[used] * 1e-3
        tet_nodes = remap[tets[keep_t]].astype(np.int32)
        tet_part = np.zeros(len(tet_nodes), np.int32)
        part_names = ("cartilage",)
        bodies_nodes = {k: remap[v].astype(np.int32) for k, v in bodies_nodes.items()}
        springs = [(int(remap[a]), int(remap[b])) for a, b in springs]
        landmarks = {k: int(remap[v]) for k, v in landmarks.items() if remap[v] >= 0}
        skin_tris = mattress_top_tris = None
    tet_nodes = orient_tets(node_x, tet_nodes)
    for k, v in bodies_nodes.items():
        node_sets[k] = v
    if soft_tissue:
        node_sets["cartilage"] = np.unique(tet_nodes[tet_part == PART_NAMES.index("cartilage")]).astype(np.int32)

    bodies: dict[str, RigidBodySpec] = {}
    for name, rib in anat.ribs.items():
        m, c, inertia = rib_mass_properties(rib)
        bodies[name] = RigidBodySpec(name, bodies_nodes[name], m, c, inertia)
    z_angle = float(anat.sternum[1, 2])
    for name, lo, hi in (("manubrium", z_angle, np.inf), ("sternum", -np.inf, z_angle)):
        m, c, inertia = sternum_mass_properties(anat, lo, hi)
        bodies[name] = RigidBodySpec(name, bodies_nodes[name], m, c, inertia)
    for name, v in anat.vertebrae.items():
        m, c, inertia = vertebra_mass_properties(v)
        bodies[name] = RigidBodySpec(name, bodies_nodes[name], m, c, inertia)
    joints = tuple(costovertebral_joints(anat) + intervertebral_joints(anat) + [manubriosternal_joint(anat)])

    # --- stats ------------------------------------------------------------------------------------
    vol = np.abs(tet_signed_volumes(node_x, tet_nodes))
    part_vol = {p: float(vol[tet_part == i].sum()) for i, p in enumerate(part_names)}
    part_mass = {p: DENSITY[p] * v for p, v in part_vol.items()}
    bone_mass = float(sum(b.body_mass for b in bodies.values()))
    human = sum(v for p, v in part_mass.items() if p != "mattress") + bone_mass
    cid = part_names.index("cartilage")
    cst = tet_edge_stats(node_x, tet_nodes[tet_part == cid])
    rho = DENSITY["cartilage"]
    lam_2mu = CARTILAGE_E_PA * (1 - CARTILAGE_NU) / ((1 + CARTILAGE_NU) * (1 - 2 * CARTILAGE_NU))
    c_p = float(np.sqrt(lam_2mu / rho))
    rib_ids = np.unique(np.concatenate([bodies[n].body_nodes for n in anat.ribs]))
    ext = node_x[rib_ids].max(0) - node_x[rib_ids].min(0)
    meta = {
        "generator": "taichi_thorax.geometry.generate", "version": VERSION,
        "resolution": resolution, "flare": bool(flare), "soft_tissue": bool(soft_tissue),
        "units": "SI", "frame": "X anterior, Y left, Z cranial; supine, gravity -X",
        "sizes_mm": {k: v for k, v in RESOLUTIONS[resolution].items() if k != "mattress_cells"},
        "cartilage_radius_mm": CARTILAGE_RADIUS_MM, "tendon_mm": TENDON_MM,
        # for bodies.cartilage = 'segments' (model.cartilage): each centreline from the rib tip, as
        # an array (the manifest then summarises it as shape and dtype instead of listing it)
        "cartilage_centrelines": {n: {"points_m": np.round(c.points * 1e-3, 6),
                                      "rib": f"rib_{c.k}_{'left' if c.side > 0 else 'right'}", "joins": c.joins}
                                  for n, c in sorted(anat.cartilages.items())},
        "part_density_kg_m3": {p: DENSITY[p] for p in part_names},
        "part_volume_m3": part_vol, "part_mass_kg": part_mass,
        "bone_mass_kg": bone_mass, "human_mass_kg": human,
        "mass_note": ("trunk of a 77 kg / 1.75 m man without arms: about 33-38 kg "
                      "(de Leva 43.5%, Dempster 49.7% of body mass); thorax about 19.5 kg"),
        "cage_mm": {"width": float(ext[1] * 1e3), "depth": float(ext[0] * 1e3), "height": float(ext[2] * 1e3)},
        "cartilage_min_edge_mm": None if cst["min_edge"] is None else cst["min_edge"] * 1e3,
        "cartilage_min_altitude_mm": None if cst["min_altitude"] is None else cst["min_altitude"] * 1e3,
        "cartilage_wave_speed_m_s": c_p,
        "cartilage_dt_estimate_s": None if cst["min_altitude"] is None else cst["min_altitude"] / c_p,
        "min_dihedral_deg": min_dihedral_deg(node_x, tet_nodes) if len(tet_nodes) else None,
        "marker_normals": {k: list(v) for k, v in MARKER_NORMALS.items()} if soft_tissue else {},
        "mesh_options": raw.mesh_options,
        "timings_s": {**raw.stats, "total": time.perf_counter() - t0},
        "n_free_nodes": int(len(node_x) - len(np.unique(tet_nodes))),
        "pleural_cavity_tets": int(in_cavity.sum()),  # soft tissue re-tagged as lung (geometry.cavity)
        # the dome (trunk_shape.dome_sections): its central tendon's height and the layer over it
        "diaphragm": {"dome_top_z_m": float(dome["dome"][-1][0, 2] * 1e-3), "dome_height_mm": DOME_HEIGHT_MM,
                      "layer_mm": DIAPHRAGM_LAYER_MM, "layer_tets": int(in_layer.sum())},
    }
    if soft_tissue:
        meta["ground_x_m"] = float((x_top - T) * 1e-3)
        meta["mattress_top_x_m"] = float(x_top * 1e-3)
        meta["skin_tris"] = skin_tris
        meta["mattress_top_tris"] = mattress_top_tris
        # wall-cartilage connection: nodes shared by wall and cartilage tets per margin rib
        wall_n = set(np.unique(tet_nodes[tet_part == 3]).tolist())
        cart_n = set(np.unique(tet_nodes[tet_part == cid]).tolist())
        meta["wall_cartilage_shared_nodes"] = int(len(wall_n & cart_n))
    mesh = TetMesh(
        node_x=np.ascontiguousarray(node_x, np.float64),
        tet_nodes=np.ascontiguousarray(tet_nodes, np.int32),
        tet_part=np.ascontiguousarray(tet_part, np.int32),
        part_names=tuple(part_names),
        node_sets=node_sets,
        spring_nodes=np.array(springs, np.int32).reshape(-1, 2),
        spring_set=np.array(s_set, np.int32),
        spring_set_names=set_names,
        spring_space=np.array(s_space, np.int32),
        spring_side=np.array(s_side, np.int32),
        bodies=bodies,
        joints=joints,
        landmarks=landmarks,
        meta=meta,
    )
    meta["geometry_sha256"] = geometry_sha256(mesh)
    return mesh.validate()


def geometry_sha256(mesh: TetMesh) -> str:
    """SHA-256 of the arrays that define the model (nodes, tets, parts, springs, bodies' nodes,
    landmarks): the same on every machine for the same generator version and gmsh version."""
    h = hashlib.sha256()
    for a in (mesh.node_x, mesh.tet_nodes, mesh.tet_part, mesh.spring_nodes, mesh.spring_set):
        h.update(np.ascontiguousarray(a).tobytes())
    for name in sorted(mesh.bodies):
        h.update(name.encode() + np.ascontiguousarray(mesh.bodies[name].body_nodes, np.int64).tobytes())
    h.update(json.dumps(sorted((k, int(v)) for k, v in mesh.landmarks.items())).encode())
    return h.hexdigest()
