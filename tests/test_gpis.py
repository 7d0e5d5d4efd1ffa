"""GPIS: SGPR against the exact GP and GPyTorch, GPIS against NumPy GPs, and reconstructions
of analytic shapes. The implicit function is positive inside."""

import itertools

import numpy as np
import pytest
import torch
import trimesh

from gpmap3d import InputError, NotFittedError, config
from gpmap3d import evaluation as ev
from gpmap3d.exceptions import ConvergenceWarning
from gpmap3d.gpis import GPIS, sgpr_bound, sgpr_predict
from gpmap3d.gpis.preprocess import estimate_normals
from gpmap3d.kernels import make_kernel
from gpmap3d.types import Prediction

from .reference import exact_gp, kernel_matrix, log_marginal_likelihood

pytest.importorskip("sklearn", reason="GPIS needs the 'gpis' extra (scikit-learn)")
pytest.importorskip("igl", reason="surface scores need the 'eval' extra (libigl)")

HP = dict(sigma_f=0.8, ell_m=0.4, ell_s=1.0, noise_std=0.05)


def data(n=80, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, 3))
    y = np.sin(2 * X[:, 0]) * np.cos(X[:, 1]) + 0.05 * rng.normal(size=n)
    return X, y


def t(a):
    return torch.as_tensor(np.asarray(a, dtype=np.float64))


def theta(hp=HP):
    return {k: torch.tensor(v, dtype=torch.float64) for k, v in hp.items()}


