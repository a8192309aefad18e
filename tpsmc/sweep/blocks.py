"""Blocks of runs: the rows of many runs at once, as the bytes the study folder stores.

A worker runs a block of runs (:func:`tpsmc.sweep.execute.run_batch`) and returns one
:class:`Block`: the run indices, their status codes, the numeric columns (parameters,
metrics, timings) as one array, and the rows already formatted as ``runs.jsonl`` lines
and ``results.csv`` lines.  The study process writes a block with one write and one
fsync and keeps O(1) Python objects per block, not per run.

The rows are formatted in one of two ways that give the same bytes:

* :func:`format_block` (the compiled driver's blocks): a small program of operations
  per row run by ``tpsmc/native/rows.c`` over the block's number matrix, with Python's
  ``repr`` of every float and the SHA-256 parameter hash
  (:func:`tpsmc.sweep.study.param_hash`) computed in C;
* :meth:`Block.from_rows` (rows as dicts: the master, the library engine, records):
  ``json.dumps`` and :mod:`csv`, as the rows were always written.

:func:`c_tables` generates the constants ``rows.c`` needs (the 128-bit powers of ten of
its shortest-float conversion, the SHA-256 round constants) from exact integer
arithmetic, into the header ``rows_tables.h`` compiled with the driver.
"""

from __future__ import annotations

import csv
import ctypes
import functools
import io
import json
import math
import threading
from dataclasses import dataclass, field

import numpy as np

from ..runtime.metrics import METRICS

__all__ = ["Block", "BlockFormat", "row_columns", "INFO_COLUMNS", "c_tables", "format_block", "csv_field", "STATUS_CODES",
           "numeric_columns", "INFO_NUMBERS"]

#: Status of a run -> its code in :attr:`Block.status` (the order of
#: :data:`tpsmc.sweep.results.STATUSES`).
STATUS_CODES = {"ok": 0, "failed": 1, "diverged": 2}
#: The numeric run information columns of a row, after the metrics.
INFO_NUMBERS = ("elapsed", "sim_time", "t_end")
#: The run information columns of a row (``results.csv``: after the metrics).
INFO_COLUMNS = ("elapsed", "sim_time", "t_end", "worker", "param_hash", "cause", "message")
#: Integers whose doubles are exact: larger ones are formatted by Python.
_EXACT_INT = 2 ** 53

# the operations of rows.c (enum OP_*)
_TEXT, _FLOAT, _FLOAT_JSON, _INTEGER, _STRING, _HASH = range(6)


def row_columns(study) -> list[str]:
    """CSV column order: index, status, parameters, metrics, run information."""
    return ["index", "status", *study.parameter_names, *METRICS, *INFO_COLUMNS]


def numeric_columns(study) -> list[str]:
    """The numeric columns of a block of ``study`` (:attr:`Block.values`): the varied
    parameters, the metrics (:data:`tpsmc.runtime.metrics.METRICS`), ``elapsed``,
    ``sim_time``, ``t_end``."""
    return [*study.parameter_names, *METRICS, *INFO_NUMBERS]


def csv_field(text: str) -> str:
    """``text`` as the :mod:`csv` writer writes it in a row (quoted where it must be)."""
    if text == "":
        return ""
    buf = io.StringIO()
    csv.writer(buf).writerow([text])
    return buf.getvalue()[:-2]  # without the line terminator "\r\n"


