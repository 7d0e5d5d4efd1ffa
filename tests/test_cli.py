import importlib.metadata
import json
import runpy
import sys

import numpy as np
import pytest
import trimesh

from gpmap3d import GPMap
from gpmap3d.cli import main, parser
from gpmap3d.cli.options import map_params
from gpmap3d.cli.progress import Status
from gpmap3d.datasets import synthetic
from gpmap3d.io import read_occupancy, read_points


def assert_closed_around_each_shape(path):
    """The demo mesh has one watertight part per shape; returns |signed distance| per vertex."""
    scene = synthetic.demo_scene()
    mesh = trimesh.load(path, process=False)
    parts = [p for p in mesh.split(only_watertight=False) if len(p.faces) > 50]
    assert len(parts) == 3 and all(p.is_watertight for p in parts)
    assert sorted(int(np.bincount(scene.which(p.vertices)).argmax()) for p in parts) == [0, 1, 2]
    return np.abs(scene.signed_distance(mesh.vertices))


def assert_summary_error_matches_the_written_mesh(out, resolution):
    """The demo's ``mesh_error_m`` (vertex distances, scored in memory) against an
    independent score of ``mesh.ply`` read back: the analytic distance at 20,000 points
    sampled uniformly on its faces (trimesh). The two measure the same surface at different
    points, so they agree to a fraction of a cell: median within 0.1 resolution, 95th
    percentile within 0.5 resolution, maximum within 0.25 resolution (the largest
    differences measured on the three demos of this file: 0.03, 0.27 and 0.07 resolutions)."""
    summary = json.loads((out / "summary.json").read_text())["mesh_error_m"]
    mesh = trimesh.load(out / "mesh.ply", process=False)
    pts, _ = trimesh.sample.sample_surface(mesh, 20_000, seed=0)
    err = np.abs(synthetic.demo_scene().signed_distance(pts))
    assert summary["median"] == pytest.approx(np.median(err), abs=0.1 * resolution)
    assert summary["p95"] == pytest.approx(np.percentile(err, 95), abs=0.5 * resolution)
    assert summary["max"] == pytest.approx(err.max(), abs=0.25 * resolution)
    return summary


