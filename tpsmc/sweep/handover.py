"""Blocks handed from the local pool's workers to the study process through shared memory.

A block of 5,000 short runs is about 5 MB of rows (:class:`tpsmc.sweep.blocks.Block`).
Returned through the pool's result pipe, it is pickled, written through the pipe's 64 KB
buffer and unpickled: the worker cannot start its next block until the study process
has read the last byte, and the study process spends about 2 us of CPU per run on it,
taken from the workers on a machine whose cores they fill.

:class:`SharedBlocks` is one anonymous shared mapping made by the study process before
its pool forks (so it needs no name, leaves nothing behind when the processes end, and
is the same memory in every worker).  It holds ``per_worker`` buffers for each worker
slot and one flag per buffer.  A worker takes a slot when it starts
(:meth:`SharedBlocks.claim`, the only use of the lock), then for each block it finishes
picks a buffer of its slot whose flag is clear, sets the flag, copies the block in and
returns a :class:`SharedBlockRef` (a few numbers) through the pipe instead of the block
(:meth:`SharedBlocks.put`).  The study process reads the block in place
(:meth:`SharedBlocks.block`: the rows are written to the study folder straight from the
mapping) and clears the flag (:meth:`SharedBlocks.release`; with more than
:data:`RESIDENT_BYTES` of buffers in all it also drops the buffer's pages from the study
process's resident set, so that its size does not grow with the number of workers).  Only the worker sets a
flag of its slot and only the study process clears it, so no flag needs a lock; the
pipe message that carries a reference orders the copy before the read.

A block that does not fit in a buffer, a block with recorded trajectories, a worker
whose buffers are all in use or that has no slot: the block goes through the pipe as
before (:meth:`SharedBlocks.put` returns None).  A worker that dies breaks the pool; the
study process then discards the blocks in flight and starts a new pool on a cleared
mapping (:meth:`SharedBlocks.reset`).
"""

from __future__ import annotations

import mmap
from dataclasses import dataclass

import numpy as np

from .blocks import Block

__all__ = ["SharedBlocks", "SharedBlockRef", "BUFFER_BYTES", "BUFFERS_PER_WORKER",
           "RESIDENT_BYTES"]

#: Bytes of one buffer: a block of 5,000 runs of the bundled studies is about 5 MB.
BUFFER_BYTES = 8 << 20
#: Buffers per worker: the blocks a worker may have handed over and not yet released.
BUFFERS_PER_WORKER = 3
_ALIGN = 8
#: madvise advice that drops the study process's pages of a written buffer (Linux, macOS).
_DONTNEED = getattr(mmap, "MADV_DONTNEED", None)
#: Buffers of at most this many bytes in all stay in the study process's resident set
#: (2 workers: 48 MB); beyond, a written buffer's pages are dropped from it.
RESIDENT_BYTES = 64 << 20


def _aligned(n: int, align: int = _ALIGN) -> int:
    return (n + align - 1) // align * align


@dataclass(frozen=True)
class SharedBlockRef:
    """Where a worker put a block in the mapping: its buffer, run count, number of
    numeric columns and the byte lengths of its two kinds of lines."""

    buffer: int
    n: int
    n_columns: int
    jsonl_bytes: int
    csv_bytes: int


def _layout(n: int, n_columns: int, jsonl_bytes: int, csv_bytes: int):
    """Offsets in a buffer of index (int64), json_ends, csv_ends (int64), values (float64
    n x n_columns), status (int8), the jsonl bytes and the csv bytes; and the end."""
    offsets = {}
    pos = 0
    for name, size in (("index", 8 * n), ("json_ends", 8 * n), ("csv_ends", 8 * n),
                       ("values", 8 * n * n_columns), ("status", n), ("jsonl", jsonl_bytes),
                       ("csv", csv_bytes)):
        offsets[name] = pos
        pos = _aligned(pos + size)
    return offsets, pos