@pytest.mark.parametrize("spec", ["se", "matern52"])
def test_sgpr_with_z_equal_x_is_the_exact_gp(spec):
    X, y = data()
    Xq = np.random.default_rng(1).uniform(-1, 1, (20, 3))
    noise = np.full(len(X), HP["noise_std"] ** 2)
    bound, state = sgpr_bound(t(X), t(y), t(noise), t(X), make_kernel(spec), theta())
    mean, var = sgpr_predict(state, t(Xq))
    m_ref, v_ref, _ = exact_gp(spec, X, y, Xq, HP)
    np.testing.assert_allclose(mean.numpy(), m_ref, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(var.numpy(), v_ref, rtol=1e-6, atol=1e-9)
    assert float(bound) == pytest.approx(log_marginal_likelihood(spec, X, y, HP), rel=1e-8)


def test_sgpr_bound_is_below_the_exact_lml_and_tightens():
    X, y = data(120)
    exact = log_marginal_likelihood("matern52", X, y, HP)
    noise = t(np.full(len(X), HP["noise_std"] ** 2))
    bounds = []
    for m in (5, 15, 40, 80, 120):
        b, _ = sgpr_bound(t(X), t(y), noise, t(X[:m]), make_kernel("matern52"), theta())
        bounds.append(float(b))
    assert all(b <= exact + 1e-8 for b in bounds)
    assert all(b2 >= b1 - 1e-8 for b1, b2 in itertools.pairwise(bounds))
    assert bounds[-1] == pytest.approx(exact, rel=1e-8)


def test_heteroscedastic_sgpr_equals_exact_gp_with_per_point_noise():
    X, y = data(50)
    noise = np.where(np.arange(50) % 2 == 0, 0.05, 0.2) ** 2
    _, state = sgpr_bound(t(X), t(y), t(noise), t(X), make_kernel("se"), theta())
    Xq = np.random.default_rng(2).uniform(-1, 1, (10, 3))
    K = kernel_matrix("se", X, X, HP) + np.diag(noise)
    Ks = kernel_matrix("se", X, Xq, HP)
    m_ref = Ks.T @ np.linalg.solve(K, y)
    v_ref = HP["sigma_f"] ** 2 - np.einsum("ij,ij->j", Ks, np.linalg.solve(K, Ks))
    mean, var = sgpr_predict(state, t(Xq))
    np.testing.assert_allclose(mean.numpy(), m_ref, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(var.numpy(), v_ref, rtol=1e-6, atol=1e-9)


def test_sgpr_bound_matches_gpytorch():
    """Gold standard from another library: GPyTorch's SGPR (InducingPointKernel).

    Its ExactMarginalLogLikelihood is the collapsed bound divided by n; GPyTorch adds a
    small jitter to Kmm, hence rtol 1e-6.
    """
    gpytorch = pytest.importorskip("gpytorch")
    X, y = data(60)
    Z = X[:15]
    sf2, ell, s2 = 0.7, 0.4, 0.01

    class Model(gpytorch.models.ExactGP):
        def __init__(self, lik):
            super().__init__(t(X), t(y), lik)
            self.mean_module = gpytorch.means.ZeroMean()
            base = gpytorch.kernels.ScaleKernel(gpytorch.kernels.RBFKernel())
            self.covar_module = gpytorch.kernels.InducingPointKernel(
                base, inducing_points=t(Z), likelihood=lik
            )

        def forward(self, x):
            return gpytorch.distributions.MultivariateNormal(
                self.mean_module(x), self.covar_module(x)
            )

    lik = gpytorch.likelihoods.GaussianLikelihood().double()
    model = Model(lik).double()
    lik.noise = s2
    model.covar_module.base_kernel.outputscale = sf2
    model.covar_module.base_kernel.base_kernel.lengthscale = ell
    model.train()
    mll = gpytorch.mlls.ExactMarginalLogLikelihood(lik, model)
    with gpytorch.settings.max_cholesky_size(10**9), torch.no_grad():
        ref = float(mll(model(t(X)), t(y))) * len(X)
    ours, _ = sgpr_bound(
        t(X),
        t(y),
        t(np.full(len(X), s2)),
        t(Z),
        make_kernel("se"),
        theta(dict(sigma_f=sf2**0.5, ell_m=ell, ell_s=1.0, noise_std=s2**0.5)),
    )
    assert float(ours) == pytest.approx(ref, rel=1e-6)


def sphere_points(n=2000, noise=0.01, seed=0, radius=1.0):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    u = d / np.linalg.norm(d, axis=1, keepdims=True)
    return radius * u + noise * rng.normal(size=(n, 3)), u


@pytest.fixture(scope="module")
def icosphere():
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    return np.asarray(s.vertices), np.asarray(s.faces)


def test_noisy_unit_sphere_chamfer_below_one_percent(icosphere):
    pts, _ = sphere_points()
    g = GPIS(kernel="matern52", model="sgpr", num_inducing=300, seed=0).fit(pts)
    verts, faces, vert_var = g.mesh()
    s = ev.surface_scores(verts, faces, *icosphere, n_samples=20000)
    assert s.chamfer_l1 < 0.01  # 1% of the radius
    assert np.all(vert_var > 0) and len(vert_var) == len(verts)
    # The default noise model: measured across the surface by local plane fits (true 0.01).
    assert g.hyperparameters_["noise_std"]["points"] == pytest.approx(0.01, rel=0.3)
    # Training (off by default) raises the bound.
    t = GPIS(num_inducing=60, train=True, seed=0).fit(pts[:600])
    assert t.history_[-1] > t.history_[0] and len(t.history_) > 1
    mean, _ = g.predict([[0, 0, 0], [0, 0, 1.5], [0, 0, 1.0]])
    assert mean[0] > 0 > mean[1] and abs(mean[2]) < 0.02  # positive inside
    p = g.occupancy([[0, 0, 0], [0, 0, 1.5]])
    # The centre is a radius (2 length scales) from every point, and 1.5 one length scale:
    # the default GP leans the right way there but is not sure (trained, the length scale
    # grows to about 1 and p was > 0.99 and < 0.01).
    assert p[0] > 0.7 and p[1] < 0.1


@pytest.mark.parametrize("shape", ["box", "cylinder"])
def test_box_and_cylinder(shape):
    import trimesh

    mesh = (
        trimesh.creation.box(extents=(2.0, 1.2, 0.8))
        if shape == "box"
        else trimesh.creation.cylinder(radius=0.5, height=1.6, sections=64)
    )
    pts, fidx = trimesh.sample.sample_surface(mesh, 1500, seed=0)
    g = GPIS(kernel="matern52", num_inducing=200, seed=0).fit(pts, normals=mesh.face_normals[fidx])
    verts, faces, _ = g.mesh()
    s = ev.surface_scores(verts, faces, mesh.vertices, mesh.faces, n_samples=20000)
    diag = np.linalg.norm(mesh.extents)
    assert s.accuracy < 0.01 * diag and s.completeness < 0.01 * diag


def test_variance_is_higher_where_the_object_was_not_seen():
    pts, u = sphere_points(1500)
    seen = u[:, 0] < 0.3  # one side removed
    g = GPIS(num_inducing=200, seed=0).fit(pts[seen])
    verts, _, vert_var = g.mesh(variance_threshold=None)  # the closed surface
    assert np.median(vert_var[verts[:, 0] > 0.6]) > 5 * np.median(vert_var[verts[:, 0] < 0.0])


def test_normalisation_is_undone_on_output(icosphere):
    pts, _ = sphere_points(800)
    a = GPIS(num_inducing=100, seed=0).fit(pts)
    shift, scale = np.array([5.0, -3.0, 2.0]), 7.0
    b = GPIS(num_inducing=100, seed=0).fit(pts * scale + shift)
    q = np.random.default_rng(3).uniform(-1.2, 1.2, (50, 3))
    ma, va = a.predict(q)
    mb, vb = b.predict(q * scale + shift)
    np.testing.assert_allclose(mb, ma * scale, rtol=1e-5, atol=1e-7 * scale)
    np.testing.assert_allclose(vb, va * scale**2, rtol=1e-5)
    ma_ = a.mesh()
    mb_ = b.mesh(resolution=a.default_resolution() * scale)
    s = ev.surface_scores(
        ma_.vertices * scale + shift, ma_.faces, mb_.vertices, mb_.faces, n_samples=5000
    )
    assert s.chamfer_l1 < 0.2 * a.default_resolution() * scale  # same surface, other lattice


FIXED = {"sigma_f": 0.7, "ell_m": 0.3, "noise_std": 0.02}  # normalised units
TOPOLOGY_NOISE = 0.05


def small_object(n=80):
    """A noisy sphere of radius 3 centred at (1, -2, 0.5): normalisation is not the identity."""
    pts, _ = sphere_points(n, seed=7)
    return 3.0 * pts + np.array([1.0, -2.0, 0.5])


def normalised_problem(g, pts):
    """What a "centre+sphere" GPIS regresses on, rebuilt from the thesis's recipe.

    Bounding-box centre c, scale s = largest distance from c; inputs (x - c) / s, then the
    centre (target +1, inside) and 64 points on the sphere of radius 2 (target -1); noise
    ``FIXED["noise_std"]`` on the surface points, ``TOPOLOGY_NOISE`` on the others.
    """
    c = 0.5 * (pts.min(0) + pts.max(0))
    s = np.linalg.norm(pts - c, axis=1).max()
    u = (pts - c) / s
    n = len(pts)
    X = g.training_inputs_  # the sphere's positions are taken from the model, checked here
    np.testing.assert_allclose(X[:n], u, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(X[n], 0.0)
    np.testing.assert_allclose(np.linalg.norm(X[n + 1 :], axis=1), 2.0, rtol=1e-14)
    assert len(X) == n + 1 + 64
    y = np.r_[np.zeros(n), 1.0, -np.ones(64)]
    noise = np.r_[np.full(n, FIXED["noise_std"] ** 2), np.full(65, TOPOLOGY_NOISE**2)]
    return c, s, X, y, noise


def test_exact_gpis_with_fixed_hyperparameters_is_a_numpy_gp():
    """Exact GPIS = an independent float64 GP on the normalised problem, to 1e-8."""
    pts = small_object()
    g = GPIS(model="exact", train=False, topology="centre+sphere", hyperparameters=FIXED).fit(pts)
    c, s, X, y, noise = normalised_problem(g, pts)
    q = c + s * np.random.default_rng(3).uniform(-1.3, 1.3, (40, 3))
    uq = (q - c) / s
    K = kernel_matrix("matern52", X, X, FIXED) + np.diag(noise)
    Ks = kernel_matrix("matern52", X, uq, FIXED)
    mean = s * Ks.T @ np.linalg.solve(K, y)  # input units
    var = s**2 * (FIXED["sigma_f"] ** 2 - np.einsum("ij,ij->j", Ks, np.linalg.solve(K, Ks)))
    p = g.predict(q)
    assert isinstance(p, Prediction)
    np.testing.assert_allclose(p.mean, mean, rtol=1e-8, atol=1e-10 * s)
    np.testing.assert_allclose(p.var, var, rtol=1e-8, atol=1e-12 * s**2)
    sign, logdet = np.linalg.slogdet(K)
    lml = -0.5 * y @ np.linalg.solve(K, y) - 0.5 * logdet - 0.5 * len(y) * np.log(2 * np.pi)
    assert g.history_ == [pytest.approx(lml, rel=1e-10)] and sign > 0
    assert g.inducing_points_ is None


def test_sgpr_gpis_with_fixed_hyperparameters_is_a_numpy_sgpr():
    """SGPR GPIS = Titsias' predictive and bound in float64 NumPy, same Z, to 1e-8."""
    pts = small_object()
    g = GPIS(
        model="sgpr",
        num_inducing=30,
        train=False,
        topology="centre+sphere",
        hyperparameters=FIXED,
    ).fit(pts)
    c, s, X, y, noise = normalised_problem(g, pts)
    Z = (g.inducing_points_ - c) / s
    assert Z.shape == (30, 3)
    q = c + s * np.random.default_rng(4).uniform(-1.3, 1.3, (40, 3))
    uq = (q - c) / s
    Kmm = kernel_matrix("matern52", Z, Z, FIXED)
    Kmn = kernel_matrix("matern52", Z, X, FIXED)
    Kmq = kernel_matrix("matern52", Z, uq, FIXED)
    Sigma = np.linalg.inv(Kmm + (Kmn / noise) @ Kmn.T)  # (Kmm + Kmn Λ⁻¹ Knm)⁻¹
    mean = s * Kmq.T @ Sigma @ (Kmn / noise) @ y
    var = s**2 * (
        FIXED["sigma_f"] ** 2
        - np.einsum("ij,ij->j", Kmq, np.linalg.solve(Kmm, Kmq))
        + np.einsum("ij,ij->j", Kmq, Sigma @ Kmq)
    )
    p = g.predict(q)
    np.testing.assert_allclose(p.mean, mean, rtol=1e-8, atol=1e-10 * s)
    np.testing.assert_allclose(p.var, var, rtol=1e-8, atol=1e-10 * s**2)
    # Collapsed bound: log N(y | 0, Qnn + Λ) - tr(Λ⁻¹ (Knn - Qnn)) / 2.
    C = Kmn.T @ np.linalg.solve(Kmm, Kmn) + np.diag(noise)
    sign, logdet = np.linalg.slogdet(C)
    trace = np.sum((FIXED["sigma_f"] ** 2 - np.diag(C - np.diag(noise))) / noise)
    bound = (
        -0.5 * y @ np.linalg.solve(C, y) - 0.5 * logdet - 0.5 * len(y) * np.log(2 * np.pi)
    ) - 0.5 * trace
    assert sign > 0 and g.history_ == [pytest.approx(bound, rel=1e-9)]


def normal_cdf(z):
    """Φ by math.erfc (accurate in both tails), independent of scipy.special.ndtr."""
    from math import erfc, sqrt

    return np.array([0.5 * erfc(-v / sqrt(2)) for v in z])


def test_sign_convention_is_positive_inside():
    pts, _ = sphere_points(400, seed=2)
    g = GPIS(num_inducing=60, seed=0).fit(pts)
    mean, var = g.predict([[0, 0, 0], [0, 0, 1.6]])
    assert mean[0] > 0 > mean[1]
    p = g.occupancy([[0, 0, 0], [0, 0, 1.6]])
    assert p[0] > 0.5 > p[1]
    np.testing.assert_allclose(p, normal_cdf(mean / np.sqrt(var)), rtol=1e-12)
    grid = g.grid(resolution=0.2)
    centre = np.argmin(np.linalg.norm(grid.xyz, axis=1))
    assert grid.mean[centre] > 0 and grid.occupancy[centre] > 0.5
    # Faces face outwards: the signed volume of the closed mesh is positive (4/3 π).
    v, f, _ = g.mesh()
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    volume = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6
    assert volume == pytest.approx(4 / 3 * np.pi, rel=0.05)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"hyperparameters": {"lengthscale": 0.3}}, r"lengthscale.*accepted keys.*ell_m"),
        ({"hyperparameters": {"sigma": 1.0}}, r"'sigma'.*`hyperparameters`.*accepted keys"),
        ({"bounds": {"lengthscale": (0.1, 1.0)}}, r"`bounds`.*accepted keys.*ell_m"),
        ({"bounds": {"ell_s": (0.1, 1.0)}}, r"'ell_s'.*accepted keys"),
        ({"kernel": "thinplate", "hyperparameters": {"ell_m": 0.3}}, "thin-plate radius"),
        ({"hyperparameters": {"ell_m": -1.0}}, r"ell_m.*positive"),
        ({"bounds": {"ell_m": (1.0, 0.1)}}, "0 < low < high"),
        ({"hyperparameters": [("ell_m", 0.3)]}, "must be a dict"),
    ],
)
def test_unknown_or_bad_hyperparameters_are_refused(kwargs, match, monkeypatch):
    def no_work(*args, **kw):
        raise AssertionError("validation must come before any work")

    monkeypatch.setattr("gpmap3d.gpis.model.training_set", no_work)
    with pytest.raises(InputError, match=match):
        GPIS(num_inducing=20, **kwargs).fit(sphere_points(100)[0])


