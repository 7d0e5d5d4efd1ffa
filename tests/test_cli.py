import json

import numpy as np
import pytest
import trimesh

from gpmap3d.cli import main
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


def test_version_and_config(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert "gpmap3d" in capsys.readouterr().out
    assert main(["config"]) == 0
    cfg = json.loads(capsys.readouterr().out)
    assert cfg["map"]["max_points_per_gp"] == 100 and "jitter_max" in cfg["settings"]


@pytest.mark.slow
def test_demo_writes_all_outputs_and_a_closed_accurate_mesh(tmp_path, capsys):
    out = tmp_path / "demo"
    rc = main(
        [
            "demo",
            "--out",
            str(out),
            "--rays",
            "40",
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
    assert err.max() < 2 * res and summary["mesh_error_m"]["max"] == pytest.approx(err.max())


def test_map_resume_equals_one_run(tmp_path):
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
    assert main(["map", files[2], "--out", str(tmp_path / "b"), *resume, *opts]) == 0
    from gpmap3d import GPMap

    one, two = GPMap.load(tmp_path / "all" / "map.gpmap"), GPMap.load(tmp_path / "b" / "map.gpmap")
    assert one.n_updates == two.n_updates == 3
    np.testing.assert_array_equal(one.cells().mean, two.cells().mean)
