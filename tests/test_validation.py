"""Input validation (issue 17, item 6): the validators of :mod:`gpmap3d._validation` and
the cases of the map and GPIS that must raise :class:`InputError` instead of a raw error
or a silent NaN."""

import math
import warnings
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import torch

from gpmap3d import GPMap, InputError
from gpmap3d._validation import (
    MAX_COORDINATE,
    as_origins,
    check_bounded,
    check_device,
    check_executor,
    check_finite,
    check_output_dir,
    check_output_file,
)
from gpmap3d.exceptions import ConvergenceWarning

from .conftest import BS, HP, RES

# ----------------------------------------------------------------------- validators


@pytest.mark.parametrize(
    "value", [0, -3, 2.5, np.float32(1.5), np.int64(-2), np.array(4.0), torch.tensor(-1.25)]
)
def test_check_finite_accepts_real_numbers_of_any_sign(value):
    assert check_finite(value, "x") == float(value)


@pytest.mark.parametrize(
    ("value", "match"),
    [
        (math.nan, "finite"),
        (-math.inf, "finite"),
        (np.float64("nan"), "finite"),
        ("0.5", "real number"),
        ("x", "real number"),
        (None, "real number"),
        (True, "real number"),
        (1 + 2j, "real number"),
        (np.array([1.0]), "real number"),
        ([1.0], "real number"),
    ],
)
def test_check_finite_refuses(value, match):
    with pytest.raises(InputError, match=rf"`beta` must be a (finite|real) .*{match}|{match}"):
        check_finite(value, "beta")


def test_check_device():
    assert check_device("cpu") == torch.device("cpu")
    assert check_device(torch.device("cpu")) == torch.device("cpu")
    for bad in ("mps", "meta", "xla", "gpu7", "", None, 1.5, True):
        with pytest.raises(InputError, match="device"):
            check_device(bad)
    if torch.cuda.is_available():
        assert check_device("cuda").type == "cuda"
        n = torch.cuda.device_count()
        with pytest.raises(InputError, match=f"{n} CUDA device"):
            check_device(f"cuda:{n}")
    else:
        with pytest.raises(InputError, match="no CUDA device"):
            check_device("cuda")
        with pytest.raises(InputError, match="no CUDA device"):
            check_device(0)


def test_check_executor():
    assert check_executor(None) is None
    assert check_executor("tcp://host:8786") == "tcp://host:8786"
    with ThreadPoolExecutor(1) as pool:
        with pytest.raises(InputError, match=r"dask\.distributed\.Client"):
            check_executor(pool)
    for bad in (42, object(), [1]):
        with pytest.raises(InputError, match="executor"):
            check_executor(bad)


def test_check_bounded_names_the_first_row():
    a = np.array([[0.0, 1, 2], [3, -2e12, 1], [4e12, 0, 0]])
    with pytest.raises(InputError, match=r"row 1 .*1e\+12 m .*\(2 such rows\)"):
        check_bounded(a, "origin", 1e12, "m")
    assert check_bounded(a[:1], "origin", 1e12) is not None


def test_as_origins_refuses_far_origins():
    """1e300 m: squared distances overflow, every ray direction is 0 and the virtual
    points collapse onto the hits; anything beyond MAX_COORDINATE is refused."""
    np.testing.assert_array_equal(as_origins([MAX_COORDINATE, 0, 0], 2)[:, 0], MAX_COORDINATE)
    for far in (1e300, 2 * MAX_COORDINATE, -1e13):
        with pytest.raises(InputError, match="origin"):
            as_origins([0.0, far, 0.0], 2)


