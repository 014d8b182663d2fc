"""Bad input gives clear errors naming the array, element, part or key; Prony relaxation."""
import math

import numpy as np
import pytest
import taichi as ti

from taichi_thorax.config import ConfigError, load_toml, parse_config
from taichi_thorax.geometry.box import box_mesh
from taichi_thorax.geometry.mesh import TetMesh
from taichi_thorax.model.build import ModelError, build_model
from taichi_thorax.model.materials import NeoHookean, PronyTerm
from taichi_thorax.solver.explicit import Solver, SolverConfig

MAT = NeoHookean(E_pa=1e4, nu=0.3, rho_kg_m3=1000.0)


def _mesh(**over):
    m = box_mesh(1, 1, 1, (0.01, 0.01, 0.01))
    d = dict(node_x=m.node_x, tet_nodes=m.tet_nodes, tet_part=m.tet_part, part_names=m.part_names)
    d.update(over)
    return TetMesh(**d)


def test_wrong_shape_is_named():
    with pytest.raises(ModelError, match="node_x must have shape"):
        build_model(_mesh(node_x=np.zeros((8, 2))), {"box": MAT})
    with pytest.raises(ModelError, match="tet_nodes must have shape"):
        build_model(_mesh(tet_nodes=np.zeros((6, 3), np.int32)), {"box": MAT})


def test_nan_node_is_named():
    x = box_mesh(1, 1, 1, (0.01, 0.01, 0.01)).node_x.copy()
    x[5, 1] = np.nan
    with pytest.raises(ModelError, match="node 5"):
        build_model(_mesh(node_x=x), {"box": MAT})


def test_negative_modulus_and_bad_poisson_are_config_errors():
    with pytest.raises(ConfigError, match="E_pa"):
        parse_config(NeoHookean, {"E_pa": -1.0, "nu": 0.3, "rho_kg_m3": 1000.0}, "materials.toml")
    with pytest.raises(ConfigError, match="nu"):
        parse_config(NeoHookean, {"E_pa": 1.0, "nu": 0.5, "rho_kg_m3": 1000.0})
    with pytest.raises(ConfigError, match="unknown key"):
        parse_config(NeoHookean, {"E_pa": 1.0, "nu": 0.3, "rho_kg_m3": 1.0, "E_Pa": 3.0})


def test_toml_errors_name_file_and_key(tmp_path):
    p = tmp_path / "solver.toml"
    p.write_text("dt_safety = 3.0\n")
    with pytest.raises(ConfigError, match=r"solver\.toml: key 'dt_safety'"):
        load_toml(SolverConfig, p)
    p.write_text("dt_safety = [\n")
    with pytest.raises(ConfigError, match="malformed TOML"):
        load_toml(SolverConfig, p)
    with pytest.raises(ConfigError, match="not found"):
        load_toml(SolverConfig, tmp_path / "missing.toml")


def test_degenerate_and_inverted_tets_are_named():
    x = box_mesh(1, 1, 1, (0.01, 0.01, 0.01)).node_x
    t = box_mesh(1, 1, 1).tet_nodes.copy()
    flat = t.copy()
    flat[3] = [0, 1, 2, 3]  # four corners of one face: zero volume
    with pytest.raises(ModelError, match=r"tet 3 \(part 'box'\) is degenerate"):
        build_model(_mesh(node_x=x, tet_nodes=flat), {"box": MAT})
    inv = t.copy()
    inv[2, [1, 2]] = inv[2, [2, 1]]
    with pytest.raises(ModelError, match=r"tet 2 \(part 'box'\) is inverted"):
        build_model(_mesh(node_x=x, tet_nodes=inv), {"box": MAT})


def test_missing_material_names_the_part():
    with pytest.raises(ModelError, match="part 'box' has tets but no material"):
        build_model(_mesh(), {})
    with pytest.raises(ModelError, match="part 'lung'"):
        build_model(_mesh(), {"box": MAT, "lung": MAT})


def test_prony_relaxation_follows_the_recursion():
    """Hold a stretch: the viscous stress jumps to beta * S_mu and then relaxes as exp(-t / tau)
    (Simo's recursion, twin `prony_update`), so the force decays from (1 + beta) to 1 x elastic."""
    from taichi_thorax.model.materials import prony_update
    mesh = box_mesh(1, 1, 1, (0.01, 0.01, 0.01))
    beta, tau = 2.0, 0.01
    mat = NeoHookean(E_pa=1e4, nu=0.3, rho_kg_m3=1000.0, prony=(PronyTerm(beta=beta, tau_s=tau),))
    model = build_model(mesh, {"box": mat})
    s = Solver(model, SolverConfig(gravity_m_s2=(0, 0, 0)))
    assert model.n_prony == 1
    x = mesh.node_x * [1.02, 1.0, 1.0]
    s.set_positions(x)
    dt = 1e-3
    face = mesh.node_sets["xmax"]
    F = np.diag([1.02, 1.0, 1.0])
    C = F.T @ F
    S_mu = mat.mu * (np.eye(3) - np.linalg.inv(C))
    Q = np.zeros((3, 3))
    S_prev = np.zeros((3, 3))
    for n in range(30):
        s.tets.forces(dt, False)
        s.tets.gather_node_forces()
        f = -s.state.node_f.to_numpy()[face, 0].sum()
        Q = prony_update(Q, S_mu, S_prev, beta, tau, dt)
        S_prev = S_mu
        from taichi_thorax.model.materials import neo_hookean_pk1
        P = neo_hookean_pk1(F, mat.mu, mat.lam) + F @ Q
        assert f == pytest.approx(P[0, 0] * 1e-4, rel=2e-3)
    # after 30 ms = 3 tau the viscous part has fallen to exp(-3) of its start
    assert Q[0, 0] / (beta * S_mu[0, 0]) == pytest.approx(math.exp(-(30 - 0.5) * dt / tau), rel=1e-6)
