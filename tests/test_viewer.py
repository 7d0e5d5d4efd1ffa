"""The web viewer page (gpmap3d.viewer): structure, embedded data, budgets, files, CLI.

The browser itself is exercised in tests/test_viewer_browser.py; here the page is read
back in Python (:func:`read_page_data`) and compared with the map it was written from.
"""

from __future__ import annotations

import os
import re
import threading
import urllib.error
import urllib.request

import numpy as np
import pytest
from skimage.measure import marching_cubes

from gpmap3d import GPMap, InputError, NotFittedError
from gpmap3d.cli import main
from gpmap3d.cli import view as view_cli
from gpmap3d.datasets import synthetic
from gpmap3d.exceptions import MissingDependencyError
from gpmap3d.gpis import GPIS
from gpmap3d.types import Mesh
from gpmap3d.viewer import ViewerMixin, decimate_mesh, read_page_data, subsample, write_html
from gpmap3d.viewer.browser import Browser
from gpmap3d.viewer.scene import GPIS_CELL_FACTOR
from gpmap3d.viewer.serve import PageServer


@pytest.fixture(scope="module")
def small_map():
    """Three coarse scans of the demo scene (1 cm cells): a second to build."""
    m = GPMap(resolution=0.01, block_size=0.05)
    for points, origin in synthetic.demo_scans(n_scans=3, n_rays=(30, 30), seed=2):
        m.update(points, origin)
    return m


@pytest.fixture(scope="module")
def page(small_map, tmp_path_factory):
    return write_html(small_map, tmp_path_factory.mktemp("viewer") / "map.html")


@pytest.fixture(scope="module")
def sphere_gpis():
    d = np.random.default_rng(0).normal(size=(400, 3))
    return GPIS(num_inducing=60, seed=0).fit(0.1 * d / np.linalg.norm(d, axis=1, keepdims=True))


def rows(a) -> np.ndarray:
    """Rows in lexicographic order (to compare arrays whose rows the page reordered)."""
    a = np.asarray(a)
    return a[np.lexsort(a.T[::-1])]


# ---------------------------------------------------------------------------- page
def test_page_is_one_offline_file(page):
    text = page.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>")
    # Nothing fetched: no external scripts, styles, images or frames.
    assert not re.search(r"<(script|link|img|iframe)[^>]*\s(src|href)=", text)
    assert "import(" not in text.split('id="gpmap-data"')[0]
    # three.js and OrbitControls inlined, with the licence; the viewer's parts present.
    assert "Copyright 2010-2022 Three.js Authors" in text and "class OrbitControls" in text
    assert "Permission is hereby granted, free of charge" in text
    for element in ('id="view"', 'id="threshold" type="range"', 'id="colourbar"', 'id="params"'):
        assert element in text
    assert "σ = √variance" in text and "m²" in text  # the colour bar says its units


def test_title_is_escaped(small_map, tmp_path):
    path = write_html(small_map, tmp_path / "t.html", title="<script>alert(1)</script>")
    text = path.read_text(encoding="utf-8")
    assert "<title>&lt;script&gt;alert(1)&lt;/script&gt;</title>" in text
    meta, _ = read_page_data(path)
    assert meta["title"] == "<script>alert(1)</script>"  # as data, shown as text by the page
    assert "<script>alert(1)" not in text