def test_version_and_config(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert "gpmap3d" in capsys.readouterr().out
    assert main(["config"]) == 0
    cfg = json.loads(capsys.readouterr().out)
    assert cfg["map"]["max_points_per_gp"] == 100 and "jitter_max" in cfg["settings"]


def test_console_script_and_python_m(monkeypatch, capsys):
    """``gpmap3d = "gpmap3d.cli:main"`` and ``python -m gpmap3d.cli`` reach the same main."""
    (script,) = importlib.metadata.entry_points(group="console_scripts", name="gpmap3d")
    assert script.load() is main
    monkeypatch.setattr(sys, "argv", ["gpmap3d", "config"])
    # Run it afresh even if another test imported it (runpy warns about a cached module).
    monkeypatch.delitem(sys.modules, "gpmap3d.cli.__main__", raising=False)
    with pytest.raises(SystemExit) as e:
        runpy.run_module("gpmap3d.cli", run_name="__main__")
    assert e.value.code == 0 and "jitter_max" in json.loads(capsys.readouterr().out)["settings"]


def test_parser_map_defaults_are_the_gpmap_defaults():
    """The map options default to GPMap's constructor, the demo's too."""
    # At another grid the hyperparameters follow it, as GPMap's do (the room example).
    a = parser().parse_args(
        ["map", "s.ply", "--resolution", "0.02", "--block-size", "0.2", "--out", "o"]
    )
    want = GPMap(resolution=0.02, block_size=0.2).hyperparameters
    assert GPMap(**map_params(a)).hyperparameters == want != GPMap().hyperparameters
    a = parser().parse_args(["map", "s.ply", "--sigma-f", "0.5", "--out", "o"])
    assert GPMap(**map_params(a)).hyperparameters["sigma_f"] == 0.5
    # The rays' counts are on by default, as in GPMap, and one flag turns them off.
    assert GPMap(**map_params(a)).ray_evidence is GPMap().ray_evidence is True
    a = parser().parse_args(["map", "s.ply", "--no-ray-evidence", "--out", "o"])
    assert GPMap(**map_params(a)).evidence is None
    ref = GPMap()
    assert ref.hyperparameters == {  # the README's table
        "sigma_f": 0.1078,
        "ell_m": 0.05894,
        "ell_s": 0.06704,
        "noise_std": 2.616e-4,
    }
    for argv, cap in ((["map", "s.ply"], ref.max_points_per_gp), (["demo"], ref.max_points_per_gp)):
        a = parser().parse_args([*argv, "--out", "o"])
        built = GPMap(**map_params(a))
        # gap and dtype None: the map's own defaults (half a cell; float32 for cell updates)
        got = (a.resolution, a.block_size, a.kernel, built.gap, a.update, a.fusion, a.chunking)
        got += (a.seed, a.device, str(built.dtype).removeprefix("torch."))
        want = (ref.resolution, ref.block_size, ref.kernel.spec, ref.gap, ref.update_mode)
        want += (ref.fusion, ref.chunking)
        want += (ref.seed, str(ref.device), str(ref.dtype).removeprefix("torch."))
        assert got == want, argv
        # Hyperparameters not given are left to the map (scaled to its grid).
        assert all(getattr(a, k) is None for k in ref.hyperparameters)
        assert a.max_points_per_gp == cap
        m = GPMap(**map_params(a))
        assert (m.hyperparameters, m.max_points_per_gp, m.kernel.spec) == (
            ref.hyperparameters,
            cap,
            ref.kernel.spec,
        )
    assert ref.max_points_per_gp == 100


def test_status_prints_timestamped_lines_when_disabled(capsys):
    with Status("x", enabled=False) as status:
        status("step one")
        status.note("kept")
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2 and lines[1] == "kept"
    assert lines[0].startswith("[") and lines[0].endswith(" s] step one")
    float(lines[0][1:].split(" s]")[0])  # the elapsed seconds


def test_small_demo_scores_its_mesh(tmp_path, capsys):
    """A fast demo (2 scans, 30² rays, 4 mm cells): files, printed lines and the mesh error."""
    out, res = tmp_path / "demo", 0.004
    argv = ["demo", "--out", str(out), "--scans", "2", "--rays", "30", "--resolution", str(res)]
    assert main([*argv, "--no-progress", "--no-pictures"]) == 0
    text = capsys.readouterr().out
    assert "scan 2/2:" in text and "seconds per scan" in text
    assert "mesh distance to the true surface" in text
    assert sorted(p.name for p in out.iterdir()) == [
        "map.gpmap",
        "map.html",
        "mesh.ply",
        "occupancy.npz",
        "summary.json",
    ]
    err = assert_summary_error_matches_the_written_mesh(out, res)
    # Two scans see the scene from two sides only; the mesh still lies within a few cells.
    assert err["median"] < 0.25 * res and err["p95"] < 1.5 * res and err["max"] < 3 * res


@pytest.mark.slow
def test_demo_writes_all_outputs_and_a_closed_accurate_mesh(tmp_path, capsys):
    out = tmp_path / "demo"
    rc = main(
        [
            "demo",
            "--out",
            str(out),
            # 60² rays: at 40² the mesh cut (field std ≤ 2 cells) opens holes where the
            # shapes' undersides are seen by few rays (measured); the demo uses 80².
            "--rays",
            "60",
            "--resolution",
            "0.004",
            "--max-points-per-gp",
            "100",
            "--no-progress",
            "--seed",
            "2",
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "blocks" in text and "seconds per scan" in text
    for f in ("mesh.ply", "occupancy.npz", "occupied.png", "mesh.png", "summary.json"):
        assert (out / f).stat().st_size > 0, f
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scans"] == 6 and summary["cells"] == summary["blocks"] * 125
    grid = read_occupancy(out / "occupancy.npz")
    assert len(grid["xyz"]) == summary["cells"] and ((grid["occupancy"] > 0.5).sum() > 0)
    err = assert_closed_around_each_shape(out / "mesh.ply")
    assert np.percentile(err, 95) < 0.004 and err.max() < 3 * 0.004
    assert_summary_error_matches_the_written_mesh(out, 0.004)


def test_map_from_files_and_sequence(tmp_path, capsys):
    scans = synthetic.demo_scans(n_scans=2, n_rays=(20, 20), seed=3)
    files = []
    for i, (p, o) in enumerate(scans):
        np.save(tmp_path / f"s{i}.npy", np.hstack([p, np.tile(o, (len(p), 1))]))
        files.append(str(tmp_path / f"s{i}.npy"))
    out = tmp_path / "m1"
    assert (
        main(
            [
                "map",
                *files,
                "--out",
                str(out),
                "--resolution",
                "0.004",
                "--no-progress",
                "--no-pictures",
            ]
        )
        == 0
    )
    assert (out / "mesh.ply").exists() and not (out / "occupied.png").exists()
    seq = tmp_path / "seq.yaml"
    seq.write_text("scans:\n" + "".join(f"  - points: s{i}.npy\n" for i in range(2)))
    out2 = tmp_path / "m2"
    assert (
        main(
            [
                "map",
                "--sequence",
                str(seq),
                "--out",
                str(out2),
                "--resolution",
                "0.004",
                "--no-progress",
                "--no-pictures",
            ]
        )
        == 0
    )
    a, b = read_points(out / "mesh.ply").points, read_points(out2 / "mesh.ply").points
    np.testing.assert_allclose(a, b)


def test_map_errors_exit_2_with_a_message(tmp_path, capsys):
    assert (
        main(["map", str(tmp_path / "none.ply"), "--origin", "0", "0", "0", "--out", str(tmp_path)])
        == 2
    )
    assert "no such file" in capsys.readouterr().err
    assert main(["map", "--out", str(tmp_path)]) == 2
    assert "scan files or --sequence" in capsys.readouterr().err
    np.save(tmp_path / "a.npy", np.zeros((3, 3)))
    assert main(["map", str(tmp_path / "a.npy"), "--out", str(tmp_path / "o")]) == 2
    assert "no sensor origin" in capsys.readouterr().err
    assert (
        main(
            [
                "map",
                str(tmp_path / "a.npy"),
                "--origin",
                "0",
                "0",
                "0",
                "--out",
                str(tmp_path / "o"),
            ]
        )
        == 2
    )
    assert "lies 0 m from its sensor origin" in capsys.readouterr().err
    assert (
        main(
            ["demo", "--out", str(tmp_path / "d"), "--resolution", "0.003", "--block-size", "0.02"]
        )
        == 2
    )
    assert "whole multiple" in capsys.readouterr().err


@pytest.mark.slow
def test_default_demo_meets_its_acceptance_criteria(tmp_path):
    """`gpmap3d demo` with its defaults: three closed meshes within a few resolutions."""
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    res = summary["config"]["resolution"]
    assert summary["total_seconds"] < 120
    err = assert_closed_around_each_shape(out / "mesh.ply")
    assert err.max() < 2 * res
    assert_summary_error_matches_the_written_mesh(out, res)


def test_map_resume_equals_one_run(tmp_path, capsys):
    """`map` writes map.gpmap; `map --resume` continues it like one run of all scans."""
    scans = synthetic.demo_scans(n_scans=3, n_rays=(16, 16), seed=4)
    files = []
    for i, (p, o) in enumerate(scans):
        np.save(tmp_path / f"s{i}.npy", np.hstack([p, np.tile(o, (len(p), 1))]))
        files.append(str(tmp_path / f"s{i}.npy"))
    opts = ["--resolution", "0.004", "--no-progress", "--no-pictures"]
    assert main(["map", *files, "--out", str(tmp_path / "all"), *opts]) == 0
    assert main(["map", *files[:2], "--out", str(tmp_path / "a"), *opts]) == 0
    resume = ["--resume", str(tmp_path / "a" / "map.gpmap")]
    capsys.readouterr()
    assert main(["map", files[2], "--out", str(tmp_path / "b"), *resume, *opts]) == 0
    assert f"resuming {resume[1]}: 2 scans, " in capsys.readouterr().out
    from gpmap3d import GPMap

    one, two = GPMap.load(tmp_path / "all" / "map.gpmap"), GPMap.load(tmp_path / "b" / "map.gpmap")
    assert one.n_updates == two.n_updates == 3
    np.testing.assert_array_equal(one.cells().mean, two.cells().mean)