def test_ell_m_is_honoured():
    pts, _ = sphere_points(300, seed=3)
    fixed = GPIS(num_inducing=40, train=False, hyperparameters={"ell_m": 0.05}).fit(pts)
    assert fixed.hyperparameters_normalised_["ell_m"] == 0.05
    assert fixed._state.theta["ell_m"].item() == 0.05
    default = GPIS(num_inducing=40, train=False).fit(pts)
    # The default: 0.5, or twice the inducing inputs' spacing when they are few.
    z = default.normalisation_.forward(default.inducing_points_)
    nn = np.sort(np.linalg.norm(z[:, None] - z[None], axis=2), axis=1)[:, 1]
    expected = max(0.5, 2 * float(np.median(nn)))
    assert default.hyperparameters_normalised_["ell_m"] == pytest.approx(expected, rel=1e-9)
    assert fixed.history_[0] != pytest.approx(default.history_[0], rel=1e-3)
    # As a starting value: the first point of the optimisation is the fixed model.
    start = GPIS(num_inducing=40, maxiter=2, train=True, hyperparameters={"ell_m": 0.05})
    with pytest.warns(ConvergenceWarning):
        start.fit(pts)
    assert start.history_[0] == pytest.approx(fixed.history_[0], rel=1e-12)


def test_hyperparameters_are_reported_in_input_units():
    pts, _ = sphere_points(300, seed=4)
    a = GPIS(num_inducing=40, seed=0).fit(pts)
    b = GPIS(num_inducing=40, seed=0).fit(10.0 * pts)
    s = a.normalisation_.scale
    for k in ("sigma_f", "ell_m", "topology_noise_std"):
        assert b.hyperparameters_[k] == pytest.approx(10 * a.hyperparameters_[k], rel=1e-5)
        assert a.hyperparameters_[k] == pytest.approx(s * a.hyperparameters_normalised_[k])
    noise = a.hyperparameters_["noise_std"]["points"]
    assert b.hyperparameters_["noise_std"]["points"] == pytest.approx(10 * noise, rel=1e-5)
    # Far from the data the variance is the prior, (sigma_f in input units)².
    far = b.predict([[0.0, 0.0, 1e4]]).var[0]
    assert far == pytest.approx(b.hyperparameters_["sigma_f"] ** 2, rel=1e-9)
    assert b.prior_variance == pytest.approx(far, rel=1e-9)
    t = GPIS(kernel="thinplate", num_inducing=40, seed=0).fit(pts)
    assert "ell_m" not in t.hyperparameters_
    assert t.hyperparameters_["ell_s"] == pytest.approx(t.kernel_.radius * t.normalisation_.scale)


