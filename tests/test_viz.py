import numpy as np
import pytest

from gpmap3d.types import Mesh
from gpmap3d.viz import Layer, plot_cells, plot_curves, plot_mesh, plot_panels

PNG = b"\x89PNG\r\n\x1a\n"


def test_pictures_are_written_as_png(tmp_path, rng):
    x = rng.normal(size=(300, 3))
    plot_cells(x, x[:, 0] ** 2, tmp_path / "c.png", title="cells")
    plot_panels(
        [("a", [Layer(x, colour="0.5")]), ("b", [Layer(x, values=x[:, 1])], (10, 20))],
        tmp_path / "p.png",
        up="y",
        label="v",
    )
    mesh = Mesh(np.eye(3), np.array([[0, 1, 2]]), np.array([1.0, 2.0, 3.0]))
    plot_mesh(mesh, tmp_path / "m.png", up="y")
    plot_curves(
        [("roc", np.linspace(0, 1, 5), np.linspace(0, 1, 5) ** 0.5)],
        tmp_path / "r.png",
        xlabel="fpr",
        ylabel="tpr",
        diagonal=True,
    )
    for f in ("c", "p", "m", "r"):
        assert (tmp_path / f"{f}.png").read_bytes()[:8] == PNG
    with pytest.raises(ValueError, match="up"):
        plot_cells(x, x[:, 0], tmp_path / "bad.png", up="x")


def test_y_up_display_is_a_right_handed_axis_permutation():
    from gpmap3d.viz import _display

    xyz = np.array([[1.0, 2.0, 3.0]])
    d, names = _display(xyz, "y")
    assert d.tolist() == [[3.0, 1.0, 2.0]] and names == ("z", "x", "y")
    # A cyclic permutation keeps the handedness: (e_z, e_x, e_y) has determinant +1.
    assert np.linalg.det(_display(np.eye(3), "y")[0]) == pytest.approx(1.0)
    assert _display(xyz, "z")[0] is xyz


def test_colour_range_is_min_to_99th_percentile_unless_given():
    from gpmap3d.viz import _colour_range

    v = [np.arange(101.0), np.zeros(0)]
    assert _colour_range(v, None, None) == (0.0, 99.0)
    assert _colour_range(v, -1.0, 5.0) == (-1.0, 5.0)
    assert _colour_range([np.zeros(3)], None, None) == (0.0, 1e-30)  # never an empty range


def test_panels_share_one_colour_scale(tmp_path, rng, monkeypatch):
    import matplotlib.figure

    seen = []
    monkeypatch.setattr(
        matplotlib.figure.Figure, "colorbar", lambda self, sc, **kw: seen.append(sc.get_clim())
    )
    a, b = rng.normal(size=(50, 3)), rng.normal(size=(60, 3))
    layers = [("a", [Layer(a, values=np.zeros(50))]), ("b", [Layer(b, values=np.full(60, 4.0))])]
    plot_panels(layers, tmp_path / "p.png", vmin=0.0)
    assert seen == [(0.0, 4.0)]
