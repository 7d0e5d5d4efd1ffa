import numpy as np
import pytest
import trimesh

from gpmap3d import InputError
from gpmap3d import evaluation as ev

pytest.importorskip("igl", reason="evaluation needs the 'eval' extra (libigl)")


@pytest.fixture(scope="module")
def sphere():
    s = trimesh.creation.icosphere(subdivisions=5, radius=0.05)
    return np.asarray(s.vertices), np.asarray(s.faces)


def test_signed_distance_of_a_sphere(sphere, rng):
    V, F = sphere
    x = rng.uniform(-0.08, 0.08, (5000, 3))
    sd = ev.signed_distance(x, V, F)
    want = 0.05 - np.linalg.norm(x, axis=1)  # positive inside
    np.testing.assert_allclose(sd, want, atol=5e-5)  # tessellation error of the icosphere


def test_winding_number_sign_survives_a_hole(sphere, rng):
    V, F = sphere
    centroids = V[F].mean(axis=1)
    F_open = F[centroids[:, 2] < 0.045]  # cut a cap off: the mesh is no longer closed
    x = rng.uniform(-0.03, 0.03, (2000, 3))
    x[:, 2] = rng.uniform(-0.03, 0.0, 2000)
    assert np.all(ev.signed_distance(x, V, F_open) > 0)
    far = rng.uniform(0.07, 0.1, (500, 3))
    assert np.all(ev.signed_distance(far, V, F_open) < 0)


def test_band_cells_and_labels(sphere):
    V, F = sphere
    band = ev.band_cells(V, F, resolution=0.004, band=0.01)
    r = np.linalg.norm(band.xyz, axis=1)
    assert np.all(np.abs(r - 0.05) <= 0.01 + 1e-4)
    np.testing.assert_array_equal(band.occupied, band.sd >= -0.002)
    np.testing.assert_allclose(band.xyz, (band.ijk + 0.5) * 0.004)
    assert 0.3 < band.occupied.mean() < 0.7


def test_occupancy_scores_known_answers():
    y = np.array([1, 1, 0, 0, 1, 0], bool)
    perfect = ev.occupancy_scores(y.astype(float), y)
    assert perfect.auc == perfect.accuracy == perfect.f1 == 1.0 and perfect.brier == 0.0
    unknown = ev.occupancy_scores(np.full(6, 0.5), y)
    assert unknown.auc == 0.5 and unknown.f1 == 0.0 and unknown.brier == 0.25
    assert unknown.known_fraction == 0.0 and unknown.accuracy == 0.5  # 0.5 is not "occupied"
    inverted = ev.occupancy_scores(1.0 - y, y)
    assert inverted.auc == 0.0 and inverted.brier == 1.0
    with pytest.raises(InputError, match="both"):
        ev.occupancy_scores(np.ones(3), np.ones(3, bool))
    with pytest.raises(InputError, match=r"\[0, 1\]"):
        ev.occupancy_scores(np.array([1.5, 0]), np.array([1, 0], bool))
    fpr, tpr = ev.roc_curve(y.astype(float), y)
    assert fpr[0] == 0 and tpr[-1] == 1


@pytest.mark.parametrize("delta", [0.0005, 0.0015])
def test_surface_scores_of_an_offset_sphere(sphere, delta):
    V, F = sphere
    bigger = V * (0.05 + delta) / 0.05
    s = ev.surface_scores(bigger, F, V, F, thresholds=(0.001, 0.002), n_samples=20000)
    assert s.accuracy == pytest.approx(delta, rel=0.05, abs=2e-5)
    assert s.completeness == pytest.approx(delta, rel=0.05, abs=2e-5)
    assert s.chamfer_l1 == pytest.approx(delta, rel=0.05, abs=2e-5)
    for t in (0.001, 0.002):
        assert s.fscore[t] == (1.0 if delta < t else 0.0)
    assert set(s.as_dict()["fscore"]) == {"1mm", "2mm"}


def test_surface_scores_partial_and_empty(sphere):
    V, F = sphere
    half = F[V[F].mean(axis=1)[:, 2] > 0]
    s = ev.surface_scores(V, half, V, F, n_samples=20000)
    assert s.accuracy < 1e-6 and s.completeness > 0.01
    assert s.precision[0.001] == 1.0 and s.recall[0.001] == pytest.approx(0.5, abs=0.03)
    e = ev.surface_scores(np.zeros((0, 3)), np.zeros((0, 3), int), V, F)
    assert e.accuracy == float("inf") and e.fscore[0.002] == 0.0


def test_surface_medians_of_an_offset_part(sphere):
    """70% of the sphere's area (z > -0.02 m) pushed out by 2 mm, the rest in place: the
    median sample lies on the moved part, 2 mm from the reference; the mean is smaller."""
    V, F = sphere
    moved = V.copy()
    moved[V[:, 2] > -0.02] *= 0.052 / 0.05
    s = ev.surface_scores(moved, F, V, F, n_samples=20000)
    assert s.accuracy_median == pytest.approx(0.002, abs=5e-5)
    assert s.accuracy < 0.0018
    d = ev.point_mesh_distance(ev.sample_surface(moved, F, 20000, 0), V, F)
    assert s.accuracy == pytest.approx(d.mean())
    assert s.accuracy_median == pytest.approx(np.median(d))
    e = ev.point_mesh_distance(ev.sample_surface(V, F, 20000, 1), moved, F)
    assert s.completeness_median == pytest.approx(np.median(e))
    empty = ev.surface_scores(np.zeros((0, 3)), np.zeros((0, 3), int), V, F)
    assert empty.accuracy_median == empty.completeness_median == float("inf")