def test_mesh_variance_threshold_and_level():
    pts, _ = sphere_points(400, seed=5)
    g = GPIS(num_inducing=60, seed=0).fit(pts)
    # min(ratio × prior, (1.5 default cells)²), by hand from the fitted object.
    longest = float((pts.max(axis=0) - pts.min(axis=0)).max())
    want = min(
        config.settings.surface_variance_ratio * g.hyperparameters_["sigma_f"] ** 2,
        (1.5 * longest / 64.0) ** 2,
    )
    assert g.surface_variance() == pytest.approx(want)
    full = g.mesh(variance_threshold=None)
    auto = g.mesh()  # the default
    # "auto": that, or 3 × the vertices' median std if larger, at most 0.1 × the prior.
    cap = config.settings.surface_variance_ratio * g.hyperparameters_["sigma_f"] ** 2
    by_hand = min(cap, max(want, 9.0 * float(np.median(full.vertex_variance))))
    explicit = g.mesh(variance_threshold=by_hand)
    np.testing.assert_array_equal(auto.faces, explicit.faces)
    assert 0 < len(auto.faces) <= len(full.faces)
    cut = np.quantile(full.vertex_variance, 0.5)
    some = g.mesh(variance_threshold=cut)
    assert len(some.faces) < len(full.faces) and some.vertex_variance.max() <= 1.5 * cut
    # The level set at +0.1 lies inside: the normal-offset targets make |∇f| about 1.
    r0 = np.median(np.linalg.norm(full.vertices, axis=1))
    r1 = np.median(np.linalg.norm(g.mesh(level=0.1).vertices, axis=1))
    assert r1 == pytest.approx(r0 - 0.1, abs=0.02)
    with pytest.raises(InputError, match="variance_threshold"):
        g.mesh(variance_threshold="automatic")