def test_page_data_round_trips_the_map(small_map, page):
    meta, a = read_page_data(page)
    offset = np.asarray(meta["offset"])
    mesh = small_map.mesh()
    assert meta["kind"] == "GPMap" and meta["unit"] == "m" and not meta["notes"]
    # Mesh: same vertices (float32 relative to the offset), same triangles, reordered.
    assert a["vertices"].dtype == np.float32 and a["faces"].dtype == np.uint32
    np.testing.assert_allclose(a["vertices"] + offset, mesh.vertices, rtol=0, atol=1e-7)
    np.testing.assert_array_equal(rows(a["faces"]), rows(mesh.faces))
    np.testing.assert_array_equal(a["vertex_variance"], mesh.vertex_variance.astype(np.float32))
    # Faces sorted by their largest vertex variance (the slider's prefix).
    key = a["vertex_variance"][a["faces"]].max(axis=1)
    assert np.all(np.diff(key) >= 0)
    # Cells: the occupied known cells, in increasing variance.
    cells, p = small_map.known_cells()
    occ = p > 0.5
    assert occ.sum() == len(a["cells"]) > 0
    np.testing.assert_allclose(rows(a["cells"] + offset), rows(cells.xyz[occ]), atol=1e-7)
    np.testing.assert_array_equal(a["cell_variance"], np.sort(cells.var[occ].astype(np.float32)))
    # Origins: the scans' origins, in scan order.
    origins = [o for _, o in synthetic.demo_scans(n_scans=3, n_rays=(30, 30), seed=2)]
    if hasattr(small_map, "scan_origins"):
        np.testing.assert_allclose(a["origins"] + offset, origins, atol=1e-7)
    # The ranges the colour bar and slider use.
    lo, hi = meta["variance_range"]
    allvar = np.concatenate([a["vertex_variance"], a["cell_variance"]])
    assert lo == allvar[allvar > 0].min() and hi == allvar.max()
    s1, s99 = np.percentile(np.sqrt(a["vertex_variance"].astype(np.float64)), [1, 99])
    np.testing.assert_allclose(meta["sigma_range"], [s1, s99])


def test_parameter_panel(small_map, page):
    meta, _ = read_page_data(page)
    p = meta["parameters"]
    assert p["blocks"] == small_map.n_blocks and p["scans"] == 3
    assert p["resolution (cell edge)"] == "0.01 m" and p["block size"] == "0.05 m"
    assert p["kernel"] == small_map.kernel.spec
    assert p["sigma_f"] == f"{small_map.hyperparameters['sigma_f']:.4g} m"


def test_budgets_decimate_with_a_note(small_map, tmp_path):
    n_faces = len(small_map.mesh().faces)
    path = write_html(small_map, tmp_path / "d.html", max_triangles=200, max_points=50)
    meta, a = read_page_data(path)
    assert 0 < len(a["faces"]) <= 200 < n_faces
    assert len(a["cells"]) == 50
    notes = " ".join(meta["notes"])
    assert f"of {n_faces:,} triangles (budget 200" in notes
    assert "random 50 of" in notes and "budget 50 points" in notes
    # Every face indexes a vertex of the page.
    assert a["faces"].max() < len(a["vertices"])


def _sphere_mesh(n: int = 64, r: float = 0.4):
    x = np.linspace(-0.5, 0.5, n)
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    v, f, _, _ = marching_cubes(np.sqrt(X**2 + Y**2 + Z**2) - r, 0.0, spacing=(x[1] - x[0],) * 3)
    v = v - 0.5
    return Mesh(v, f.astype(np.int64), (v[:, 2] + 1.0) ** 2 * 1e-4)


@pytest.mark.parametrize("budget", [500, 3000])
def test_decimation_honours_the_budget_and_keeps_the_shape(budget):
    mesh = _sphere_mesh()
    d = decimate_mesh(mesh, budget)
    f, v = d.mesh.faces, d.mesh.vertices
    assert d.decimated and d.n_faces_in == len(mesh.faces) > 5 * budget
    assert 0.5 * budget <= len(f) <= budget  # close to the budget, never over it
    # Clustered vertices stay within a cell diagonal of the true sphere (radius 0.4).
    assert np.abs(np.linalg.norm(v, axis=1) - 0.4).max() <= np.sqrt(3) * d.cell
    # Vertex variance: a mean of the merged vertices', so within the input's range.
    assert mesh.vertex_variance.min() <= d.mesh.vertex_variance.min()
    assert d.mesh.vertex_variance.max() <= mesh.vertex_variance.max()
    # A valid mesh: indices in range, no degenerate or repeated triangle.
    assert f.max() < len(v) and np.all((f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]))
    assert len(np.unique(np.sort(f, axis=1), axis=0)) == len(f)


def test_decimation_leaves_a_mesh_within_budget_alone():
    mesh = _sphere_mesh(16)
    d = decimate_mesh(mesh, len(mesh.faces))
    assert not d.decimated and d.mesh is mesh


def test_subsample():
    np.testing.assert_array_equal(subsample(5, 5), np.arange(5))
    k = subsample(1000, 100, seed=3)
    assert len(k) == len(np.unique(k)) == 100 and np.all(np.diff(k) > 0) and k.max() < 1000
    np.testing.assert_array_equal(k, subsample(1000, 100, seed=3))


