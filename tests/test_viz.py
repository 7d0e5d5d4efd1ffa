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