def test_sensor_labels_get_their_own_noise():
    rng = np.random.default_rng(5)
    d = rng.normal(size=(1200, 3))
    u = d / np.linalg.norm(d, axis=1, keepdims=True)
    labels = np.where(np.arange(1200) < 900, "visual", "tactile")
    noise = np.where(labels == "visual", 0.02, 0.002)
    pts = u + noise[:, None] * rng.normal(size=(1200, 3))
    g = GPIS(num_inducing=150, train=True, seed=0).fit(pts, normals=u, labels=labels)
    n = g.hyperparameters_["noise_std"]
    assert set(n) == {"visual", "tactile"} and n["visual"] > 3 * n["tactile"]


def test_options_and_reproducibility():
    pts, _ = sphere_points(400)
    a = GPIS(num_inducing=40, inducing_init="fps", seed=1).fit(pts)
    b = GPIS(num_inducing=40, inducing_init="fps", seed=1).fit(pts)
    assert a.hyperparameters_ == b.hyperparameters_
    z = GPIS(num_inducing=30, optimize_inducing=True, train=True, maxiter=15, seed=0)
    with pytest.warns(ConvergenceWarning):  # 15 iterations do not converge
        z.fit(pts)
    assert not np.allclose(
        z.inducing_points_, GPIS(num_inducing=30, train=False).fit(pts).inducing_points_
    )
    for kernel in ("se", "thinplate"):
        g = GPIS(kernel=kernel, num_inducing=40, seed=0, topology="centre+sphere").fit(pts)
        assert g.predict([[0, 0, 0]]).mean[0] > 0
    grid = a.grid(resolution=0.1)
    assert grid.xyz.shape == (len(grid.mean), 3) and np.all(
        (grid.occupancy >= 0) & (grid.occupancy <= 1)
    )
    assert np.prod(grid.shape) == len(grid.mean)