# ---------------------------------------------------------------------------- GPIS
def test_gpis_page(sphere_gpis, tmp_path):
    path = sphere_gpis.to_html(tmp_path / "g.html")  # the mixin method
    meta, a = read_page_data(path)
    mesh = sphere_gpis.mesh()
    assert meta["kind"] == "GPIS" and len(a["origins"]) == 0
    np.testing.assert_allclose(rows(a["vertices"] + meta["offset"]), rows(mesh.vertices), atol=1e-7)
    np.testing.assert_array_equal(rows(a["faces"]), rows(mesh.faces))
    grid = sphere_gpis.grid(GPIS_CELL_FACTOR * sphere_gpis.default_resolution())
    assert meta["cell_size"] == grid.resolution
    inside = grid.occupancy > 0.5
    assert len(a["cells"]) == inside.sum() > 0
    # Inside cells of a 0.1 m sphere lie within it (plus a cell).
    assert np.linalg.norm(a["cells"] + meta["offset"], axis=1).max() < 0.1 + grid.resolution
    assert meta["parameters"]["object points"] == 400


@pytest.mark.xfail(
    not hasattr(GPMap, "to_html"), reason="GPMap gets ViewerMixin from the lead", strict=True
)
def test_gpmap_to_html(small_map, tmp_path):
    assert small_map.to_html(tmp_path / "m.html") == tmp_path / "m.html"


def test_mixin_delegates_to_write_html(small_map, tmp_path):
    path = ViewerMixin.to_html(small_map, tmp_path / "m.html", max_points=7)
    assert len(read_page_data(path)[1]["cells"]) == 7


# ---------------------------------------------------------------------------- files
def test_write_is_atomic(small_map, tmp_path, monkeypatch):
    path = tmp_path / "map.html"
    path.write_text("old page")
    write_html(small_map, path)
    assert read_page_data(path)[0]["kind"] == "GPMap"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.html"]  # no temporary left
    before = path.read_bytes()

    def fail(self, *args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("pathlib.Path.write_text", fail)
    with pytest.raises(OSError, match="No space"):
        write_html(small_map, path, title="new")
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.html"]


def test_bad_input(small_map, sphere_gpis, tmp_path):
    with pytest.raises(InputError, match="GPMap or a fitted GPIS, got list"):
        write_html([1, 2], tmp_path / "x.html")
    with pytest.raises(NotFittedError, match="no data"):
        write_html(GPMap(resolution=0.01, block_size=0.05), tmp_path / "x.html")
    with pytest.raises(NotFittedError, match="not fitted"):
        write_html(GPIS(), tmp_path / "x.html")
    with pytest.raises(InputError, match="max_triangles"):
        write_html(small_map, tmp_path / "x.html", max_triangles=0)
    with pytest.raises(InputError, match="max_points"):
        write_html(small_map, tmp_path / "x.html", max_points=-1)
    with pytest.raises(InputError, match="title"):
        write_html(small_map, tmp_path / "x.html", title=3)
    # The path is checked before any work (an empty map would raise NotFittedError).
    with pytest.raises(InputError, match="director"):
        write_html(GPMap(resolution=0.01, block_size=0.05), tmp_path / "no" / "x.html")
    with pytest.raises(InputError, match="directory"):
        write_html(small_map, tmp_path)
    with pytest.raises(InputError, match="not a gpmap3d viewer page"):
        read_page_data("<html></html>")
    assert not list(tmp_path.glob("*.html"))


def test_no_chromium_is_a_clear_error():
    with pytest.raises(MissingDependencyError, match="apt-get install chromium"):
        Browser("/nonexistent/chromium")


# ---------------------------------------------------------------------------- serve, CLI
def _get(url: str) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=10) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, b""


def test_page_server(page):
    with PageServer(page).start() as server:
        assert server.url == f"http://127.0.0.1:{server.port}/map.html" and server.port > 0
        assert _get(server.url) == (200, page.read_bytes())
        assert _get(server.url.rsplit("/", 1)[0] + "/") == (200, page.read_bytes())
        assert _get(server.url.rsplit("/", 1)[0] + "/../etc/passwd")[0] == 404
        with pytest.raises(InputError, match="cannot serve"):
            PageServer(page, port=server.port)
    with pytest.raises(urllib.error.URLError):
        urllib.request.urlopen(server.url, timeout=2)
    with pytest.raises(InputError, match="no such page"):
        PageServer(page.with_name("missing.html"))