@dataclass
class Block:
    """The rows of a block of runs (see the module docstring).

    Attributes
    ----------
    index : int64 array
        The run indices, ascending.
    status : int8 array
        :data:`STATUS_CODES` of each run.
    values : float64 array (runs x :func:`numeric_columns`)
    jsonl, csv : bytes
        The rows as ``runs.jsonl`` lines and as ``results.csv`` lines (``\\r\\n``); a
        block handed over by a worker of the local pool holds memoryviews of the shared
        buffers instead (:mod:`tpsmc.sweep.handover`), valid while it is written.
    json_ends, csv_ends : int64 arrays
        The end of each run's line in ``jsonl`` / ``csv``.
    records : list
        ``(index, table)`` of the runs' recorded trajectories (studies with ``[record]``).
    """

    index: np.ndarray
    status: np.ndarray
    values: np.ndarray
    jsonl: bytes
    json_ends: np.ndarray
    csv: bytes
    csv_ends: np.ndarray
    records: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.index)

    def rows(self) -> list[dict]:
        """The rows as dicts (parsed from :attr:`jsonl`)."""
        return [json.loads(line) for line in bytes(self.jsonl).splitlines()]

    @classmethod
    def from_rows(cls, study, rows, records=None) -> "Block":
        """The block of the row dicts ``rows`` (sorted by index here), formatted by
        ``json.dumps`` and :mod:`csv` (``records``: ``{index: table}``)."""
        rows = sorted(rows, key=lambda r: r["index"])
        names = numeric_columns(study)
        cols = row_columns(study)
        lines = [(json.dumps(r, allow_nan=True) + "\n").encode("utf-8") for r in rows]
        buf = io.StringIO()
        w = csv.writer(buf)
        csv_lines = []
        for r in rows:
            w.writerow([repr(v) if isinstance(v, float) else v for v in
                        (r.get(c, "") for c in cols)])
            csv_lines.append(buf.getvalue().encode("utf-8"))
            buf.seek(0)
            buf.truncate()
        values = np.array([[_number(r.get(c)) for c in names] for r in rows],
                          dtype=float).reshape(len(rows), len(names))
        recs = [] if not records else [(r["index"], records[r["index"]]) for r in rows
                                      if records.get(r["index"]) is not None]
        return cls(np.array([r["index"] for r in rows], dtype=np.int64),
                   np.array([STATUS_CODES[r["status"]] for r in rows], dtype=np.int8),
                   values, b"".join(lines), np.cumsum([len(x) for x in lines], dtype=np.int64),
                   b"".join(csv_lines),
                   np.cumsum([len(x) for x in csv_lines], dtype=np.int64), recs)


def _number(v) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


# ---------------------------------------------------------------------------
# the compiled formatter


class _Program:
    """Operations of rows.c with their literal text."""

    def __init__(self, text: list):
        self.text = text      # shared literal pieces (list of bytes)
        self.ops: list = []

    def lit(self, s: str) -> None:
        data = s.encode("utf-8")
        if self.ops and self.ops[-1][0] == _TEXT:  # one literal
            op = self.ops[-1]
            joined = self.text[op[4]] + data
            self.text[op[4]] = joined
            self.ops[-1] = (_TEXT, 0, 0, len(joined), op[4])
        else:
            self.text.append(data)
            self.ops.append((_TEXT, 0, 0, len(data), len(self.text) - 1))

    def op(self, code: int, arg: int) -> None:
        self.ops.append((code, arg, 0, 0, -1))

    def compiled(self, offsets: list) -> np.ndarray:
        out = np.zeros((max(1, len(self.ops)), 4), dtype=np.int32)
        for j, (code, arg, _, length, piece) in enumerate(self.ops):
            out[j] = (code, arg, offsets[piece] if piece >= 0 else 0, length)
        return out

    def bound(self, n_numbers: int) -> int:
        """Bytes of a row at most, without the run's strings."""
        lits = sum(op[3] for op in self.ops if op[0] == _TEXT)
        nums = sum(1 for op in self.ops if op[0] in (_FLOAT, _FLOAT_JSON, _INTEGER))
        return lits + 32 * nums + 16 * sum(1 for op in self.ops if op[0] == _HASH)


