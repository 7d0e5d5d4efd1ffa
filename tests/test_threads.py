"""Thread policy of map updates (issue 13): scoped torch threads, batches in plan order."""

import threading
import time

import numpy as np
import pytest
import torch

from gpmap3d import GPMap, InputError, config, engine, localgp, threads
from gpmap3d.blocks import extended_members, make_chunks
from gpmap3d.exceptions import NumericalError
from gpmap3d.scans import Scan, training_data

from .conftest import BS, HP, RES


@pytest.fixture
def torch_threads():
    """Run the test with 2 torch intra-op threads in this thread, restored afterwards."""
    old = torch.get_num_threads()
    torch.set_num_threads(2)
    yield 2
    torch.set_num_threads(old)


def pool_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("gpmap3d-batch")]


def count_in_a_new_thread() -> int:
    """torch's thread count of a thread started now (torch's process default)."""
    seen = []
    t = threading.Thread(target=lambda: seen.append(torch.get_num_threads()))
    t.start()
    t.join()
    return seen[0]


def mapped(scans, n_threads, update="cell", max_points=10):
    """Cells (xyz, mean, var) of a map of ``scans`` built with ``n_threads`` batch threads.

    Small batches (a few chunks each) so that blocks get increments from many batches
    and the order of the sums matters.
    """
    with config.override(threads=n_threads, batch_bytes=2**20):
        m = GPMap(
            RES,
            BS,
            dtype="float64",
            hyperparameters=HP,
            max_points_per_gp=max_points,
            update=update,
        )
        for p, o in scans:
            m.update(p, o)
        with threads.intra_op(1):  # block posteriors: many small factorisations, no stalls
            c = m.cells()
    return c.xyz, c.mean, c.var


# ---------------------------------------------------------------- scope of torch's threads
def test_intra_op_restores_nested_and_after_an_exception(torch_threads):
    with threads.intra_op(1) as old:
        assert (old, torch.get_num_threads()) == (2, 1)
        with threads.intra_op(1):
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == 2
    with pytest.raises(RuntimeError, match="inside"), threads.intra_op(1):
        raise RuntimeError("inside")
    assert torch.get_num_threads() == 2


def test_intra_op_leaves_other_threads_alone(torch_threads):
    """torch's count is per thread: another thread that already ran torch keeps its own.

    (torch initialises a thread's count at its first parallel operator or
    ``get_num_threads``, from the process default that :func:`intra_op` lowers.)
    """
    seen = {}
    entered, done = threading.Event(), threading.Event()

    def other():
        torch.get_num_threads()
        torch.set_num_threads(2)
        entered.set()
        done.wait(10)
        seen["other"] = torch.get_num_threads()

    t = threading.Thread(target=other)
    t.start()
    entered.wait(10)
    with threads.intra_op(1):
        done.set()
        t.join(10)
    assert seen["other"] == 2
    assert torch.get_num_threads() == 2


@pytest.mark.parametrize("update", ["cell", "block"])
def test_update_restores_torch_threads(torch_threads, small_scans, update):
    with config.override(threads=2):
        GPMap(RES, BS, hyperparameters=HP, update=update).update(*small_scans[0])
    assert torch.get_num_threads() == 2
    assert count_in_a_new_thread() == 2
    assert pool_threads() == []


def test_update_restores_torch_threads_after_a_failed_batch(
    torch_threads, small_scans, monkeypatch
):
    calls = []
    real = engine._cell_batch

    def failing(p, idx):
        calls.append(torch.get_num_threads())  # on a pool thread: one intra-op thread
        if len(calls) == 3:
            raise NumericalError("batch 3 failed")
        return real(p, idx)

    monkeypatch.setattr(engine, "_cell_batch", failing)
    m = GPMap(RES, BS, hyperparameters=HP)
    with config.override(threads=2, batch_bytes=2**20), pytest.raises(NumericalError, match="3"):
        m.update(*small_scans[0])
    assert torch.get_num_threads() == 2
    assert count_in_a_new_thread() == 2
    assert pool_threads() == []
    assert set(calls) == {1} and len(calls) >= 3
    assert m.n_blocks == 0  # the failed scan left the map unchanged


