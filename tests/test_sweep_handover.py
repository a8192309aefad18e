"""Blocks handed from the pool's workers to the study process through shared memory
(:mod:`tpsmc.sweep.handover`): the block read back is the block put, byte for byte and
value for value, in this process and across a fork; a block goes through the pipe where
it does not fit; a study whose blocks take both ways writes the rows of a study run in
this process."""

from __future__ import annotations

import multiprocessing
import sys

import numpy as np
import pytest

from study_process import fmu_study_file, read_jsonl
from tpsmc.export.native import native_unavailable_reason
from tpsmc.sweep import handover, run_study
from tpsmc.sweep.blocks import Block
from tpsmc.sweep.handover import SharedBlockRef, SharedBlocks

pytestmark = pytest.mark.skipif(not sys.platform.startswith(("linux", "darwin")),
                                reason="the local pool forks (POSIX)")


def _block(n: int, n_columns: int = 5, seed: int = 0, records=None) -> Block:
    """A block of ``n`` runs with random numbers and lines of random lengths."""
    rng = np.random.default_rng(seed)
    index = np.sort(rng.choice(10 * n + 10, size=n, replace=False)).astype(np.int64)
    lines = [bytes(rng.integers(32, 127, size=rng.integers(1, 90), dtype=np.uint8)) + b"\n"
             for _ in range(n)]
    cells = [b"%d,x\r\n" % i for i in index]
    return Block(index, rng.integers(0, 3, size=n, dtype=np.int8),
                 rng.standard_normal((n, n_columns)), b"".join(lines),
                 np.cumsum([len(x) for x in lines], dtype=np.int64), b"".join(cells),
                 np.cumsum([len(x) for x in cells], dtype=np.int64), records or [])


def _assert_same(got: Block, want: Block) -> None:
    assert got.index.tolist() == want.index.tolist()
    assert got.status.tolist() == want.status.tolist()
    assert np.array_equal(got.values.view(np.int64), want.values.view(np.int64))  # bits
    assert bytes(got.jsonl) == want.jsonl and bytes(got.csv) == want.csv
    assert got.json_ends.tolist() == want.json_ends.tolist()
    assert got.csv_ends.tolist() == want.csv_ends.tolist()


def test_a_block_put_is_read_back_unchanged_and_its_buffer_freed_on_release():
    shared = SharedBlocks(1, multiprocessing.get_context("fork").Lock(), per_worker=2)
    assert shared.claim() == 0
    a, b, c = _block(300, seed=1), _block(7, n_columns=1, seed=2), _block(5, seed=3)
    ra, rb = shared.put(a), shared.put(b)
    assert isinstance(ra, SharedBlockRef) and isinstance(rb, SharedBlockRef)
    assert ra.buffer != rb.buffer and (ra.n, ra.n_columns) == (300, 5)
    assert shared.put(c) is None  # both buffers hold a block: c goes through the pipe
    _assert_same(shared.block(rb), b)
    _assert_same(shared.block(ra), a)
    shared.release(ra)
    rc = shared.put(c)
    assert rc is not None and rc.buffer == ra.buffer
    _assert_same(shared.block(rc), c)
    _assert_same(shared.block(rb), b)  # the other buffer is untouched
    kept = shared.block(rc)
    index, ends = kept.index, kept.csv_ends
    shared.release(rc)
    assert shared.put(_block(5, seed=9)) is not None  # written over the buffer of c
    assert index.tolist() == c.index.tolist() and ends.tolist() == c.csv_ends.tolist()
    del kept
    shared.close()


def test_a_block_goes_through_the_pipe_without_a_slot_too_large_or_with_records():
    lock = multiprocessing.get_context("fork").Lock()
    shared = SharedBlocks(2, lock, per_worker=1, buffer_bytes=4096)
    block = _block(10)
    assert shared.put(block) is None  # this process has no slot yet
    assert shared.claim() == 0
    assert shared.put(_block(200)) is None  # about 20 kB: larger than a buffer
    assert shared.put(_block(3, records=[(0, {"t": [0.0]})])) is None
    assert shared.put(_block(0)) is None
    ref = shared.put(block)
    assert ref is not None
    _assert_same(shared.block(ref), block)
    other = SharedBlocks.__new__(SharedBlocks)
    other.__dict__.update(shared.__dict__)  # a second worker of the same mapping
    assert other.claim() == 1
    assert other.claim() == -1  # both slots taken: a third worker has none
    assert other.put(block) is None
    shared.reset()
    assert shared.claim() == 0 and shared.put(block) is not None
    shared.close()


def _child(shared: SharedBlocks, conn, n: int) -> None:
    shared.claim()
    refs = [shared.put(_block(n, seed=k)) for k in range(2)]
    conn.send(refs)
    conn.close()


