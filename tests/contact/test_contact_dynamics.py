"""Body contact in motion: a block dropped on the foam mattress, stick and slip on an incline,
the energy balance, and a checkpoint round trip."""
import math

import numpy as np
import pytest
import taichi as ti

from taichi_thorax.model.build import build_model
from taichi_thorax.model.contact import ContactConfig, build_contact, ground_wall, surface_of_parts
from taichi_thorax.model.materials import HyperFoam, NeoHookean
from taichi_thorax.solver.explicit import Solver, SolverConfig
from taichi_thorax.solver.kernels.contact import BodyContact
from taichi_thorax.studies.contact_bench import block_on_mattress

G = 9.81
FOAM = HyperFoam(E_pa=5e3, nu=0.3, rho_kg_m3=60.0)
BLOCK = NeoHookean(E_pa=20e3, nu=0.3, rho_kg_m3=1000.0)


def _scene(fixed_base=False, contact_cfg=None, damping=30.0, gap=0.002, check_every=50):
    mesh = block_on_mattress(gap_m=gap)
    kw = {"fixed_nodes": mesh.node_sets["mattress/xmin"]} if fixed_base else {"walls": (ground_wall(0.0),)}
    model = build_model(mesh, {"mattress": FOAM, "block": BLOCK}, **kw)
    cm = build_contact(model, {"block": "block", "mattress": "mattress"}, [("block", "mattress")],
                       contact_cfg or ContactConfig())
    solver = Solver(model, SolverConfig(damping_per_s=damping, check_every=check_every),
                    terms=[lambda c: BodyContact(c, cm)])
    term = solver.term("contact")
    block_nodes = np.unique(model.tet_nodes[model.tet_part == model.part_names.index("block")])
    return mesh, model, cm, solver, term, block_nodes


def test_block_dropped_on_mattress_rests_on_its_weight():
    """Total contact reaction on the block = its weight within 1%; the ground carries block +
    mattress; the deepest penetration stays below 0.25 mm, 2% of the foam layer (12.5 mm), where
    the penalty's estimate is p h / (s M) ~ 0.6 kPa x 12.5 mm / (5 x 6.7 kPa) ~ 0.2 mm at the
    most loaded node (the documented tolerance: a few % of the foam element)."""
    mesh, model, cm, solver, term, block = _scene(damping=40.0)
    assert solver.dt <= 0.9 * cm.dt_rest * 1.0001
    solver.advance_to(0.4)
    w_block = float(model.node_mass_phys[block].sum()) * G
    w_all = float(model.node_mass_phys.sum()) * G
    st = term.pressure_stats("block")
    r = st["reaction_N"]
    assert r[0] == pytest.approx(w_block, rel=0.01)
    assert abs(r[1]) < 0.01 * w_block and abs(r[2]) < 0.01 * w_block
    assert term.reaction("mattress")[0] == pytest.approx(-w_block, rel=0.01)   # action = reaction
    assert solver.wall_reaction()[0, 0] == pytest.approx(-w_all, rel=0.01)
    assert st["max_penetration_m"] < 2.5e-4
    assert term.max_penetration() < 2.5e-4
    # pressure outputs: contact area about the block's bottom, mean pressure about weight / area
    bottom = 0.06 * 0.06
    assert st["contact_area_m2"] == pytest.approx(bottom, rel=0.05)
    assert st["mean_pressure_Pa"] == pytest.approx(st["normal_force_N"] / st["contact_area_m2"])
    assert st["peak_pressure_Pa"] >= st["mean_pressure_Pa"] > 0
    p = term.node_pressure()
    assert p.shape == (model.n_nodes,) and np.all(p >= 0)
    assert np.all(p[cm.node_area == 0] == 0)
    assert float((p * term.node_contact_area())[block].sum()) == pytest.approx(st["normal_force_N"], rel=1e-4)
    # the histories' light path gives the same two figures, with or without the positions
    for x in (None, solver.positions()):
        assert term.force_and_area("block", x) == (st["normal_force_N"], st["contact_area_m2"])
    assert st["mean_pressure_Pa"] == pytest.approx(w_block / bottom, rel=0.05)
    # the block is at rest, sunk into the foam
    assert np.abs(solver.velocities()[block]).max() < 2e-3
    x = solver.positions()
    assert x[block, 0].min() < 0.05