class BlockFormat:
    """The row programs of one study's blocks on one worker (``worker``: its name).

    ``kinds`` are the kinds of the varied parameters' values, ``"int"`` or
    ``"float"`` (the JSON of ``1`` and ``1.0`` differ)."""

    def __init__(self, study, kinds: tuple, worker: str):
        self.names = list(study.parameter_names)
        self.kinds = tuple(kinds)
        text: list = []
        n_par = len(self.names)
        col = {name: 1 + j for j, name in enumerate(numeric_columns(study))}  # 0: index
        col["index"] = 0
        js = lambda s: json.dumps(s)  # noqa: E731 - keys and texts, escaped as json.dumps does

        def number(prog, name, json_form):
            j = col[name]
            if name == "index" or (name in self.names
                                   and self.kinds[self.names.index(name)] == "int"):
                prog.op(_INTEGER, j)
            else:
                prog.op(_FLOAT_JSON if json_form else _FLOAT, j)

        h = _Program(text)   # the hash text: json.dumps(sample, sort_keys, (",", ":"))
        h.lit("{")
        for k, name in enumerate(sorted(self.names)):
            h.lit(("," if k else "") + js(name) + ":")
            number(h, name, True)
        h.lit("}")
        j = _Program(text)   # the runs.jsonl line: the keys of run_one's row, in order
        j.lit('{"index": ')
        j.op(_INTEGER, 0)
        j.lit(', "param_hash": "')
        j.op(_HASH, 0)
        j.lit('", "status": ')
        j.op(_STRING, 0)
        j.lit(', "cause": ')
        j.op(_STRING, 1)
        j.lit(', "message": ')
        j.op(_STRING, 2)
        for name in [*self.names, *METRICS, *INFO_NUMBERS]:
            j.lit(f", {js(name)}: ")
            number(j, name, True)
        j.lit(f', "worker": {js(worker)}}}\n')
        c = _Program(text)   # the results.csv line: row_columns order
        for k, name in enumerate(row_columns(study)):
            if k:
                c.lit(",")
            if name in col:
                number(c, name, False)
            elif name == "status":
                c.op(_STRING, 3)
            elif name == "cause":
                c.op(_STRING, 4)
            elif name == "message":
                c.op(_STRING, 5)
            elif name == "param_hash":
                c.op(_HASH, 0)
            elif name == "worker":
                c.lit(csv_field(worker))
            else:  # pragma: no cover - row_columns and this program are one list
                raise ValueError(f"no column {name!r} in a block")
        c.lit("\r\n")
        offsets, pos = [], 0
        for piece in text:
            offsets.append(pos)
            pos += len(piece)
        self._text = b"".join(text)
        self._hash, self._json, self._csv = (p.compiled(offsets) for p in (h, j, c))
        self._n_ops = (len(h.ops), len(j.ops), len(c.ops))
        self._bounds = (h.bound(n_par), j.bound(0), c.bound(0))
        ok = [b'"ok"', b'""', b'""', b"ok", b"", b""]
        self._ok_strings = b"".join(ok)
        self._ok_len = np.array([len(s) for s in ok], dtype=np.int32)
        self._ok_off = np.concatenate([[0], np.cumsum(self._ok_len)[:-1]]).astype(np.int64)
        self.n_values = len(col)  # the index and the numeric columns
        self._local = threading.local()  # the output buffers of each thread (_buffers)

    def _buffers(self, capacity) -> list:
        """The two output buffers of :meth:`format` on this thread, at least ``capacity``
        bytes each: kept from call to call (not cleared: written over; the lines are copied
        out), so that a block's megabytes are not new pages to fault in each time.  Per
        thread: a Dask worker may format blocks on several threads at once."""
        bufs = getattr(self._local, "buffers", None)
        if bufs is None or any(len(b) < c for b, c in zip(bufs, capacity)):
            bufs = self._local.buffers = [np.empty(c, dtype=np.uint8) for c in capacity]
        return bufs

    def hashes(self, lib, values) -> list[str]:
        """The parameter hashes (:func:`tpsmc.sweep.study.param_hash`) of the rows of
        ``values`` (runs x (1 + numeric columns), only the parameter columns read)."""
        values = np.ascontiguousarray(values, dtype=np.float64)
        n = len(values)
        out = np.empty(16 * n, dtype=np.uint8)
        scratch = ctypes.create_string_buffer(self._bounds[0] + 1)
        got = lib.tpsmc_hash_rows(n, values.shape[1], values.ctypes.data, self._text,
                                  self._hash.ctypes.data, self._n_ops[0], self._bounds[0],
                                  scratch, out.ctypes.data)
        if got != 0:  # pragma: no cover - the bound is computed from the program
            raise RuntimeError("the hash text ran out of room")
        text = out.tobytes().decode("ascii")
        return [text[16 * r:16 * r + 16] for r in range(n)]

    def format(self, lib, index, values, strings=None):
        """``(jsonl, json_ends, csv, csv_ends)`` of the runs ``index`` with the number
        matrix ``values`` (runs x (1 + numeric columns): the index first).  ``strings``:
        ``{row: (status, cause, message)}`` of the runs that are not ok (the others are
        ok with no cause and no message)."""
        n = len(index)
        values = np.ascontiguousarray(values, dtype=np.float64)
        offs = np.broadcast_to(self._ok_off, (n, 6)).copy()
        lens = np.broadcast_to(self._ok_len, (n, 6)).copy()
        pool = self._ok_strings
        if strings:
            parts = [pool]
            pos = len(pool)
            for r, (status, cause, message) in strings.items():
                texts = [json.dumps(status), json.dumps(cause), json.dumps(message),
                         csv_field(status), csv_field(cause), csv_field(message)]
                for k, t in enumerate(texts):
                    data = t.encode("utf-8")
                    parts.append(data)
                    offs[r, k] = pos
                    lens[r, k] = len(data)
                    pos += len(data)
            pool = b"".join(parts)
        extra = int(lens.sum())
        scratch = ctypes.create_string_buffer(self._bounds[0] + 1)
        bounds = (self._bounds[1], self._bounds[2])
        capacity = (ctypes.c_longlong * 2)(*(n * b + extra + 1 for b in bounds))
        bufs = self._buffers(capacity)
        ends = [np.empty(n, dtype=np.int64) for _ in range(2)]
        progs = (ctypes.c_void_p * 2)(self._json.ctypes.data, self._csv.ctypes.data)
        got = lib.tpsmc_format_rows(
            n, values.shape[1], values.ctypes.data, 6, offs.ctypes.data, lens.ctypes.data,
            pool, self._text, self._hash.ctypes.data, self._n_ops[0], self._bounds[0], scratch,
            progs, (ctypes.c_int * 2)(self._n_ops[1], self._n_ops[2]),
            (ctypes.c_int * 2)(*bounds), (ctypes.c_void_p * 2)(*(b.ctypes.data for b in bufs)),
            capacity, (ctypes.c_void_p * 2)(*(e.ctypes.data for e in ends)))
        if got != 0:  # pragma: no cover - the bounds are computed from the programs
            raise RuntimeError("the row formatter ran out of room")
        size = [int(e[-1]) if n else 0 for e in ends]
        return bufs[0][:size[0]].tobytes(), ends[0], bufs[1][:size[1]].tobytes(), ends[1]