def test_abandoned_batches_restore_threads_and_stop_the_pool(torch_threads, small_scans):
    m = GPMap(RES, BS, hyperparameters=HP, max_points_per_gp=40)
    X, y = training_data(Scan.from_arrays(*small_scans[0], gap=m.gap), m.gap)
    targets, members = extended_members(m.grid.blocks_of_cells(m.grid.cells_of(X)))
    chunks = make_chunks(targets, members, 40, np.random.default_rng(0))
    p = engine.ScanProblem.of_scan(X, y, chunks, m.grid, m._offsets, m.kernel, m._theta)
    with config.override(threads=2, batch_bytes=2**20):
        gen = engine._run_batches(p, lambda n: 8 * n * 1000, engine._cell_batch)
        next(gen)
        assert torch.get_num_threads() == 1  # held while the caller sums the results
        gen.close()
    assert torch.get_num_threads() == 2
    assert pool_threads() == []


# ---------------------------------------------------------------- same bits, any thread count
@pytest.mark.parametrize(
    ("update", "n_scans", "max_points", "counts"),
    [("cell", 3, 10, (2, 3)), ("block", 1, 40, (2,))],  # block updates: O(m⁶) per block
)
def test_threads_give_the_bits_of_the_serial_loop(small_scans, update, n_scans, max_points, counts):
    scans = small_scans[:n_scans]
    xyz1, mean1, var1 = mapped(scans, 1, update, max_points)
    for n in counts:
        xyz, mean, var = mapped(scans, n, update, max_points)
        np.testing.assert_array_equal(xyz, xyz1)
        np.testing.assert_array_equal(mean, mean1)
        np.testing.assert_array_equal(var, var1)


def test_the_bit_test_can_fail(small_scans, monkeypatch):
    """Summing the batches in another order changes the last bits: the test above has teeth."""
    _, mean1, var1 = mapped(small_scans, 1)
    real = localgp.batch_plan
    monkeypatch.setattr(localgp, "batch_plan", lambda *a: reversed(list(real(*a))))
    _, mean, var = mapped(small_scans, 2)
    np.testing.assert_allclose(mean, mean1, rtol=1e-9, atol=1e-15)
    assert not (np.array_equal(mean, mean1) and np.array_equal(var, var1))


def test_ordered_yields_in_order_on_single_threaded_workers(torch_threads):
    def slow(i):
        time.sleep(0.002 * ((7 * i) % 5))  # later items often finish first
        return i, torch.get_num_threads(), threading.current_thread().name

    out = list(threads.ordered(slow, range(20), workers=3))
    assert [i for i, _, _ in out] == list(range(20))
    assert {n for _, n, _ in out} == {1}
    assert all(name.startswith("gpmap3d-batch") for _, _, name in out)
    main = threading.current_thread().name
    assert {name for _, _, name in threads.ordered(slow, range(3), workers=1)} == {main}
    # torch's count here and its default for new threads are back
    assert torch.get_num_threads() == 2
    assert count_in_a_new_thread() == 2


def test_ordered_raises_at_the_failing_item():
    def fn(i):
        if i == 5:
            raise ValueError("item 5")
        return i

    got = []
    with pytest.raises(ValueError, match="item 5"):
        for r in threads.ordered(fn, range(50), workers=2):
            got.append(r)
    assert got == [0, 1, 2, 3, 4]
    assert pool_threads() == []