def test_a_forked_worker_hands_its_blocks_to_the_parent():
    """The child's copy lands in the parent's mapping: the references it sends through
    a pipe read back its blocks, and released buffers can be used by it again."""
    ctx = multiprocessing.get_context("fork")
    shared = SharedBlocks(1, ctx.Lock(), per_worker=2)
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_child, args=(shared, child, 1000))
    proc.start()
    refs = parent.recv()
    proc.join(30)
    assert proc.exitcode == 0 and None not in refs
    for k, ref in enumerate(refs):
        _assert_same(shared.block(ref), _block(1000, seed=k))
        shared.release(ref)
    shared.reset()
    proc = ctx.Process(target=_child, args=(shared, child, 10))
    proc.start()
    refs = parent.recv()
    proc.join(30)
    assert None not in refs
    _assert_same(shared.block(refs[1]), _block(10, seed=1))
    shared.close()


_RANDOM = """
[sampling]
method = "random"
n = 1500
seed = 3
[parameters]
controller.kbar = { low = 0.01, high = 1.0, scale = "log" }
plant.w_seed = { low = 0, high = 9999, integer = true }
"""


@pytest.mark.skipif(native_unavailable_reason() is not None,
                    reason="the compiled driver needs a C compiler")
def test_a_study_whose_blocks_take_both_ways_writes_the_rows_of_the_serial_study(
        tmp_path, native_fmus, monkeypatch):
    """Buffers of 40 kB: the blocks of 64 runs (about 55 kB of rows) go through the pipe,
    the last one of 28 runs through a buffer; the rows (but the timings and the worker)
    are those of the study run in this process."""
    import tpsmc.sweep.results as results

    monkeypatch.setattr(handover, "BUFFER_BYTES", 40_000)
    shared, total = [], []
    read, append = SharedBlocks.block, results.ResultStore.append_block
    monkeypatch.setattr(SharedBlocks, "block",
                        lambda self, ref: shared.append(ref.n) or read(self, ref))
    monkeypatch.setattr(results.ResultStore, "append_block",
                        lambda self, block: total.append(len(block)) or append(self, block))
    fmus = native_fmus("fig56")
    rows = {}
    for name, workers in (("pool", 2), ("serial", 0)):
        path = fmu_study_file(tmp_path / f"{name}.toml", fmus, _RANDOM, stop_time=0.05,
                              name=name)
        run_study(path, tmp_path / name, workers=workers, batch_size=64, progress=False,
                  plots=False, log=lambda m: None)
        rows[name] = sorted(read_jsonl(tmp_path / name / "runs.jsonl"),
                            key=lambda r: r["index"])
        if name == "pool":
            assert shared == [28] and sorted(total) == [28] + [64] * 23
    drop = ("elapsed", "sim_time", "worker")
    assert [{k: v for k, v in r.items() if k not in drop} for r in rows["pool"]] == [
        {k: v for k, v in r.items() if k not in drop} for r in rows["serial"]]
    assert [r["index"] for r in rows["pool"]] == list(range(1500))


def _rss_shmem_kib() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("RssShmem:"):
                return int(line.split()[1])
    raise AssertionError("no RssShmem in /proc/self/status")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")
@pytest.mark.parametrize("resident, dropped", [(0, True), (None, False)])
def test_a_released_buffer_leaves_the_study_process_resident_set(resident, dropped):
    """A block of about 6 MB read in the parent counts in its resident shared memory until
    it is released; then, with more buffers than the resident bound allows, the pages are
    the worker's alone (and its data still there); within the bound (one 8 MB buffer, the
    default 64 MB) they stay."""
    ctx = multiprocessing.get_context("fork")
    shared = SharedBlocks(1, ctx.Lock(), per_worker=1, resident_bytes=resident)
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_child_one, args=(shared, child))
    proc.start()
    ref = parent.recv()
    before = _rss_shmem_kib()
    block = shared.block(ref)
    assert bytes(block.jsonl) == _big_block().jsonl  # every page read
    del block
    read = _rss_shmem_kib()
    shared.release(ref)
    after = _rss_shmem_kib()
    parent.send("done")
    proc.join(30)
    assert read - before > 4000, (before, read, after)
    assert (read - after > 4000) == dropped, (before, read, after)
    shared.close()


def _big_block() -> Block:
    n = 6000
    line = b"x" * 999 + b"\n"
    ends = np.arange(1, n + 1, dtype=np.int64) * len(line)
    return Block(np.arange(n, dtype=np.int64), np.zeros(n, dtype=np.int8), np.zeros((n, 1)),
                 line * n, ends, b"", np.zeros(n, dtype=np.int64))


def _child_one(shared: SharedBlocks, conn) -> None:
    shared.claim()
    conn.send(shared.put(_big_block()))
    conn.recv()  # the parent has released the buffer: the pages stay this process's
    conn.close()