@pytest.fixture(scope="module")
def map_file(small_map, tmp_path_factory):
    return small_map.save(tmp_path_factory.mktemp("view_cli") / "site.gpmap")


def test_cli_view_writes_the_page(map_file, tmp_path, capsys):
    assert main(["view", str(map_file)]) == 0
    default = map_file.with_suffix(".html")
    assert capsys.readouterr().out.strip() == f"wrote {default}"
    out = tmp_path / "v.html"
    assert main(["view", str(map_file), "--out", str(out), "--max-points", "9"]) == 0
    meta, a = read_page_data(out)
    assert len(a["cells"]) == 9 and meta["title"] == "gpmap3d: v"
    _, a0 = read_page_data(default)
    np.testing.assert_array_equal(a["faces"], a0["faces"])


def test_cli_view_errors(map_file, tmp_path, capsys):
    assert main(["view", str(tmp_path / "missing.gpmap")]) == 2
    assert "no such map file" in capsys.readouterr().err
    assert main(["view", str(map_file), "--out", str(tmp_path / "no" / "v.html")]) == 2
    assert "--out" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["view", str(map_file), "--max-triangles", "0"])


@pytest.mark.parametrize("browser", [True, False])
def test_cli_view_serves_the_page(map_file, tmp_path, monkeypatch, capsys, browser):
    """--serve: the page over HTTP on a free port, and a browser opened on its URL."""
    opened, got = [], []

    def serve_then_stop(self):  # serve in a thread, GET the page, stop
        thread = threading.Thread(target=self._server.serve_forever)
        thread.start()
        try:
            got.append(_get(self.url))
        finally:
            self._server.shutdown()
            thread.join()

    monkeypatch.setattr(view_cli.PageServer, "serve_forever", serve_then_stop)
    monkeypatch.setattr(view_cli.webbrowser, "open", opened.append)
    out = tmp_path / "s.html"
    argv = ["view", str(map_file), "--out", str(out), "--serve"]
    assert main(argv + ([] if browser else ["--no-browser"])) == 0
    printed = capsys.readouterr().out
    url = re.search(r"at (http://127\.0\.0\.1:\d+/s\.html)", printed)[1]
    assert got == [(200, out.read_bytes())]
    assert opened == ([url] if browser else [])


def test_cli_view_serves_an_existing_page(page, monkeypatch, capsys):
    monkeypatch.setattr(view_cli.PageServer, "serve_forever", lambda self: None)
    assert main(["view", str(page), "--serve", "--no-browser"]) == 0
    assert f"serving {page}" in capsys.readouterr().out


def test_demo_writes_the_viewer(tmp_path, capsys):
    out = tmp_path / "demo"
    argv = ["demo", "--out", str(out), "--scans", "2", "--rays", "20", "--resolution", "0.01"]
    assert main([*argv, "--block-size", "0.05", "--no-progress", "--no-pictures"]) == 0
    assert f"viewer: {out / 'map.html'}" in capsys.readouterr().out
    meta, a = read_page_data(out / "map.html")
    assert meta["parameters"]["scans"] == 2 and len(a["faces"]) > 0
    assert os.path.getsize(out / "map.html") > 600_000  # three.js inlined


def test_decimation_falls_back_to_the_least_uncertain_triangles():
    """Tiny triangles 1 m apart: any clustering that merges enough vertices collapses
    them all, so the budget is met by keeping the lowest-variance triangles."""
    rng = np.random.default_rng(4)
    centres = np.repeat(np.arange(100.0)[:, None] * [1.0, 0.0, 0.0], 3, axis=0)
    v = centres + 1e-6 * rng.random((300, 3))
    var = np.repeat(rng.random(100), 3)
    d = decimate_mesh(Mesh(v, np.arange(300).reshape(100, 3), var), 10)
    assert d.decimated and len(d.mesh.faces) == 10
    kept = np.sort(d.mesh.faces[:, 0] // 3)
    np.testing.assert_array_equal(kept, np.sort(np.argsort(var[::3])[:10]))
