"""The CLI fails first (issue 17, item 5): every command checks its options and output
paths before any work, and every user error exits 2 with one line on stderr.

The work functions of every command are replaced by ones that fail the test (fixture
``no_work``), so a check that comes after the work shows up as an AssertionError rather
than as a late exit 2.
"""

import functools

import numpy as np
import pytest

from gpmap3d import GPMap
from gpmap3d.cli import main


class WorkStarted(AssertionError):
    pass


def _work(original):
    """A stand-in for ``original`` (same signature: the parsers read defaults from it)
    that fails the test."""

    @functools.wraps(original)
    def work(*args, **kwargs):
        raise WorkStarted(f"{original.__name__} ran before the input was checked")

    return work


@pytest.fixture
def no_work(monkeypatch):
    import gpmap3d.cli.bunny as bunny
    import gpmap3d.cli.cluster as cluster
    import gpmap3d.cli.demo as demo
    import gpmap3d.cli.la3dm as la3dm
    import gpmap3d.cli.map as map_
    import gpmap3d.cli.reconstruct as reconstruct
    import gpmap3d.cli.study as study

    for module, names in [
        (map_, ["run_mapping", "load_scan", "read_sequence"]),
        (demo, ["run_demo"]),
        (bunny, ["run_bunny"]),
        (la3dm, ["run_la3dm"]),
        (reconstruct, ["read_object", "write_reconstruction"]),
        (study, ["read_object", "run_study"]),
        (cluster, ["benchmark_meshes", "object_mesh", "cluster_meshes", "read_labels"]),
    ]:
        for name in names:
            monkeypatch.setattr(module, name, _work(getattr(module, name)))
    monkeypatch.setattr(GPMap, "load", classmethod(_work(GPMap.load)))


def run(argv, capsys):
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as e:  # argparse's own errors
        rc = e.code
    return rc, capsys.readouterr().err


def assert_user_error(rc, err, *words):
    lines = err.strip().splitlines()
    assert rc == 2, err
    assert len(lines) == 1, err
    assert lines[0].startswith("gpmap3d") and ": error: " in lines[0], err
    for w in words:
        assert w in lines[0], (w, err)


@pytest.fixture
def files(tmp_path):
    """A scan, an object, a data folder, a plain file and a saved-map path."""
    scan = tmp_path / "s.npy"
    np.save(scan, np.array([[1.0, 0, 0, 0, 0, 0], [0, 1.0, 0, 0, 0, 0]]))
    obj = tmp_path / "o.xyz"
    obj.write_text("0 0 0\n1 0 0\n0 1 0\n0 0 1\n")
    data = tmp_path / "data"
    data.mkdir()
    plain = tmp_path / "plain.txt"
    plain.write_text("not a directory")
    gpmap = tmp_path / "m.gpmap"
    gpmap.write_bytes(b"")
    return {"scan": scan, "obj": obj, "data": data, "file": plain, "map": gpmap}


def commands(f, out):
    """Each command with valid inputs and output ``out``."""
    return {
        "map": ["map", f["scan"], "--out", out],
        "demo": ["demo", "--out", out],
        "bunny": ["bunny", "--data", f["data"], "--out", out],
        "la3dm": ["la3dm", "--data", f["data"], "--out", out],
        "reconstruct": ["reconstruct", f["obj"], "--out", out],
        "study": ["study", f["obj"], "--out", out],
        "cluster": ["cluster", "--benchmark", "2", "--out", out],
    }


@pytest.mark.parametrize(
    "command", ["map", "demo", "bunny", "la3dm", "reconstruct", "study", "cluster"]
)
@pytest.mark.parametrize("where", ["is a file", "under a file"])
def test_unwritable_out_fails_before_any_work(files, capsys, no_work, command, where):
    out = files["file"] if where == "is a file" else files["file"] / "sub"
    rc, err = run(commands(files, out)[command], capsys)
    assert_user_error(rc, err, "--out", str(out))