def test_check_output_dir(tmp_path):
    assert check_output_dir(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"
    assert check_output_dir(tmp_path) == tmp_path
    f = tmp_path / "f"
    f.write_text("")
    with pytest.raises(InputError, match="exists and is not a directory"):
        check_output_dir(f, "--out")
    with pytest.raises(InputError, match=r"lies under .* which is not a directory"):
        check_output_dir(f / "a" / "b", "--out")
    dangling = tmp_path / "dangling"
    dangling.symlink_to(tmp_path / "nowhere")
    with pytest.raises(InputError, match="not a directory"):
        check_output_dir(dangling)


def test_check_output_file(tmp_path):
    p = tmp_path / "a.txt"
    assert check_output_file(p) == p  # absent: fine
    p.write_text("")
    assert check_output_file(p) == p
    link = tmp_path / "link"
    link.symlink_to(p)
    assert check_output_file(link) == p  # the file a write replaces
    with pytest.raises(InputError, match="is a directory"):
        check_output_file(tmp_path)
    with pytest.raises(InputError, match="does not exist"):
        check_output_file(tmp_path / "no" / "a.txt")
    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    with pytest.raises(InputError):
        check_output_file(loop)


# ----------------------------------------------------------------------- the map


def test_far_origin_is_refused_and_the_map_unchanged(small_scans):
    m = GPMap(RES, BS, hyperparameters=HP)
    points, _ = small_scans[0]
    with pytest.raises(InputError, match="origin"):
        m.update(points, [1e300, 0.0, 0.0])
    assert m.n_blocks == 0 and m.n_updates == 0


def test_executor_must_be_a_dask_client_or_an_address():
    """A ThreadPoolExecutor has ``submit`` but not the cluster methods the map uses; it
    was accepted and failed at the first update."""
    with ThreadPoolExecutor(1) as pool:
        with pytest.raises(InputError, match=r"dask\.distributed\.Client"):
            GPMap(executor=pool)


# These need GPMap's constructor to call the validators (the lead wires them in gpmap.py;
# hyperparameters.Hyperparameters.from_any calls check_finite).


@pytest.mark.parametrize("beta", [math.nan, math.inf, "x", None])
def test_occupancy_beta_must_be_a_finite_number(beta):
    if beta is None:  # None means the default
        assert math.isfinite(GPMap(occupancy_beta=None).occupancy_beta)
        return
    with pytest.raises(InputError, match="occupancy_beta"):
        GPMap(occupancy_beta=beta)


@pytest.mark.parametrize("alpha", [math.nan, "x", -1.0, 0.0])
def test_occupancy_alpha_must_be_a_positive_number(alpha):
    with pytest.raises(InputError, match="occupancy_alpha"):
        GPMap(occupancy_alpha=alpha)


@pytest.mark.parametrize("value", ["abc", None, "0.1", [0.1], math.nan, -1.0])
def test_hyperparameter_values_must_be_positive_numbers(value):
    with pytest.raises(InputError, match="sigma_f"):
        GPMap(hyperparameters={"sigma_f": value})


@pytest.mark.parametrize("device", ["mps", "meta", "xla", "cuda:99", 3.5])
def test_unsupported_devices_are_refused_by_the_constructor(device):
    with pytest.raises(InputError, match="device"):
        GPMap(device=device)


def test_load_refuses_an_unsupported_device(tmp_path, small_scans):
    m = GPMap(RES, BS, hyperparameters=HP, max_points_per_gp=60)
    m.update(small_scans[0][0][:20], small_scans[0][1])
    path = m.save(tmp_path / "m.gpmap")
    with pytest.raises(InputError, match="device"):
        GPMap.load(path, device="meta")


# ----------------------------------------------------------------------- GPIS


@pytest.fixture(scope="module")
def sphere_gpis():
    from gpmap3d.gpis import GPIS

    rng = np.random.default_rng(0)
    p = rng.normal(size=(60, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    with warnings.catch_warnings():  # a few iterations are enough here
        warnings.simplefilter("ignore", ConvergenceWarning)
        return GPIS(model="exact", maxiter=3).fit(p)


def test_gpis_far_queries_are_refused_not_nan(sphere_gpis):
    """At |x| ≥ 1e155 squared distances overflow and the prediction was NaN, silently."""
    for x in (1e155, 1e300, -1e16):
        with pytest.raises(InputError, match="xyz"):
            sphere_gpis.predict([[0.0, 0.0, 0.0], [x, 0.0, 0.0]])


def test_gpis_far_but_valid_queries_give_the_prior(sphere_gpis):
    """Within the bound, far from the object, the posterior is the prior: mean 0 and
    variance k(x, x) (the bound does not cut valid queries)."""
    pred = sphere_gpis.predict([[1e3, 0, 0], [0, -1e10, 0], [0, 0, 1e14]])
    np.testing.assert_allclose(pred.var, sphere_gpis.prior_variance, rtol=1e-12)
    np.testing.assert_allclose(pred.mean, 0.0, atol=1e-12)
