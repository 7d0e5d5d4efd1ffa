"""float32 changes no decision (issue 13 item 3): the bunny protocol in both precisions.

The paper's protocol (bun000/090/180/270 at a seeded 10%, 2 mm cells, 2 cm blocks, the
paper's hyperparameters, the library's defaults otherwise) mapped in float64 and in
float32: occupancy and mesh scores against the zippered mesh must agree to 3 decimals,
the occupancy decisions (p > 0.5) on the band cells must agree on all but 0.1%, and the
float32 mesh's vertices must lie within 1% of a cell of the float64 mesh for 95% of
them and within 2% for 99% (measured with the compiled float32 kernel: median 0.12%,
95% 0.63%, 99% 1.5%; the largest offsets are at the variance cut, where a vertex can
appear or vanish). The exact-reference
tests elsewhere stay in float64.
"""

import numpy as np
import pytest
from scipy.spatial import cKDTree

pytest.importorskip("igl", reason="the mesh scores need the 'eval' extra")

from gpmap3d import GPMap
from gpmap3d import evaluation as ev
from gpmap3d.experiments import PAPER, BunnyConfig
from gpmap3d.experiments.bunny.prepare import prepare


@pytest.fixture(scope="module")
def both(bunny_dir, tmp_path_factory):
    cfg = BunnyConfig(data=str(bunny_dir), out=str(tmp_path_factory.mktemp("bunny")))
    data = prepare(cfg)
    out = {}
    for dtype in ("float64", "float32"):
        m = GPMap(
            cfg.resolution, cfg.block_size, hyperparameters=PAPER["hyperparameters"], dtype=dtype
        )
        for points, origin in data.scans:
            m.update(points, origin)
        p = m.occupancy(data.band.xyz)
        mesh = m.mesh()
        out[dtype] = dict(
            p=p,
            mesh=mesh,
            occupancy=ev.occupancy_scores(p, data.band.occupied),
            surface=ev.surface_scores(mesh.vertices, mesh.faces, data.vertices, data.faces),
        )
    return cfg, out


def test_float32_gives_the_same_occupancy(both):
    _, out = both
    a, b = out["float64"], out["float32"]
    for name in ("auc", "f1", "brier", "accuracy"):
        assert getattr(b["occupancy"], name) == pytest.approx(
            getattr(a["occupancy"], name), abs=1e-3
        ), name
    assert np.mean((a["p"] > 0.5) != (b["p"] > 0.5)) < 1e-3


def test_float32_gives_the_same_mesh(both):
    cfg, out = both
    a, b = out["float64"], out["float32"]
    sa, sb = a["surface"], b["surface"]
    assert sb.accuracy == pytest.approx(sa.accuracy, abs=1e-6)  # metres: 1e-3 mm
    assert sb.completeness == pytest.approx(sa.completeness, abs=1e-6)
    for t in sa.fscore:
        assert sb.fscore[t] == pytest.approx(sa.fscore[t], abs=1e-3), t
    va, vb = a["mesh"].vertices, b["mesh"].vertices
    assert abs(len(va) - len(vb)) <= 1e-3 * len(va)
    d = np.concatenate([cKDTree(va).query(vb)[0], cKDTree(vb).query(va)[0]])
    q50, q95, q99 = np.quantile(d, [0.5, 0.95, 0.99]) / cfg.resolution
    print(f"float32 vertex offsets, cells: median {q50:.2g}, 95% {q95:.2g}, 99% {q99:.2g}")
    assert q95 <= 0.01 and q99 <= 0.02
    assert b["mesh"].vertices.dtype == a["mesh"].vertices.dtype