def _tilt(solver, deg):
    """Incline the mattress by tilting gravity in the XY plane (down the slope is +Y)."""
    th = math.radians(deg)
    solver.set_gravity((-G * math.cos(th), G * math.sin(th), 0.0))


def _relative_slip(mesh, solver, block):
    """Y displacement of the block's bottom minus that of the mattress top nodes under it [m]."""
    x, x0 = solver.positions(), mesh.node_x
    bot = mesh.node_sets["block/xmin"]
    top = mesh.node_sets["mattress/xmax"]
    y0, y1 = x0[bot, 1].min(), x0[bot, 1].max()
    z0, z1 = x0[bot, 2].min(), x0[bot, 2].max()
    under = top[(x0[top, 1] > y0) & (x0[top, 1] < y1) & (x0[top, 2] > z0) & (x0[top, 2] < z1)]
    return float(np.mean(x[bot, 1] - x0[bot, 1]) - np.mean(x[under, 1] - x0[under, 1]))


@pytest.mark.parametrize("deg", [12.0, 25.0])
def test_block_on_inclined_mattress_sticks_below_and_slides_above_friction_angle(deg):
    """mu = 0.3 (friction angle 16.7 deg), the mattress's base held, gravity tilted by deg.
    At 12 deg, loaded quasi-statically (mass damping kept on: the check is static), the block
    sticks and does not creep; at 25 deg, undamped, it slides with about the Coulomb
    acceleration g (sin - mu cos) relative to the mattress surface."""
    mesh, model, cm, solver, term, block = _scene(fixed_base=True, gap=0.0005)
    solver.advance_to(0.2)                   # settle under normal gravity
    sliding = deg > 16.7
    if sliding:
        solver.damping_per_s = 0.0
    t0 = solver.state.time
    for k in range(1, 11):                   # ramp the tilt over 50 ms
        _tilt(solver, deg * k / 10)
        solver.advance_to(t0 + 0.005 * k)
    s0 = _relative_slip(mesh, solver, block)
    t1 = solver.state.time
    samples = []
    for k in range(1, 7):
        solver.advance_to(t1 + 0.025 * k)
        samples.append((solver.state.time - t1, _relative_slip(mesh, solver, block) - s0))
    t, s = np.array(samples).T
    if not sliding:
        assert np.abs(s).max() < 1e-4                      # sticks (0.1 mm)
        assert abs(s[-1] - s[-3]) < 2e-5                    # and does not creep
        assert np.abs(solver.velocities()[block]).max() < 1e-2
    else:
        a = G * (math.sin(math.radians(deg)) - 0.3 * math.cos(math.radians(deg)))
        assert s[-1] > 0.01                                 # slides down the slope (+Y)
        acc = np.polyfit(t, s, 2)[0] * 2
        assert acc == pytest.approx(a, rel=0.25)
        assert term.stats()["builds"] >= 2                  # the broad phase followed the slide
        assert term.max_penetration() < 5e-4                # and the contact held
        assert term.energy_dissipated()["contact_friction"] > 0


def test_energy_balance_includes_contact_damping_and_friction():
    """No mass damping, elastic foam: a block thrown onto the mattress with a sideways velocity;
    contact damping and friction dissipate, and the solver's balance closes within 1%."""
    cfg = ContactConfig(damping_ratio=0.3)
    mesh, model, cm, solver, term, block = _scene(contact_cfg=cfg, damping=0.0, gap=0.003, check_every=20)
    v = np.zeros((model.n_nodes, 3), np.float32)
    v[block] = (-0.3, 0.5, 0.0)
    solver.state.node_v.from_numpy(v)
    solver.advance_to(0.15)
    rep = solver.energy()
    assert "contact" in rep.stored
    assert rep.dissipated["contact_damping"] > 1e-4
    assert rep.dissipated["contact_friction"] > 1e-4
    assert rep.error < 0.01


def test_checkpoint_round_trip_keeps_friction_history():
    mesh, model, cm, solver, term, block = _scene(fixed_base=True, gap=0.0005)
    solver.advance_to(0.05)
    _tilt(solver, 10.0)
    solver.advance(30)
    ck = solver.checkpoint()
    u = term.slave_u.to_numpy()
    assert np.abs(u).max() > 0
    solver.advance(40)
    x_a = solver.positions()
    solver.restore(ck)
    np.testing.assert_array_equal(term.slave_u.to_numpy(), u)
    solver.advance(40)
    np.testing.assert_allclose(solver.positions(), x_a, atol=1e-6)
