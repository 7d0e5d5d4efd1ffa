"""An update applies whole or not at all (issue 17 item 1).

Every test breaks a scan's update part-way (after some of its batches are fused), then
checks that the map is bit-identical to the map before the scan, that it still answers
queries and meshes, and that retrying the scan gives exactly the map of an unbroken run.
"""

import threading

import numpy as np
import pytest

from gpmap3d import GPMap, config, engine
from gpmap3d.bcm import BlockState, CellState
from gpmap3d.exceptions import NumericalError
from gpmap3d.storage import PagedRows

from .conftest import BS, HP, RES


def snapshot(m: GPMap) -> dict:
    """Everything an update changes, as host arrays and plain values."""
    arrays = m._blocks.to_arrays()
    return {
        **arrays,
        "rng": m._rng.bit_generator.state,
        "calib_xyz": m.calibration.xyz.copy(),
        "calib_occupied": m.calibration.occupied.copy(),
        "calib": m.calibration.header(),
        "n_updates": m.n_updates,
        "state_rows": len(m._blocks.state),
    }


def assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], np.ndarray):
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        else:
            assert a[k] == b[k], k


class FailAfter:
    """A method whose ``n``-th call raises ``exc`` (earlier calls go through)."""

    def __init__(self, method, n: int, exc: BaseException):
        self.method, self.n, self.exc, self.calls = method, n, exc, 0

    def __get__(self, obj, owner=None):  # bind like a function, so it can patch a method
        return lambda *args, **kwargs: self(obj, *args, **kwargs)

    def __call__(self, *args, **kwargs):
        self.calls += 1
        if self.calls == self.n:
            raise self.exc
        return self.method(*args, **kwargs)


def new_map(update: str) -> GPMap:
    return GPMap(RES, BS, hyperparameters=HP, update=update, max_points_per_gp=40)


# Many small batches, so that a scan is fused in several steps and can break between them.
SMALL_BATCHES = dict(batch_bytes=200_000)


@pytest.mark.parametrize("update", ["cell", "block"])
@pytest.mark.parametrize(
    "exc_type", [NumericalError, MemoryError, KeyboardInterrupt], ids=lambda t: t.__name__
)
def test_broken_update_leaves_map_as_before_and_retry_is_exact(
    update, exc_type, small_scans, monkeypatch
):
    exc = exc_type("injected")  # a new one per test: a raised exception keeps its frames
    with config.override(**SMALL_BATCHES):
        ref = new_map(update)
        for scan in small_scans[:2]:
            ref.update(*scan)
        m = new_map(update)
        m.update(*small_scans[0])
        before = snapshot(m)
        # Break the second scan in its third batch of fusion (the cell state fuses one
        # batch whose ξ goes in before λ: break between the two).
        if update == "block":
            failing = FailAfter(BlockState.add, 3, exc)
            monkeypatch.setattr(BlockState, "add", failing)
        else:
            failing = FailAfter(PagedRows.add, 2, exc)
            monkeypatch.setattr(PagedRows, "add", failing)
        with pytest.raises(type(exc)):
            m.update(*small_scans[1])
        assert failing.calls >= 2  # part of the scan was fused before it broke
        monkeypatch.undo()
        assert_same(snapshot(m), before)
        assert m.n_blocks == len(before["codes"])
        # No worker thread of the broken update outlives it.
        assert not [t for t in threading.enumerate() if t.name.startswith("gpmap3d-batch")]
        m.mesh()  # the map is whole: queries and meshes work
        m.update(*small_scans[1])  # a retry counts the scan once
        assert_same(snapshot(m), snapshot(ref))


def test_broken_increments_stream_rolls_back(small_scans, monkeypatch):
    """A batch that never arrives (e.g. a lost Dask worker: the increments come from the
    executor as a stream) leaves the map as before."""
    m = new_map("block")
    m.update(*small_scans[0])
    before = snapshot(m)
    real = engine.block_increments

    def stream(problem, L0, executor=None):
        batches = real(problem, L0, executor)
        yield next(batches)
        raise OSError("worker lost")

    monkeypatch.setattr(engine, "block_increments", stream)
    with pytest.raises(OSError, match="worker lost"):
        m.update(*small_scans[1])
    assert_same(snapshot(m), before)


def test_failure_in_calibration_rolls_back_too(small_scans, monkeypatch):
    """The last step of an update (the occupancy reservoir) failing undoes the fusion."""
    m = new_map("cell")
    m.update(*small_scans[0])
    before = snapshot(m)
    monkeypatch.setattr(
        type(m.calibration), "add", FailAfter(type(m.calibration).add, 1, MemoryError())
    )
    with pytest.raises(MemoryError):
        m.update(*small_scans[1])
    assert_same(snapshot(m), before)


def test_new_blocks_of_a_broken_update_are_gone(small_scans, monkeypatch):
    """Blocks a broken scan appended are dropped; later scans append them from the prior."""
    m = new_map("cell")
    m.update(*small_scans[0])
    n0 = m.n_blocks
    monkeypatch.setattr(CellState, "add", FailAfter(CellState.add, 1, MemoryError()))
    with pytest.raises(MemoryError):
        m.update(*small_scans[2])
    monkeypatch.undo()
    assert m.n_blocks == n0 and len(m._blocks.state) == n0
    far = m.block_keys.max(0) * BS + 10 * BS  # a block no scan has touched
    mean, var = m.predict(far[None])
    assert mean[0] == 0.0 and var[0] == m.prior_variance


@pytest.mark.parametrize("update", ["cell", "block"])
def test_undo_copies_hold_only_the_blocks_they_save(update, small_scans, monkeypatch):
    """The undo log copies each old block once, into pages of its own size: a batch
    touching a few blocks must not hold whole pages (256 or 8 blocks) of state."""
    with config.override(**SMALL_BATCHES):
        m = new_map(update)
        m.update(*small_scans[0])
        state = m._blocks.state
        one_block = state.take(np.array([0]), page=1).nbytes
        copies = []
        real = type(state).take

        def take(self, rows, page=None):
            out = real(self, rows, page)
            copies.append((len(rows), out.nbytes))
            return out

        monkeypatch.setattr(type(state), "take", take)
        m.update(*small_scans[1])
    assert copies  # the second scan touched blocks of the first
    page = state.xi.page if update == "cell" else state.lam_w.page
    assert any(n < page for n, _ in copies)  # copies smaller than a page of the state
    assert all(nbytes == n * one_block for n, nbytes in copies)


def test_a_large_undo_log_is_given_back_to_the_os(small_scans, monkeypatch):
    """After an update whose undo copies exceed ``RELEASE_AFTER``, the freed heap pages go
    back to the OS (glibc's malloc_trim), on success and on failure alike."""
    import platform

    from gpmap3d import blockmap, memory

    calls = []
    monkeypatch.setattr(memory, "release_freed", lambda: calls.append(1) or True)
    monkeypatch.setattr(blockmap, "RELEASE_AFTER", 0)
    m = new_map("block")
    m.update(*small_scans[0])
    assert calls == []  # the first scan's blocks are all new: no undo copies
    m.update(*small_scans[1])
    assert calls == [1]
    monkeypatch.setattr(BlockState, "add", FailAfter(BlockState.add, 1, MemoryError()))
    with pytest.raises(MemoryError):
        m.update(*small_scans[2])
    assert len(calls) == 2
    monkeypatch.undo()
    # The real call: found and run on glibc, reported absent elsewhere (musl, macOS).
    assert memory.release_freed() is (platform.libc_ver()[0] == "glibc")