def test_estimated_normals_point_outwards():
    pts, u = sphere_points(1000, noise=0.005)
    n = estimate_normals(pts)
    assert np.mean((n * u).sum(1) > 0.9) > 0.99
    import trimesh

    box = trimesh.creation.box(extents=(2, 1, 0.5))
    p, f = trimesh.sample.sample_surface(box, 1500, seed=0)
    cos = (estimate_normals(p) * box.face_normals[f]).sum(1)
    # Orientation is what matters; at the edges PCA blends the two faces' directions.
    assert np.mean(cos > 0) > 0.99 and np.median(cos) > 0.99


def test_viewpoints_orient_a_single_view():
    """One noisy view of a cylinder (generated benchmark, seed 16, object 6: 800 points,
    1% noise): seen from one side, the open shell is also seen whole from its hollow side,
    and the guessed viewpoints turn 31% of the normals inwards (0.1% with the camera's
    position); with it GPIS closes the object where it was seen."""
    from scipy.spatial import cKDTree

    from gpmap3d.datasets.shapes import benchmark_objects, benchmark_scans

    _, _, pts, cond, eyes = benchmark_scans(4, 16)[6]
    mesh = benchmark_objects(4, 16)[6][2]
    assert cond.views == 1
    dense, face = trimesh.sample.sample_surface(mesh, 100_000, seed=0)
    true = mesh.face_normals[face][cKDTree(dense).query(pts)[1]]

    def wrong(n):
        return float(np.mean(np.einsum("ij,ij->i", n, true) < 0))

    assert wrong(estimate_normals(pts, viewpoints=eyes)) < 0.01 < 0.2 < wrong(estimate_normals(pts))
    diag = float(np.linalg.norm(mesh.extents))
    m = {}
    for tag, vp in (("camera", eyes), ("bare", None)):
        g = GPIS(num_inducing=300, seed=16).fit(pts, viewpoints=vp)
        m[tag] = g.mesh(g.default_resolution(), variance_threshold=None)
    # Where seen (vertices near the data), the mesh lies on the cylinder.
    err = {}
    for tag, mm in m.items():
        seen = cKDTree(pts).query(mm.vertices)[0] < 0.02 * diag
        d = ev.point_mesh_distance(mm.vertices[seen], mesh.vertices, mesh.faces)
        err[tag] = float(np.quantile(d, 0.9)) / diag
    print(err)
    assert err["camera"] < 0.02 and err["bare"] > 1.5 * err["camera"]