def format_block(lib, fmt: BlockFormat, index, values, status, strings, records=None) -> Block:
    """The :class:`Block` of runs ``index`` (``values``: runs x (1 + numeric columns),
    the index first; ``status``: codes; ``strings``: as :meth:`BlockFormat.format`)."""
    jsonl, json_ends, csv_bytes, csv_ends = fmt.format(lib, index, values, strings)
    return Block(np.asarray(index, dtype=np.int64), np.asarray(status, dtype=np.int8),
                 np.ascontiguousarray(values[:, 1:]), jsonl, json_ends, csv_bytes, csv_ends,
                 records or [])


def exact_column(values) -> tuple[np.ndarray, str] | None:
    """A parameter column as ``(float64 array, kind)`` when the compiled formatter writes
    its values as Python does (all ints below 2^53 in magnitude: "int"; all floats:
    "float"), else None."""
    if isinstance(values, np.ndarray) and values.dtype.kind in "iu":
        if len(values) and np.abs(values).max() >= _EXACT_INT:
            return None
        return values.astype(np.float64), "int"
    if isinstance(values, np.ndarray) and values.dtype.kind == "f":
        return values.astype(np.float64, copy=False), "float"
    seq = list(values)
    if all(type(v) is float for v in seq):
        return np.array(seq, dtype=np.float64), "float"
    if all(type(v) is int and abs(v) < _EXACT_INT for v in seq):
        return np.array(seq, dtype=np.float64), "int"
    return None


