"""render_mesh writes non-empty PNGs offscreen, fast."""
import importlib.util
import time
from pathlib import Path

import numpy as np

from taichi_thorax.geometry.box import box_mesh
from taichi_thorax.render.views import boundary_faces, render_mesh

_spec = importlib.util.spec_from_file_location(
    "_render_synth", Path(__file__).resolve().parents[1] / "io" / "test_io_synthetic.py")
_syn = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_syn)


def _check_png(p: Path):
    import matplotlib.image as mpimg

    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(p)
    assert img.shape[0] > 200 and img.shape[1] > 200
    rgb = img[..., :3]
    assert rgb.std() > 0.05  # not blank
    return img


def test_boundary_faces_of_a_box():
    m = box_mesh(2, 3, 4)
    f, owner = boundary_faces(m.tet_nodes, m.n_nodes)
    assert len(f) == 2 * 2 * (2 * 3 + 3 * 4 + 2 * 4)  # two triangles per boundary quad
    # outward: the normal points away from the owner tet's centroid
    x = m.node_x
    n = np.cross(x[f[:, 1]] - x[f[:, 0]], x[f[:, 2]] - x[f[:, 0]])
    c = x[m.tet_nodes[owner]].mean(axis=1)
    assert (np.einsum("ij,ij->i", n, x[f].mean(axis=1) - c) > 0).all()


def test_render_synthetic_thorax(tmp_path):
    m = _syn.synthetic_thorax()
    paths = render_mesh(m, tmp_path / "png")
    names = [p.name for p in paths]
    assert names == ["model_front.png", "model_side.png", "model_section.png", "model_coronal.png", "ribcage.png", "springs.png"]
    for p in paths:
        _check_png(p)
    assert not [p for p in (tmp_path / "png").iterdir() if ".tmp" in p.name]


def test_render_box_skips_cage_and_is_fast(tmp_path):
    m = box_mesh(24, 24, 29, size=(0.2, 0.3, 0.5), part="soft_tissue")  # ~100k tets
    t0 = time.perf_counter()
    paths = render_mesh(m, tmp_path)
    dt = time.perf_counter() - t0
    assert [p.name for p in paths] == ["model_front.png", "model_side.png", "model_section.png", "model_coronal.png"]
    for p in paths:
        _check_png(p)
    assert dt < 20.0


def test_colour_scale_says_when_it_clips():
    """The pictures' colour scale runs to the 99th percentile; when that cuts values off, the
    label gives the true maximum and the bar gets an arrow, and otherwise nothing is claimed."""
    import numpy as np

    from taichi_thorax.render.plots import _colour_scale

    v = np.r_[np.linspace(0.0, 10.0, 1000), 500.0]
    lo, hi, label, extend = _colour_scale(v, "stress [kPa]")
    assert lo == 0.0 and hi < 11.0 and extend == "max" and "clipped" in label and "max 500" in label
    lo, hi, label, extend = _colour_scale(np.full(50, 3.0), "stress [kPa]")
    assert hi == 3.0 and extend == "neither" and label == "stress [kPa]"


def test_activation_plot_draws_each_distinct_curve_once(tmp_path):
    """Sets with the same A(t) share one line whose label names them all, so no curve is hidden
    under another; the default has four distinct curves for five sets."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from taichi_thorax.model.muscles import MuscleConfig
    from taichi_thorax.render.activation import plot_activation_curves

    seen = {}
    real_save = plt.Figure.savefig

    def spy(fig, *a, **k):
        seen["labels"] = [ln.get_label() for ln in fig.axes[0].get_lines() if not ln.get_label().startswith("_")]
        return real_save(fig, *a, **k)

    plt.Figure.savefig = spy
    try:
        plot_activation_curves(MuscleConfig(), tmp_path / "a.png")
    finally:
        plt.Figure.savefig = real_save
    labels = seen["labels"]
    names = [n.strip() for lab in labels for n in lab.split("(")[0].split(",")]
    assert sorted(names) == sorted(MuscleConfig().curves) and len(labels) == len(set(labels))
    assert any("," in lab for lab in labels)  # the default's shared curve is one labelled line
