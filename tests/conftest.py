import numpy as np
import pytest

from gpmap3d.datasets import synthetic

# Well-conditioned hyperparameters for exact comparisons at a 4 mm / 2 cm lattice.
HP = dict(sigma_f=0.1, ell_m=0.04, ell_s=0.06, noise_std=5e-4)
RES, BS = 0.004, 0.02


@pytest.fixture(scope="session")
def scene():
    return synthetic.demo_scene()


@pytest.fixture(scope="session")
def small_scans(scene):
    """Three sparse noisy scans of the demo scene (a few hundred hits each)."""
    return synthetic.demo_scans(scene, n_scans=3, n_rays=(24, 24), noise_std=2e-4, seed=1)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


SHARED_DATA = __import__("pathlib").Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.fixture(scope="session")
def bunny_dir():
    d = SHARED_DATA / "stanford_bunny"
    if not (d / "data" / "bun.conf").is_file():
        pytest.skip(f"the Stanford Bunny data is not at {d} (../shared/data beside the repository)")
    return d