# ---------------------------------------------------------------------------
# the constants of rows.c


def _primes(n: int) -> list[int]:
    out, p = [], 2
    while len(out) < n:
        if all(p % d for d in out if d * d <= p):
            out.append(p)
        p += 1
    return out


def _iroot(x: int, k: int) -> int:
    """floor(x ** (1/k)) of a non-negative integer, exactly."""
    lo, hi = 0, 1 << (x.bit_length() // k + 1)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if mid ** k <= x:
            lo = mid
        else:
            hi = mid - 1
    return lo


#: The decimal exponents of the powers of ten rows.c needs (doubles' range).
POW10_RANGE = (-292, 324)


@functools.lru_cache(maxsize=1)
def c_tables() -> str:
    """The text of ``rows_tables.h``: for each ``e`` of :data:`POW10_RANGE`,
    ``g = ceil(10^e / 2^(floor(log2 10^e) + 1 - 128))`` (``2^127 <= g < 2^128``) as two
    64-bit halves and ``floor(log2 10^e)``; the SHA-256 round constants (the fractional
    parts of the cube roots of the first 64 primes) and initial hash (of the square roots
    of the first 8)."""
    his, los, logs = [], [], []
    for e in range(POW10_RANGE[0], POW10_RANGE[1] + 1):
        p = 10 ** abs(e)
        # floor(log2 10^e): 10^|e| is a power of two only for e = 0
        l2 = p.bit_length() - 1 if e >= 0 else -p.bit_length()
        shift = l2 + 1 - 128          # g = ceil(10^e / 2^shift)
        if e >= 0:
            gi = p << -shift if shift <= 0 else -((-p) >> shift)
        else:
            gi = -((-(1 << -shift)) // p)
        if not 2 ** 127 <= gi < 2 ** 128:  # pragma: no cover - by construction
            raise AssertionError(e)
        his.append(gi >> 64)
        los.append(gi & (2 ** 64 - 1))
        logs.append(l2)
    k = [_iroot(p << 96, 3) & 0xFFFFFFFF for p in _primes(64)]
    h0 = [_iroot(p << 64, 2) & 0xFFFFFFFF for p in _primes(8)]

    def u64(xs):
        return ",\n    ".join(", ".join(f"UINT64_C(0x{x:016x})" for x in xs[i:i + 3])
                              for i in range(0, len(xs), 3))

    def u32(xs):
        return ",\n    ".join(", ".join(f"0x{x:08x}u" for x in xs[i:i + 6])
                              for i in range(0, len(xs), 6))

    return (f"/* generated by tpsmc.sweep.blocks.c_tables: do not edit */\n"
            f"#define ROWS_POW10_MIN ({POW10_RANGE[0]})\n"
            f"static const uint64_t ROWS_POW10_HI[] = {{\n    {u64(his)}}};\n"
            f"static const uint64_t ROWS_POW10_LO[] = {{\n    {u64(los)}}};\n"
            f"static const int ROWS_POW10_LOG2[] = {{\n    "
            + ",\n    ".join(", ".join(str(x) for x in logs[i:i + 12])
                             for i in range(0, len(logs), 12)) + "};\n"
            f"static const uint32_t ROWS_SHA256_K[64] = {{\n    {u32(k)}}};\n"
            f"static const uint32_t ROWS_SHA256_H0[8] = {{\n    {u32(h0)}}};\n")