@pytest.mark.parametrize(
    ("viewpoints", "normals", "match"),
    [
        (np.zeros(2), None, "shape"),
        (np.full(3, np.nan), None, "finite"),
        ("first point", None, "at its viewpoint"),
        (np.full(3, 5.0), "given", "not both"),
    ],
)
def test_bad_viewpoints_are_refused(viewpoints, normals, match):
    pts, u = sphere_points(100)
    if isinstance(viewpoints, str):
        viewpoints = np.full_like(pts, 5.0)
        viewpoints[0] = pts[0]
    with pytest.raises(InputError, match=match):
        GPIS(num_inducing=20).fit(pts, u if normals else None, viewpoints=viewpoints)


@pytest.mark.parametrize(
    ("kwargs", "points", "match"),
    [
        ({"num_inducing": 300}, sphere_points(100)[0], "fewer object points"),
        ({}, np.tile([[1.0, 2.0, 3.0]], (50, 1)), "identical"),
        ({}, np.c_[np.random.default_rng(0).normal(size=(50, 2)), np.zeros(50)], "coplanar"),
        ({}, np.array([[1.0, 2.0, np.nan]] * 10), "NaN"),
        ({"kernel": "thinplate"}, np.array([[0.0, 0.0, 0.0]]), "at least 4 points"),
        ({"kernel": "bogus"}, sphere_points(100)[0], "kernel"),
        ({"topology": "centre+blob"}, sphere_points(100)[0], "unknown topology"),
        ({"topology": "normals"}, sphere_points(100)[0], "needs normals"),
        ({"model": "variational"}, sphere_points(100)[0], "model"),
    ],
)
def test_bad_input_is_refused_before_work(kwargs, points, match):
    with pytest.raises(InputError, match=match):
        GPIS(**{"num_inducing": 20, **kwargs}).fit(points)


def test_grid_too_large_and_not_fitted():
    g = GPIS(num_inducing=20, seed=0)
    with pytest.raises(NotFittedError):
        g.predict([[0, 0, 0]])
    g.fit(sphere_points(200)[0])
    with config.override(max_grid_bytes=2**20), pytest.raises(InputError, match=r"GiB.*coarser"):
        g.mesh(resolution=0.001)
    with pytest.raises(InputError, match="labels"):
        GPIS(num_inducing=20).fit(sphere_points(200)[0], labels=["a"] * 3)
    with pytest.raises(InputError, match="zero length"):
        GPIS(num_inducing=20).fit(sphere_points(200)[0], normals=np.zeros((200, 3)))