@pytest.mark.parametrize("command", ["map", "demo"])
def test_an_output_file_that_cannot_be_replaced(files, tmp_path, capsys, no_work, command):
    """``--out`` exists, but mesh.ply in it is a directory: refused before mapping."""
    out = tmp_path / "out"
    (out / "mesh.ply").mkdir(parents=True)
    rc, err = run(commands(files, out)[command], capsys)
    assert_user_error(rc, err, "mesh.ply", "directory")


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["demo", "--device", "mps"], ["--device", "mps"]),
        (["demo", "--device", "meta"], ["--device", "meta"]),
        (["demo", "--device", "gpu7"], ["--device"]),
        (["demo", "--rays", "-1"], ["--rays", "-1"]),
        (["demo", "--rays", "0"], ["--rays"]),
        (["demo", "--scans", "0"], ["--scans"]),
        (["demo", "--noise", "-0.1"], ["--noise"]),
        (["demo", "--resolution", "0"], ["--resolution"]),
        (["demo", "--resolution", "nan"], ["--resolution"]),
        (["demo", "--gap", "-1"], ["--gap"]),
        (["demo", "--sigma-f", "inf"], ["--sigma-f"]),
        (["demo", "--seed", "-3"], ["--seed"]),
        (["demo", "--kernel", "nope"], ["--kernel", "nope"]),
        (["demo", "--resolution", "0.003", "--block-size", "0.02"], ["whole multiple"]),
        (["demo", "--kernel", "thinplate", "--ell-s", "0.01"], ["thin-plate"]),
        (["demo", "--unknown-flag"], ["--unknown-flag"]),
        (["reconstruct", "OBJ", "--inducing", "0"], ["--inducing"]),
        (["reconstruct", "OBJ", "--resolution", "-1"], ["--resolution"]),
        (["study", "OBJ", "--noise", "-1"], ["--noise"]),
        (["cluster", "--benchmark", "0"], ["--benchmark"]),
        (["cluster", "--benchmark", "2", "--clusters", "0"], ["--clusters"]),
        (["bunny", "--data", "DATA", "--frac", "0"], ["--frac"]),
        (["bunny", "--data", "DATA", "--frac", "1.5"], ["--frac"]),
        (["la3dm", "--data", "DATA", "--workers", "0"], ["--workers"]),
    ],
)
def test_bad_options_fail_first_with_one_line(files, tmp_path, capsys, no_work, argv, words):
    argv = [{"OBJ": files["obj"], "DATA": files["data"]}.get(a, a) for a in argv]
    rc, err = run([*argv, "--out", tmp_path / "o"], capsys)
    assert_user_error(rc, err, *words)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["map", "MISSING", "--out", "OUT"], ["MISSING", "no such file"]),
        (["map", "--sequence", "MISSING", "--out", "OUT"], ["--sequence", "no such file"]),
        (["map", "SCAN", "--resume", "MISSING", "--out", "OUT"], ["--resume"]),
        (["reconstruct", "MISSING", "--out", "OUT"], ["no such file"]),
        (["study", "OBJ", "--reference", "MISSING", "--out", "OUT"], ["--reference"]),
        (["cluster", "MISSING", "--out", "OUT"], ["no such file"]),
        (["cluster", "OBJ", "--labels", "MISSING", "--out", "OUT"], ["--labels"]),
        (["bunny", "--data", "MISSING", "--out", "OUT"], ["--data", "no such directory"]),
        (["bunny", "--data", "FILE", "--out", "OUT"], ["--data", "not a directory"]),
        (["la3dm", "--data", "MISSING", "--out", "OUT"], ["--data"]),
    ],
)
def test_missing_inputs_fail_first(files, tmp_path, capsys, no_work, argv, words):
    sub = {
        "MISSING": tmp_path / "missing.ply",
        "OUT": tmp_path / "o",
        "SCAN": files["scan"],
        "OBJ": files["obj"],
        "FILE": files["file"],
    }
    words = [str(sub["MISSING"]) if w == "MISSING" else w for w in words]
    rc, err = run([sub.get(a, a) for a in argv], capsys)
    assert_user_error(rc, err, *words)


@pytest.mark.parametrize(
    ("option", "name", "words"),
    [
        ("--mesh", "mesh.stl", [".ply or .obj"]),
        ("--octomap", "tree.ply", [".ot or .bt"]),
        ("--cells", "cells.obj", [".ply or .pcd"]),
        ("--mesh", "DIR.ply", ["is a directory"]),
        ("--cells", "missing/c.ply", ["does not exist"]),
        ("--mesh", "RO.ply", ["read-only"]),
    ],
)
def test_export_checks_its_outputs_before_loading(
    files, tmp_path, capsys, no_work, option, name, words
):
    (tmp_path / "DIR.ply").mkdir()
    ro = tmp_path / "RO.ply"
    ro.write_text("")
    ro.chmod(0o444)
    try:
        rc, err = run(["export", files["map"], option, tmp_path / name], capsys)
    finally:
        ro.chmod(0o644)
    assert_user_error(rc, err, option, *words)


def test_export_of_a_missing_map(tmp_path, capsys, no_work):
    rc, err = run(["export", tmp_path / "none.gpmap", "--mesh", tmp_path / "m.ply"], capsys)
    assert_user_error(rc, err, "no such map file")


def test_errors_raised_during_the_work_are_one_line_too(monkeypatch, tmp_path, capsys):
    """A library error with a newline in its message still prints one line (exit 2); a
    system error (disk full) prints one line and exits 1; an interrupt exits 130."""
    import gpmap3d.cli.demo as demo
    from gpmap3d.exceptions import NumericalError

    def fail(exc):
        @functools.wraps(demo.run_demo)
        def run_demo(*args, **kwargs):
            raise exc

        return run_demo

    argv = ["demo", "--out", tmp_path / "o", "--no-progress"]  # the bar writes to stderr
    monkeypatch.setattr(demo, "run_demo", fail(NumericalError("first line\nsecond line")))
    rc, err = run(argv, capsys)
    assert_user_error(rc, err, "first line second line")
    monkeypatch.setattr(demo, "run_demo", fail(OSError(28, "No space left on device", "x")))
    rc, err = run(argv, capsys)
    assert rc == 1 and err == "gpmap3d: error: No space left on device: x\n"
    monkeypatch.setattr(demo, "run_demo", fail(KeyboardInterrupt()))
    rc, err = run(argv, capsys)
    assert rc == 130 and err == "gpmap3d: error: interrupted\n"


def test_help_still_shows_usage(capsys):
    rc, _ = run(["demo", "--help"], capsys)
    assert rc == 0
