"""The viewer page in a real browser: headless Chromium loads it from disk (file://).

Checked: no console error or uncaught exception, the canvas is drawn (pixels other
than the background in the middle of the view), and moving the variance slider
changes what is drawn (two screenshots differ, and the page draws exactly the faces
and cells whose variance is below the threshold, counted here in Python from the
page's own data).

The screenshots are kept in ``$GPMAP3D_ARTEFACTS`` (default: a pytest temporary
folder). Without Chromium (Debian: ``apt-get install chromium``) these tests skip,
unless ``GPMAP3D_REQUIRE_BROWSER=1``: then they fail.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from gpmap3d import GPMap
from gpmap3d.datasets import synthetic
from gpmap3d.gpis import GPIS
from gpmap3d.viewer import read_page_data, write_html
from gpmap3d.viewer.browser import capture, find_chromium
from gpmap3d.viewer.page import BACKGROUND
from gpmap3d.viewer.screenshot import screenshot

SIZE = (960, 600)
#: Slider positions (of 0-1000) set in turn after the first screenshot.
SLIDERS = (300, 0)
BG = np.array([int(BACKGROUND[i : i + 2], 16) for i in (1, 3, 5)])


@pytest.fixture(scope="module")
def chromium():
    exe = find_chromium()
    if exe is None:
        reason = (
            "no Chromium to run the viewer in (apt-get install chromium, or set "
            "GPMAP3D_CHROMIUM); GPMAP3D_REQUIRE_BROWSER=1 makes this a failure"
        )
        if os.environ.get("GPMAP3D_REQUIRE_BROWSER") == "1":
            pytest.fail(reason)
        pytest.skip(reason)
    return exe


@pytest.fixture(scope="module")
def artefacts(tmp_path_factory) -> Path:
    folder = os.environ.get("GPMAP3D_ARTEFACTS")
    path = Path(folder) if folder else tmp_path_factory.mktemp("viewer_artefacts")
    path.mkdir(parents=True, exist_ok=True)
    return path


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    """A small map of the demo scene (1 cm cells, 3 scans), GPMap defaults otherwise."""
    m = GPMap(resolution=0.01, block_size=0.05)
    for points, origin in synthetic.demo_scans(n_scans=3, n_rays=(30, 30), seed=2):
        m.update(points, origin)
    return write_html(m, tmp_path_factory.mktemp("browser") / "map.html")


@pytest.fixture(scope="module")
def seen(chromium, page, artefacts):
    """The page as loaded, then at each slider position: one browser session."""
    cap = capture(page, sliders=SLIDERS, width=SIZE[0], height=SIZE[1], executable=chromium)
    for name, png in zip(
        ["loaded", *(f"slider_{s}" for s in SLIDERS)], cap.screenshots, strict=True
    ):
        (artefacts / f"viewer_{name}.png").write_bytes(png)
    return cap


def pixels(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def middle(a: np.ndarray) -> np.ndarray:
    """The middle of the view (the panels sit at its sides)."""
    h, w = a.shape[:2]
    return a[h // 4 : 3 * h // 4, 3 * w // 10 : 7 * w // 10]


def test_no_console_errors(seen):
    assert seen.errors == [], seen.messages


def test_the_canvas_is_drawn(seen):
    img = pixels(seen.screenshots[0])
    assert img.shape == (SIZE[1], SIZE[0], 3)
    # The background is the page's clear colour (the most common one) ...
    packed = (img[..., 0] << 16 | img[..., 1] << 8 | img[..., 2]).ravel()
    common = np.bincount(packed).argmax()
    assert [common >> 16, (common >> 8) & 255, common & 255] == BG.tolist()
    # ... and the middle of the view is not all background: the map is drawn.
    drawn = (middle(img) != BG).any(axis=-1).mean()
    assert drawn > 0.02, f"only {drawn:.2%} of the middle of the view is drawn"


def test_the_slider_changes_what_is_drawn(seen, page):
    meta, a = read_page_data(page)
    first, *after = seen.screenshots
    for shot in after:
        changed = (middle(pixels(shot)) != middle(pixels(first))).any(axis=-1).mean()
        assert changed > 0.005, f"the slider changed only {changed:.2%} of the view"
    # Loaded: no threshold, everything drawn.
    assert seen.thresholds[0] is None
    assert seen.drawn[0]["faces"] == len(a["faces"]) and seen.drawn[0]["cells"] == len(a["cells"])
    # Each position: the log-scale threshold, and exactly what lies below it is drawn.
    lo, hi = np.log10(meta["variance_range"])
    # In float64, as the page compares (numpy would round t to float32).
    face_var = a["vertex_variance"][a["faces"]].max(axis=1).astype(np.float64)
    cell_var = a["cell_variance"].astype(np.float64)
    for s, t, drawn in zip(SLIDERS, seen.thresholds[1:], seen.drawn[1:], strict=True):
        np.testing.assert_allclose(t, 10 ** (lo + (hi - lo) * s / 1000), rtol=1e-12)
        assert drawn["faces"] == np.count_nonzero(face_var <= t) < len(a["faces"])
        assert drawn["cells"] == np.count_nonzero(cell_var <= t) < len(a["cells"])
    assert seen.drawn[1]["faces"] > 0  # the middle position keeps the best-known part
    assert seen.drawn[2]["cells"] >= 1  # position 0 keeps the least uncertain item


def test_gpis_page_and_screenshot_script(chromium, artefacts, tmp_path):
    """A GPIS page draws without errors; :func:`screenshot` (the README picture's
    path) writes the PNG."""
    d = np.random.default_rng(0).normal(size=(400, 3))
    g = GPIS(num_inducing=60, seed=0).fit(0.1 * d / np.linalg.norm(d, axis=1, keepdims=True))
    out = artefacts / "viewer_gpis.png"
    cap = screenshot(g, out, width=SIZE[0], height=SIZE[1], executable=chromium)
    assert cap.errors == []
    img = pixels(out.read_bytes())
    assert (middle(img) != BG).any(axis=-1).mean() > 0.02
    assert cap.drawn[0]["nOrigins"] == 0 and cap.drawn[0]["faces"] > 0