class SharedBlocks:
    """The shared buffers of a local pool of ``n_slots`` workers (see the module
    docstring): ``per_worker`` buffers (default :data:`BUFFERS_PER_WORKER`) of
    ``buffer_bytes`` each (default :data:`BUFFER_BYTES`); ``lock`` is a lock of the pool's
    multiprocessing context."""

    def __init__(self, n_slots: int, lock, *, per_worker: int | None = None,
                 buffer_bytes: int | None = None, resident_bytes: int | None = None):
        per_worker = BUFFERS_PER_WORKER if per_worker is None else per_worker
        buffer_bytes = BUFFER_BYTES if buffer_bytes is None else buffer_bytes
        resident_bytes = RESIDENT_BYTES if resident_bytes is None else resident_bytes
        if n_slots < 1 or per_worker < 1 or buffer_bytes < 1:
            raise ValueError(f"SharedBlocks: n_slots = {n_slots}, per_worker = {per_worker} "
                             f"and buffer_bytes = {buffer_bytes} must be positive")
        self.n_slots = n_slots
        self.per_worker = per_worker
        self.buffer_bytes = _aligned(buffer_bytes, mmap.PAGESIZE)
        n_buffers = n_slots * per_worker
        self._header = _aligned(8 * (n_buffers + 1), mmap.PAGESIZE)
        self._map = mmap.mmap(-1, self._header + n_buffers * self.buffer_bytes)
        # few buffers stay mapped in this process (no page faults as it reads them again);
        # many are dropped from it once written (its size does not grow with the workers)
        self._drop = _DONTNEED if n_buffers * self.buffer_bytes > resident_bytes else None
        # flags[k]: buffer k holds a block not yet released; flags[n_buffers]: next slot
        self._flags = np.frombuffer(self._map, dtype=np.int64, count=n_buffers + 1)
        self._lock = lock
        self._slot = -1  # the slot of this process (a worker), -1: none

    # -- in a worker -----------------------------------------------------------
    def claim(self) -> int:
        """Take the next free worker slot for this process (its index, or -1 when every
        slot is taken: the blocks of this process go through the pipe)."""
        with self._lock:
            nxt = int(self._flags[-1])
            if nxt < self.n_slots:
                self._flags[-1] = nxt + 1
                self._slot = nxt
            else:
                self._slot = -1
        return self._slot

    def put(self, block: Block) -> SharedBlockRef | None:
        """Copy ``block`` into a free buffer of this worker's slot: its reference, or None
        when it must go through the pipe (no slot, no free buffer, too large, records, no
        runs)."""
        if self._slot < 0 or block.records or not len(block):
            return None
        n = len(block)
        values = np.ascontiguousarray(block.values, dtype=np.float64).reshape(n, -1)
        offsets, size = _layout(n, values.shape[1], len(block.jsonl), len(block.csv))
        if size > self.buffer_bytes:
            return None
        first = self._slot * self.per_worker
        for k in range(first, first + self.per_worker):
            if self._flags[k] == 0:
                break
        else:
            return None
        self._flags[k] = 1
        base = self._header + k * self.buffer_bytes
        view = memoryview(self._map)[base:base + size]
        try:
            for name, arr in (("index", block.index), ("json_ends", block.json_ends),
                              ("csv_ends", block.csv_ends)):
                np.frombuffer(view, np.int64, n, offsets[name])[:] = arr
            np.frombuffer(view, np.float64, values.size, offsets["values"])[:] = values.ravel()
            np.frombuffer(view, np.int8, n, offsets["status"])[:] = block.status
            view[offsets["jsonl"]:offsets["jsonl"] + len(block.jsonl)] = block.jsonl
            view[offsets["csv"]:offsets["csv"] + len(block.csv)] = block.csv
        finally:
            view.release()
        return SharedBlockRef(k, n, values.shape[1], len(block.jsonl), len(block.csv))

    # -- in the study process --------------------------------------------------
    def block(self, ref: SharedBlockRef) -> Block:
        """The block ``ref`` points to: its lines and values read in place (valid until
        :meth:`release`), the arrays a store keeps (index, csv_ends) copied."""
        offsets, size = _layout(ref.n, ref.n_columns, ref.jsonl_bytes, ref.csv_bytes)
        if not (0 <= ref.buffer < self.n_slots * self.per_worker and size <= self.buffer_bytes
                and self._flags[ref.buffer] == 1):  # pragma: no cover - refs come from put
            raise RuntimeError(f"invalid shared block reference {ref}")
        base = self._header + ref.buffer * self.buffer_bytes
        view = memoryview(self._map)[base:base + size]
        n = ref.n
        return Block(
            np.frombuffer(view, np.int64, n, offsets["index"]).copy(),
            np.frombuffer(view, np.int8, n, offsets["status"]).copy(),
            np.frombuffer(view, np.float64, n * ref.n_columns,
                          offsets["values"]).reshape(n, ref.n_columns),
            view[offsets["jsonl"]:offsets["jsonl"] + ref.jsonl_bytes],
            np.frombuffer(view, np.int64, n, offsets["json_ends"]),
            view[offsets["csv"]:offsets["csv"] + ref.csv_bytes],
            np.frombuffer(view, np.int64, n, offsets["csv_ends"]).copy())

    def release(self, ref: SharedBlockRef) -> None:
        """The block of ``ref`` is written: its buffer is free for its worker again; with
        buffers of more than ``resident_bytes`` in all, its pages also leave this process's
        resident set (the worker keeps them: the memory is shared, not freed)."""
        self._flags[ref.buffer] = 0
        if self._drop is not None:
            try:
                self._map.madvise(self._drop, self._header + ref.buffer * self.buffer_bytes,
                                  self.buffer_bytes)
            except OSError:  # pragma: no cover - advice only
                pass

    def reset(self) -> None:
        """Clear every flag and slot (between pools: no worker of the last one is alive)."""
        self._flags[:] = 0

    def close(self) -> None:
        """Unmap the buffers (a view still held keeps them mapped until it goes)."""
        self._flags = None
        try:
            self._map.close()
        except BufferError:  # pragma: no cover - a caller still holds a block view
            pass
