"""Safe writes (issue 17, item 4): :func:`gpmap3d.io.atomic_write` through symbolic
links, refusing what is not a writable regular file, cleaning its own stale temporaries
and syncing the directory after the rename."""

import os
import stat
import subprocess
import sys

import pytest

from gpmap3d import InputError
from gpmap3d._validation import check_output_file
from gpmap3d.io import atomic_write, write_json


def write(path, text):
    with atomic_write(path) as tmp:
        tmp.write_text(text)


def test_symlink_is_written_through_to_its_target(tmp_path):
    """The link stays a link and its target gets the new content (replacing the link by
    a regular file would leave the target stale)."""
    (tmp_path / "real").mkdir()
    target = tmp_path / "real" / "data.json"
    target.write_text("old")
    link = tmp_path / "data.json"
    link.symlink_to(target)
    write(link, "new")
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert target.read_text() == "new"
    assert sorted(p.name for p in (tmp_path / "real").iterdir()) == ["data.json"]


def test_relative_and_dangling_symlinks(tmp_path):
    (tmp_path / "d").mkdir()
    rel = tmp_path / "rel.txt"
    rel.symlink_to("d/target.txt")  # dangling: the write creates the target
    write(rel, "made")
    assert rel.is_symlink() and (tmp_path / "d" / "target.txt").read_text() == "made"
    write(rel, "again")
    assert (tmp_path / "d" / "target.txt").read_text() == "again"


def test_link_chains_are_followed_to_the_end(tmp_path):
    target = tmp_path / "t.txt"
    target.write_text("0")
    (tmp_path / "a").symlink_to(target)
    (tmp_path / "b").symlink_to(tmp_path / "a")
    write(tmp_path / "b", "1")
    assert (tmp_path / "a").is_symlink() and (tmp_path / "b").is_symlink()
    assert target.read_text() == "1"


def test_directories_fifos_and_sockets_are_refused(tmp_path):
    d = tmp_path / "out.json"
    d.mkdir()
    with pytest.raises(InputError, match="is a directory"):
        write(d, "x")
    assert d.is_dir()
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="not a regular file"):
        write(fifo, "x")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    link = tmp_path / "to_pipe"
    link.symlink_to(fifo)
    with pytest.raises(InputError, match="not a regular file"):
        write(link, "x")
    assert [p for p in tmp_path.iterdir() if p.name.startswith(".")] == []


@pytest.mark.skipif(not os.path.exists("/dev/null"), reason="needs /dev/null")
def test_device_nodes_are_refused():
    """A write to /dev/null must not replace the device (as root, os.replace would); the
    check atomic_write makes first refuses it (tested directly: the old atomic_write
    would have replaced the machine's /dev/null)."""
    with pytest.raises(InputError, match="not a regular file"):
        check_output_file("/dev/null")


def test_read_only_file_is_refused_and_kept(tmp_path):
    """A read-only file (mode 0444) is not replaced, even by root (who may write it)."""
    p = tmp_path / "ro.json"
    p.write_text("keep")
    p.chmod(0o444)
    try:
        with pytest.raises(InputError, match="read-only") as e:
            write_json(p, {"a": 1})
        assert str(p) in str(e.value)
        assert p.read_text() == "keep"
    finally:
        p.chmod(0o644)


def test_mode_of_the_replaced_file_is_kept(tmp_path):
    p = tmp_path / "m.txt"
    p.write_text("a")
    p.chmod(0o640)
    write(p, "b")
    assert stat.S_IMODE(p.stat().st_mode) == 0o640 and p.read_text() == "b"


def dead_pid() -> int:
    """The id of a process that has exited."""
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_stale_temporaries_of_dead_writers_are_removed(tmp_path):
    """A writer killed mid-write leaves ``.NAME.gpmap3d-PID-XXXX``; the next write of NAME
    removes it, but keeps those of running writers and every other file."""
    from gpmap3d.io._atomic import temporary_pattern

    target = tmp_path / "map.gpmap"
    stale = tmp_path / f".map.gpmap.gpmap3d-{dead_pid()}-abcd1234.tmp"
    live = tmp_path / ".map.gpmap.gpmap3d-1-efgh5678.tmp"  # pid 1 always runs
    other = [tmp_path / ".map.gpmap.keep", tmp_path / ".other.gpmap3d-99-abcd1234.tmp"]
    for p in (stale, live, *other):
        p.write_bytes(b"partial")
    assert temporary_pattern("map.gpmap").fullmatch(stale.name)
    write(target, "new")
    assert not stale.exists()
    assert live.exists() and all(p.exists() for p in other)
    assert target.read_text() == "new"


def test_a_killed_writer_leaves_a_temporary_the_next_write_removes(tmp_path):
    """End to end: a process killed inside atomic_write (os._exit, as by SIGKILL) leaves
    the old file and one temporary; the next write replaces the file and removes it."""
    from gpmap3d.io._atomic import temporary_pattern

    target = tmp_path / "data.txt"
    target.write_text("old")
    code = (
        "import os, sys\n"
        "from gpmap3d.io._atomic import atomic_write\n"
        "with atomic_write(sys.argv[1]) as tmp:\n"
        "    tmp.write_text('half')\n"
        "    os._exit(9)\n"
    )
    rc = subprocess.run([sys.executable, "-c", code, str(target)], timeout=300).returncode
    assert rc == 9
    left = [p.name for p in tmp_path.iterdir() if p.name != "data.txt"]
    assert len(left) == 1 and temporary_pattern("data.txt").fullmatch(left[0])
    assert target.read_text() == "old"
    write(target, "new")
    assert [p.name for p in tmp_path.iterdir()] == ["data.txt"]
    assert target.read_text() == "new"


def test_directory_is_synced_after_the_rename(tmp_path, monkeypatch):
    """The rename is durable only once the directory is fsynced: the last fsync is of the
    target's directory, after the file's own."""
    synced = []
    real = os.fsync

    def spy(fd):
        st = os.fstat(fd)
        synced.append(("dir" if stat.S_ISDIR(st.st_mode) else "file", st.st_ino))
        return real(fd)

    monkeypatch.setattr(os, "fsync", spy)
    target = tmp_path / "x.txt"
    write(target, "data")
    assert synced[-1] == ("dir", tmp_path.stat().st_ino)
    assert ("file", target.stat().st_ino) in synced[:-1]


def test_failure_keeps_the_old_file_and_removes_the_temporary(tmp_path):
    target = tmp_path / "keep.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_write(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("boom")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["keep.txt"]


def test_missing_directory_and_file_on_the_way(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        write(tmp_path / "no" / "x.txt", "x")
    (tmp_path / "f").write_text("")
    with pytest.raises(InputError):
        write(tmp_path / "f" / "x.txt", "x")