def test_beside_runs_alongside_and_is_always_joined():
    main = threading.current_thread().name
    started, release = threading.Event(), threading.Event()

    def work(x):
        started.set()
        release.wait(5)
        return x * 2, threading.current_thread().name, torch.get_num_threads()

    with threads.beside(work, 21, workers=2) as result:
        assert started.wait(5)  # it runs while the body does
        release.set()
        value, name, n = result()
    assert value == 42 and name.startswith("gpmap3d-beside") and n == 1
    with threads.beside(lambda: threading.current_thread().name, workers=1) as result:
        assert result() == main  # one worker: a plain call, in this thread
    done = []
    with pytest.raises(KeyError):  # the body fails: the thread is still joined
        with threads.beside(lambda: time.sleep(0.05) or done.append(1), workers=2):
            raise KeyError("body")
    assert done == [1]
    with threads.beside(lambda: 1 / 0, workers=2) as result:
        with pytest.raises(ZeroDivisionError):
            result()
    assert [t for t in threading.enumerate() if t.name.startswith("gpmap3d-beside")] == []


def test_a_failing_observation_leaves_the_map_as_before(small_scans, monkeypatch):
    """The ray counts run beside the local GPs; when they fail the map is unchanged."""
    m = GPMap(RES, BS, hyperparameters=HP, seed=0)
    m.update(*small_scans[0])
    before = m.cells()
    monkeypatch.setattr(m, "_observe", lambda scan, plan=None: 1 / 0)
    with config.override(threads=2), pytest.raises(ZeroDivisionError):
        m.update(*small_scans[1])
    after = m.cells()
    np.testing.assert_array_equal(after.mean, before.mean)
    np.testing.assert_array_equal(after.var, before.var)
    assert m.last_update_.scan == 0


# ---------------------------------------------------------------- the setting
def test_default_thread_count_is_torchs_capped_by_the_cores(torch_threads, monkeypatch):
    monkeypatch.setattr(threads, "available_cores", lambda: 8)
    assert config.settings.threads is None
    assert threads.worker_count() == 2
    torch.set_num_threads(1)
    assert threads.worker_count() == 1
    torch.set_num_threads(4)
    monkeypatch.setattr(threads, "available_cores", lambda: 3)
    assert threads.worker_count() == 3  # a quota of 3 cores: 4 threads would queue
    with config.override(threads=5):
        assert threads.worker_count() == 5  # set explicitly: taken as it is


def write(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def test_cpu_quota_of_cgroup_v2_and_v1(tmp_path):
    assert threads.cpu_quota(str(tmp_path)) is None  # no cgroup files
    write(tmp_path / "v2" / "cpu.max", "150000 100000\n")
    assert threads.cpu_quota(str(tmp_path / "v2")) == 1.5
    write(tmp_path / "v2" / "cpu.max", "max 100000\n")
    assert threads.cpu_quota(str(tmp_path / "v2")) is None
    write(tmp_path / "v1" / "cpu" / "cpu.cfs_quota_us", "200000\n")
    write(tmp_path / "v1" / "cpu" / "cpu.cfs_period_us", "100000\n")
    assert threads.cpu_quota(str(tmp_path / "v1")) == 2.0
    write(tmp_path / "v1" / "cpu" / "cpu.cfs_quota_us", "-1\n")
    assert threads.cpu_quota(str(tmp_path / "v1")) is None


def test_available_cores_takes_the_smaller_of_affinity_and_quota(monkeypatch):
    monkeypatch.setattr(threads.os, "sched_getaffinity", lambda pid: {0, 1, 2, 3})
    monkeypatch.setattr(threads, "cpu_quota", lambda: None)
    assert threads.available_cores() == 4
    monkeypatch.setattr(threads, "cpu_quota", lambda: 1.5)
    assert threads.available_cores() == 2
    monkeypatch.setattr(threads, "cpu_quota", lambda: 0.2)
    assert threads.available_cores() == 1


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_thread_count_is_validated(small_scans, bad):
    with config.override(threads=bad), pytest.raises(InputError, match=r"settings\.threads"):
        GPMap(RES, BS, hyperparameters=HP).update(*small_scans[0])
    with pytest.raises(InputError, match="positive int"):
        threads.intra_op(bad).__enter__()
