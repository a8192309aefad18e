"""Result rows of a study: the incremental store, resume, the results files and the summary.

Layout of a study's output folder::

    OUT/
      .lock           held (an exclusive lock) by the one process writing the folder
      manifest.json   the study definition, its digest, the engine's content
                      hashes, the number of runs (written first)
      study.toml      a copy of the study file
      runs.jsonl      one JSON object per finished run, appended (flushed and
                      fsync'ed) as runs finish: the source of truth
      results.csv     every run once, sorted by index (written at the end, streamed
                      from runs.jsonl); results.parquet too when pyarrow is installed
      records/        the recorded trajectories (``[record]``), one CSV per run
      summary.json, summary.txt
      plots/*.png

A row holds ``index``, ``param_hash`` (hash of the run's varied values),
``status`` (ok / failed / diverged), ``cause`` (why it is not ok, :data:`CAUSES`),
``message``, the varied parameters, the metrics (:data:`tpsmc.runtime.metrics.METRICS`),
``elapsed`` (wall time of the run on its worker, s), ``sim_time`` (of the stepping
alone), ``t_end`` (time reached) and ``worker``.

Nothing here holds all rows in memory: the store keeps one byte per run (done or not)
and the file offset of its row; the results files, the summary and the plots read the
rows back from ``runs.jsonl`` in index order.

Every file is written by the rules of :mod:`tpsmc.output`: no symbolic link inside the
folder is followed (a link where a file or subfolder is to be written is refused, naming
it), files appear by a rename of a temporary file, and a write that fails (no space left)
is an :class:`tpsmc.output.OutputError` naming the file.  ``runs.jsonl`` is cut back to its
last complete row when an append fails, so the study can be completed with resume once the
disk has room: every run exactly once, no row lost.

Resume reads ``runs.jsonl``, drops a truncated last line (a run that was being written
when the process died), checks that every row is a complete row of the same study
(manifest digest, index, parameter hash, every column, a known status) and marks those
runs done; the study then runs only the others.
"""

from __future__ import annotations

import contextlib
import csv
import datetime as _dt
import errno
import io
import json
import math
import operator
import os
import socket
import stat
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..runtime.errors import clipped, shown
from ..output import OutputError, OutputFolder, atomic_file, output_error
from .blocks import Block, numeric_columns, row_columns
from .study import Study, StudyError, param_hash

__all__ = ["ResultStore", "StudyResult", "StudyLock", "RowSequence", "row_columns",
           "write_record", "STATUSES", "CAUSES", "FORMAT_VERSION"]

FORMAT_VERSION = 2
STATUSES = ("ok", "failed", "diverged")
#: Why a run is not ok (its ``cause``) -> the status it gives; "" for an ok run.
CAUSES = {
    "": "ok",
    "diverged": "diverged",   # the FMUs (log category logDiverged) or the library (typed
                              # errors) report that the loop diverged
    "bound": "diverged",      # the state left |x_i| <= divergence_bound (or became non-finite)
    "setup": "failed",        # the run could not be set up: start values, initialization
    "error": "failed",        # another failure during the run (e.g. a refused step)
    "worker": "failed",       # the worker process died in the run, or its task failed
}
#: The files and subfolders of a study folder (checked when the folder is opened).
_FOLDERS = ("fmus", "plots", "records")
#: This session's results.csv lines, block by block (removed when the study closes).
_PART = ".results.csv.part"
_WRITTEN = ("manifest.json", "study.toml", "runs.jsonl", "results.csv", "results.parquet",
            "summary.json", "summary.txt") + _FOLDERS


def _manifest(study: Study, engine_info: dict) -> dict:
    import hashlib

    body = {"study": study.to_dict(), "engine": engine_info}
    digest = hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()
    return {"format": FORMAT_VERSION, "digest": digest, "n_runs": len(study), **body}


def _diff_keys(old: dict, new: dict, prefix="") -> list[str]:
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k), new.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _diff_keys(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}")
    return out


# ---------------------------------------------------------------------------
# one writer per folder

_LOCKED: set = set()


class StudyLock:
    """An exclusive lock on a study folder, held for the life of the study.

    A POSIX record lock (``fcntl.lockf``) on ``OUT/.lock``: released when the holder
    exits, however it exits, and not inherited by the worker processes it forks.  The
    file holds the holder's pid, host and start time, which a refused process reports.
    ``folder`` is the study folder (an :class:`tpsmc.output.OutputFolder` or a path); the
    lock file is opened without following a link.
    """

    def __init__(self, folder):
        self._folder = folder if isinstance(folder, OutputFolder) else None
        self.path = (folder.path if self._folder is not None else Path(folder)) / ".lock"
        self._f = None

    def acquire(self) -> "StudyLock":
        import fcntl

        key = str(self.path.resolve())
        if self._folder is not None:
            f = self._folder.open_update(".lock")
        else:
            with OutputFolder(self.path.parent, create=False) as folder:
                f = folder.open_update(".lock")
        try:
            if key in _LOCKED:
                raise BlockingIOError
            fcntl.lockf(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except (BlockingIOError, PermissionError):
            f.seek(0)
            text = f.read()
            f.close()
            try:
                info = json.loads(text)
                who = (f"process {info['pid']} on {info['host']} (started {info['started']})")
            except (ValueError, KeyError, TypeError):
                who = "another process"
            raise StudyError(f"the study folder {shown(str(self.path.parent), 120)} is in use "
                             f"by {who}: "
                             f"one process writes a study folder at a time; wait for it to "
                             f"finish (or stop it), then --resume") from None
        try:
            f.seek(0)
            f.truncate()
            f.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                                "started": _dt.datetime.now().isoformat(timespec="seconds")}))
            f.flush()
        except OSError as exc:
            f.close()
            raise output_error(self.path, exc) from None
        self._f = f
        _LOCKED.add(key)
        return self

    def release(self) -> None:
        if self._f is not None:
            _LOCKED.discard(str(self.path.resolve()))
            self._f.close()  # closing releases the record lock
            self._f = None


# ---------------------------------------------------------------------------
# the store


class _SampleHashes:
    """:func:`tpsmc.sweep.study.param_hash` of a study's runs by index, computed a chunk of
    consecutive runs at a time (a few chunks kept: the rows of a study folder come block by
    block): by the compiled row formatter where it writes the values as Python does
    (:func:`tpsmc.sweep.blocks.exact_column`) and the driver is at hand, else in Python."""

    def __init__(self, study: Study, chunk: int = 4096, keep: int = 8):
        self.study, self.chunk, self.keep = study, chunk, keep
        self._chunks: dict = {}
        self._compiled = None  # (driver, {kinds: BlockFormat}), False: Python only

    def hash_of(self, index: int) -> str:
        lo = index - index % self.chunk
        hashes = self._chunks.pop(lo, None)
        if hashes is None:
            hashes = self._hashes(lo, min(lo + self.chunk, len(self.study)))
            if len(self._chunks) >= self.keep:
                self._chunks.pop(next(iter(self._chunks)))
        self._chunks[lo] = hashes  # the most recent last
        return hashes[index - lo]

    def _hashes(self, lo: int, hi: int) -> list[str]:
        from .blocks import BlockFormat, exact_column

        if self._compiled is None:
            try:
                from .fast import load_driver

                self._compiled = (load_driver(), {})
            except Exception:  # noqa: BLE001 - no compiler, no driver: hashed in Python
                self._compiled = False
        columns = [exact_column(c) for c in self.study.sample_columns(np.arange(lo, hi))]
        if self._compiled and all(c is not None for c in columns):
            lib, formats = self._compiled
            kinds = tuple(kind for _, kind in columns)
            fmt = formats.get(kinds)
            if fmt is None:
                fmt = formats[kinds] = BlockFormat(self.study, kinds, "")
            values = np.zeros((hi - lo, fmt.n_values))
            for j, (col, _) in enumerate(columns):
                values[:, 1 + j] = col
            return fmt.hashes(lib, values)
        return [param_hash(s) for s in self.study.samples_range(lo, hi)]


class ResultStore:
    """The output folder of one study (see the module docstring).

    Parameters
    ----------
    out_dir : path
    study : Study
    engine_info : dict
        Content hashes of what the runs depend on besides the study (FMU or
        scenario hashes); part of the manifest digest.
    """

    def __init__(self, out_dir, study: Study, engine_info: dict):
        self.out_dir = Path(out_dir)
        self.study = study
        self.manifest = _manifest(study, engine_info)
        self.runs_path = self.out_dir / "runs.jsonl"
        self.manifest_path = self.out_dir / "manifest.json"
        self.n_runs = len(study)
        self.folder: OutputFolder | None = None
        self._file = None
        self._end = 0                                       # size of runs.jsonl
        self._offsets = np.full(self.n_runs, -1, dtype=np.int64)  # each run's row in it
        self._counts = {s: 0 for s in STATUSES}
        self._lock = None
        # the numbers and the status of every run done (read by the summary and the plots
        # without parsing the rows again); untouched pages of runs not done cost nothing
        self._names = numeric_columns(study)
        self._values = np.empty((self.n_runs, len(self._names)))
        self._status = np.zeros(self.n_runs, dtype=np.int8)
        self._part = None         # this session's results.csv lines, block by block
        self._parts: list = []    # (first index, offset in the part file, index, csv_ends)
        self._ordered = True      # each part ascending, the parts apart (no resumed rows)
        self._part_end = 0

    # -- opening -------------------------------------------------------------
    def open(self, *, resume: bool = False, overwrite: bool = False) -> int:
        """Create (or, with ``resume``, reopen) the folder and take its lock; return the
        number of runs already done.

        Raises
        ------
        StudyError
            The folder is in use by another process, holds another study or results
            without ``resume``, or the study changed since it was started.
        tpsmc.output.OutputError
            A symbolic link inside the folder where tpsmc writes, a folder that cannot be
            written.
        """
        if resume and overwrite:
            raise StudyError("resume and overwrite exclude each other")
        where = shown(str(self.out_dir), 120)
        if resume and not self.out_dir.is_dir():
            raise StudyError(f"nothing to resume in {where}: no such folder (start the "
                             f"study without --resume)")
        self.folder = OutputFolder(self.out_dir)
        try:
            if resume and not self._present("manifest.json"):
                raise StudyError(f"nothing to resume in {where}: it has no manifest.json "
                                 f"(start the study without --resume)")
            self._lock = StudyLock(self.folder).acquire()
            for name in _WRITTEN:  # refused up front, not after the runs
                self._present(name, folder=name in _FOLDERS)
            exists = self._present("manifest.json") or self._present("runs.jsonl")
            self.folder.unlink(_PART)  # of a study that was killed
            if resume:
                done = self._check_and_load()
            else:
                if exists and not overwrite:
                    raise StudyError(f"{where} already holds study results; use --resume "
                                     f"to complete them, --overwrite to start over, or "
                                     f"another --out folder")
                for name in ("runs.jsonl", "results.csv", "results.parquet", "summary.json",
                             "summary.txt"):
                    self.folder.unlink(name)
                for sub, pattern in (("plots", ".png"), ("records", ".csv")):
                    if self.folder.exists(sub):
                        with self.folder.folder(sub) as d:
                            for name in d.names():
                                if name.endswith(pattern):
                                    d.unlink(name)
                self._write_manifest()
                done = 0
            self._file = self.folder.open_append("runs.jsonl")
            self._end = os.fstat(self._file.fileno()).st_size
        except BaseException:
            self.close()
            raise
        return done

    def _present(self, name: str, *, folder: bool = False) -> bool:
        """Whether the study folder holds the file (or the subfolder) ``name``; a link
        there, or a file of the other kind, is refused."""
        st = self.folder.lstat(name)
        if st is None:
            return False
        if stat.S_ISLNK(st.st_mode):
            raise output_error(self.out_dir / name, OSError(errno.ELOOP, "symbolic link"))
        if stat.S_ISDIR(st.st_mode) != folder or not (folder or stat.S_ISREG(st.st_mode)):
            kind = "folder" if folder else "regular file"
            raise OutputError(f"{shown(str(self.out_dir / name), 120)} is not a {kind}: the "
                              f"study writes its {name} there; remove it or choose another "
                              f"output folder")
        return True

    def _write_manifest(self):
        m = dict(self.manifest)
        m["created"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        self.folder.write_text("manifest.json", json.dumps(m, indent=2) + "\n")
        src = self.study.source
        if src is not None and Path(src).is_file():
            self.folder.write_bytes("study.toml", Path(src).read_bytes())

    def _check_row(self, row, lineno: int) -> str | None:
        """Why ``row`` (parsed JSON) is not a complete row of this study, or None."""
        if not isinstance(row, dict):
            return "not a JSON object"
        missing = [c for c in row_columns(self.study) if c not in row]
        if missing:
            return f"an incomplete run row (missing {missing[:6]})"
        if row["status"] not in STATUSES:
            return f"status {row['status']!r} is not one of {list(STATUSES)}"
        return None

    def _check_and_load(self) -> int:
        try:
            old = json.loads(self.folder.read_bytes("manifest.json").decode("utf-8"))
        except (OSError, ValueError, RecursionError) as exc:
            if isinstance(exc, OutputError):
                raise
            raise StudyError(f"cannot read {shown(str(self.manifest_path), 120)}: "
                             f"{clipped(str(exc), 120)}") from None
        if not isinstance(old, dict):
            raise StudyError(f"{shown(str(self.manifest_path), 120)} is not a study manifest")
        if old.get("format") != FORMAT_VERSION:
            raise StudyError(f"{str(self.manifest_path)!r} has format {old.get('format')!r}, "
                             f"this version writes {FORMAT_VERSION}")
        if old.get("digest") != self.manifest["digest"]:
            changed = _diff_keys({"study": old.get("study", {}), "engine": old.get("engine", {})},
                                 {"study": self.manifest["study"],
                                  "engine": self.manifest["engine"]})
            raise StudyError(
                f"cannot resume {str(self.out_dir)!r}: the study changed since it was started "
                f"(differs in: {', '.join(changed) or 'digest'}); restore the original study "
                f"file and FMUs, or start a new study with another --out folder")
        if not self._present("runs.jsonl"):
            return 0
        n = self.n_runs
        done = dropped = 0
        needs_rewrite = False
        samples = _SampleHashes(self.study)
        cells = operator.itemgetter(*row_columns(self.study))  # a row's CSV fields
        numbers = operator.itemgetter(*self._names)
        scan = json.JSONDecoder().scan_once  # one row from a line's start (C), see below
        lines: list = []  # this chunk's CSV lines (str), written as one part
        chunk: list = []  # and their run indices
        writer = csv.writer(_Lines(lines))
        with self.folder.open_read("runs.jsonl") as f:
            size = os.fstat(f.fileno()).st_size
            lineno, pos = 0, 0
            for raw in f:
                lineno += 1
                start, pos = pos, pos + len(raw)
                complete = raw.endswith(b"\n")
                row = None
                if complete:  # the common case: one JSON object that ends at the newline
                    try:
                        text = raw.decode("utf-8")
                        row, stop = scan(text, 0)
                        if stop != len(text) - 1:
                            row = None
                    except (UnicodeDecodeError, ValueError, StopIteration, RecursionError):
                        row = None
                if row is None:  # anything else: json.loads of the line, as it reads it
                    if not raw.strip():
                        needs_rewrite = True
                        continue
                    try:
                        row = json.loads(raw)
                    except (ValueError, RecursionError):
                        row = None
                problem = "not a run row" if row is None else self._check_row(row, lineno)
                if problem is not None or not complete:
                    if pos >= size:  # the last line: a write cut short when the process died
                        dropped += 1
                        needs_rewrite = True
                        continue
                    raise self._corrupt(lineno, problem or "cut short", raw)
                index, phash = row["index"], row["param_hash"]
                if not (isinstance(index, int) and not isinstance(index, bool)
                        and 0 <= index < n):
                    self._not_a_run(lineno, index, phash)
                if self._offsets[index] >= 0:
                    dropped += 1
                    needs_rewrite = True
                    continue
                if phash != samples.hash_of(index):
                    self._not_a_run(lineno, index, phash)
                self._offsets[index] = start
                self._counts[row["status"]] += 1
                self._status[index] = STATUSES.index(row["status"])
                values = numbers(row)
                if not set(map(type, values)) <= _NUMBER_TYPES:  # bools, texts: nan
                    values = [_number(v) for v in values]
                try:
                    self._values[index] = values
                except OverflowError:  # an integer beyond the doubles
                    raise self._corrupt(lineno, "a number beyond the range of a double",
                                        raw) from None
                writer.writerow(cells(row))  # csv writes a float as its repr
                chunk.append(index)
                done += 1
                if len(chunk) == _LOAD_CHUNK:
                    self._append_part(np.array(chunk, dtype=np.int64), lines)
                    chunk.clear()
                    lines.clear()
        if chunk:
            self._append_part(np.array(chunk, dtype=np.int64), lines)
        if needs_rewrite:
            self._rewrite()
        return done

    def _append_part(self, index, lines) -> None:
        """The CSV lines (str) of the runs ``index`` (loaded by resume, in runs.jsonl's
        order) into this session's part of results.csv."""
        data = [line.encode("utf-8") for line in lines]
        self._write_part(b"".join(data), index, np.cumsum([len(x) for x in data],
                                                           dtype=np.int64))
        self._ordered = False

    def _write_part(self, data, index, ends) -> None:
        """Append the CSV lines ``data`` of the runs ``index`` (line ends ``ends``) to this
        session's part of results.csv and record where they are."""
        if self._part is None:
            self._part = self.folder.open_append(_PART)
        buf = memoryview(data)
        try:
            while buf:
                buf = buf[self._part.write(buf):]
        except OSError as exc:
            raise output_error(self.out_dir / _PART, exc) from None
        self._parts.append((int(index[0]), self._part_end, index, ends))
        self._part_end += len(data)

    def _corrupt(self, lineno: int, problem: str, raw: bytes) -> StudyError:
        return StudyError(f"{shown(str(self.runs_path), 120)} line {lineno} is corrupt "
                          f"({problem}): {shown(raw)}; restore it, or start the study again "
                          f"with --overwrite")

    def _not_a_run(self, lineno, index, phash):
        raise StudyError(f"{shown(str(self.runs_path), 120)} line {lineno}: run "
                         f"{shown(index)} with parameter hash {shown(phash)} is "
                         f"not a run of this study")

    def _rewrite(self) -> None:
        """runs.jsonl again with only the kept rows (offsets updated), streamed."""
        offsets = self._offsets.copy()
        with self.folder.open_read("runs.jsonl") as src, \
                self.folder.atomic("runs.jsonl") as dst:
            done = np.flatnonzero(self._offsets >= 0)
            order = done[np.argsort(self._offsets[done], kind="stable")].tolist()
            for i in order:
                off = int(self._offsets[i])
                src.seek(off)
                line = src.readline()
                offsets[i] = dst.tell()
                dst.write(line if line.endswith(b"\n") else line + b"\n")
            dst.flush()
            os.fsync(dst.fileno())
        self._offsets = offsets  # only once the new file is in place

    # -- state -----------------------------------------------------------------
    def is_done(self, index: int) -> bool:
        return bool(self._offsets[index] >= 0)

    def pending(self, chunk: int = 1 << 16):
        """The indices of the runs not done, in order (a generator)."""
        for a in range(0, self.n_runs, chunk):
            yield from (np.flatnonzero(self._offsets[a:a + chunk] < 0) + a).tolist()

    @property
    def n_done(self) -> int:
        return sum(self._counts.values())

    def counts(self) -> dict:
        return dict(self._counts)

    # -- writing -------------------------------------------------------------
    def append(self, rows) -> None:
        """Append finished rows (dicts) and make them durable: :meth:`append_block` of their
        :meth:`tpsmc.sweep.blocks.Block.from_rows`."""
        rows = list(rows)
        if rows:
            self.append_block(Block.from_rows(self.study, rows))

    def append_block(self, block) -> None:
        """Append a finished :class:`~tpsmc.sweep.blocks.Block` and make it durable (one
        write and one fsync of its lines); its CSV lines go to this session's part of
        ``results.csv``.

        All or nothing: when a write or the fsync fails (no space left), the file is cut
        back to its last complete row and the rows count as not done (resume runs them
        again); the error is an :class:`tpsmc.output.OutputError` naming the file."""
        if self._file is None:
            raise RuntimeError("ResultStore.append before open()")
        if not len(block):
            return
        if (self._offsets[block.index] >= 0).any():  # pragma: no cover - submitted once
            raise RuntimeError("a run was returned twice")
        data = memoryview(block.jsonl)
        fd = self._file.fileno()
        try:
            while data:
                data = data[os.write(fd, data):]
            os.fsync(fd)
        except OSError as exc:
            try:
                os.ftruncate(fd, self._end)
            except OSError:  # resume drops a last line cut short
                pass
            raise output_error(self.runs_path, exc) from None
        starts = np.concatenate(([0], block.json_ends[:-1]))
        self._offsets[block.index] = self._end + starts
        self._end += len(block.jsonl)
        for name, k in zip(STATUSES, np.bincount(block.status, minlength=len(STATUSES))):
            self._counts[name] += int(k)
        self._status[block.index] = block.status
        self._values[block.index] = block.values
        self._write_part(block.csv, block.index, block.csv_ends)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        if self._part is not None:
            self._part.close()
            self._part = None
            with contextlib.suppress(OSError):
                self.folder.unlink(_PART)
        if self._lock is not None:
            self._lock.release()
            self._lock = None
        if self.folder is not None:
            self.folder.close()
            self.folder = None

    # -- reading ---------------------------------------------------------------
    def rows(self):
        """A :class:`RowSequence` over the rows done (by index)."""
        return RowSequence(self.runs_path, self._offsets)

    def column(self, name: str):
        """Column ``name`` of the runs done, in index order, from the numbers kept per
        block (floats; ``status`` as an object array), or None for the text columns."""
        done = self._offsets >= 0
        if name == "status":
            return np.array(STATUSES, dtype=object)[self._status[done]]
        if name in self._names:
            return self._values[done, self._names.index(name)]
        return None

    def write_csv(self, path=None) -> Path:
        """Every row once, sorted by index, in :func:`row_columns` order, copied from the
        CSV lines of this session's blocks and of the rows resume loaded (formatted as it
        read them)."""
        cols = row_columns(self.study)
        header = io.StringIO()
        csv.writer(header).writerow(cols)
        with self._atomic(path, "results.csv", "wb") as (f, path):
            f.write(header.getvalue().encode("utf-8"))
            parts = sorted(self._parts, key=lambda p: p[0])
            if not parts:
                return path
            with contextlib.ExitStack() as stack:
                src = stack.enter_context(self.folder.open_read(_PART))
                if self._ordered:  # the blocks of one session: copied block by block
                    for _, off, index, ends in parts:
                        src.seek(off)
                        f.write(src.read(int(ends[-1])))
                    return path
                self._merge_csv(f, src, parts)
        return path

    def _merge_csv(self, f, src, parts) -> None:
        """The rows of the parts in index order: each stretch of consecutive runs that are
        consecutive lines of one part copied at once."""
        part_of = np.full(self.n_runs, -1, dtype=np.int64)
        pos_of = np.zeros(self.n_runs, dtype=np.int64)
        for k, (_, _, index, _) in enumerate(parts):
            part_of[index] = k
            pos_of[index] = np.arange(len(index))
        done = np.flatnonzero(self._offsets >= 0)
        which = part_of[done]
        if (which < 0).any():  # pragma: no cover - every row done is in a part
            raise RuntimeError("a run done has no line in the parts of results.csv")
        cut = np.flatnonzero((np.diff(which) != 0) | (np.diff(pos_of[done]) != 1)) + 1
        for seg in np.split(done, cut):
            _, off, _, ends = parts[int(part_of[seg[0]])]
            a, b = int(pos_of[seg[0]]), int(pos_of[seg[-1]])
            start = int(ends[a - 1]) if a else 0
            src.seek(off + start)
            f.write(src.read(int(ends[b]) - start))

    @contextlib.contextmanager
    def _atomic(self, path, default: str, mode: str, **kw):
        """``(file, path)``: the results file ``default`` of the folder, or ``path``,
        written atomically (:mod:`tpsmc.output`)."""
        if path is None:
            with self.folder.atomic(default, mode, **kw) as f:
                yield f, self.out_dir / default
        else:
            with atomic_file(path, mode, **kw) as f:
                yield f, Path(path)

    def write_parquet(self, path=None, batch: int = 8192) -> Path | None:
        """``results.parquet`` (the columns of the CSV) when pyarrow is importable, written
        in batches of ``batch`` rows; None without pyarrow."""
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            return None
        cols = row_columns(self.study)
        text = {"status", "worker", "param_hash", "cause", "message"}
        ints = {"index"} | {p.name for p in self.study.parameters
                            if p.integer or (p.values is not None
                                             and all(isinstance(v, int) for v in p.values))}
        schema = pa.schema([(c, pa.string() if c in text else
                             pa.int64() if c in ints else pa.float64()) for c in cols])
        with self._atomic(path, "results.parquet", "wb") as (f, path), \
                pq.ParquetWriter(f, schema) as writer:
            chunk = []
            for row in self.rows():
                chunk.append(row)
                if len(chunk) >= batch:
                    writer.write_table(_arrow_table(pa, schema, cols, chunk))
                    chunk = []
            if chunk:
                writer.write_table(_arrow_table(pa, schema, cols, chunk))
        return path


def _arrow_table(pa, schema, cols, rows):
    data = {c: [r.get(c) for r in rows] for c in cols}
    return pa.Table.from_pydict(data, schema=schema)


def _number(v) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


#: Rows loaded by resume per part of results.csv.
_LOAD_CHUNK = 4096
#: The types of a row's numbers that are stored as they are (others: :func:`_number`).
_NUMBER_TYPES = {float, int}


class _Lines:
    """A file for :func:`csv.writer` that keeps each row's line (the writer writes a row
    in one call)."""

    def __init__(self, lines: list):
        self.write = lines.append


class RowSequence:
    """The rows of a study folder by run index, read from ``runs.jsonl`` on demand (a
    sequence: ``len``, indexing, iteration in index order); only the runs done."""

    def __init__(self, runs_path, offsets):
        self.runs_path = Path(runs_path)
        offsets = np.asarray(offsets, dtype=np.int64)
        self._index = np.flatnonzero(offsets >= 0)
        self._offsets = offsets[self._index]

    def __len__(self) -> int:
        return len(self._index)

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[j] for j in range(*k.indices(len(self)))]
        if k < 0:
            k += len(self)
        if not 0 <= k < len(self):
            raise IndexError("row index out of range")
        with open(self.runs_path, "rb") as f:
            f.seek(int(self._offsets[k]))
            return json.loads(f.readline())

    def __iter__(self):
        with open(self.runs_path, "rb") as f:
            for off in self._offsets.tolist():
                f.seek(off)
                yield json.loads(f.readline())

    def __eq__(self, other):
        return list(self) == list(other)


@dataclass
class StudyResult:
    """Rows of a finished (or resumed) study and its summary.

    Attributes
    ----------
    study : Study
    rows : sequence of dict
        One per run, sorted by index (a :class:`RowSequence` reading ``runs.jsonl`` on
        demand, or a list).
    out_dir : Path or None
    wall_time : float
        Wall time (s) of this invocation (excluding runs done before a resume).
    n_workers : int
    n_new : int
        Runs executed by this invocation.
    files : dict
        Paths written (csv, parquet, summary, plots).
    timings : dict
        Wall times (s) of this invocation: ``prepare`` (study, FMUs or scenario,
        output folder), ``cluster`` (start or connect, wait for a worker),
        ``first_row`` (from the start of :func:`~tpsmc.sweep.run_study` to the first
        row written), ``execute`` (first task submitted to last row written),
        ``finalize`` (results files, summary, plots).
    """

    study: Study
    rows: object
    out_dir: Path | None = None
    wall_time: float = 0.0
    n_workers: int = 0
    n_new: int = 0
    files: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    _columns: dict = field(default_factory=dict, repr=False)
    _counts: dict | None = field(default=None, repr=False)
    _source: object = field(default=None, repr=False)
    """``source(name)``: a column kept by the study (:meth:`ResultStore.column`) or None."""

    def counts(self) -> dict:
        if self._counts is None:
            c = {s: 0 for s in STATUSES}
            for s in self.array("status"):
                c[s] = c.get(s, 0) + 1
            self._counts = c
        return dict(self._counts)

    def column(self, name: str) -> list:
        return [r.get(name) for r in self.rows]

    def array(self, name: str) -> np.ndarray:
        """Column ``name`` of every row as an array (floats; "status" and other text as
        an object array), read once and kept."""
        if name not in self._columns and self._source is not None:
            kept = self._source(name)
            if kept is not None:
                self._columns[name] = kept
        if name not in self._columns:
            values = [r.get(name) for r in self.rows]
            if name in ("status", "cause", "message", "worker", "param_hash"):
                self._columns[name] = np.array(values, dtype=object)
            else:
                self._columns[name] = np.array(
                    [float(v) if isinstance(v, (int, float)) and not isinstance(v, bool)
                     else math.nan for v in values], dtype=float)
        return self._columns[name]

    def ranked(self, metric: str | None = None, sense: str | None = None) -> list[dict]:
        """The ok rows with a finite ``metric``, best first."""
        metric = metric or self.study.objective
        sense = sense or self.study.sense
        order = self._ranked_indices(metric, sense)
        rows = self.rows
        return [rows[int(k)] for k in order]

    def _ranked_indices(self, metric, sense, limit=None) -> list:
        z = self.array(metric)
        ok = (self.array("status") == "ok") & np.isfinite(z)
        idx = np.flatnonzero(ok)
        key = z[idx] if sense == "min" else -z[idx]
        if limit is not None and len(key) > limit:  # the limit best, ties by index
            kth = np.partition(key, limit - 1)[limit - 1]
            keep = key <= kth
            idx, key = idx[keep], key[keep]
            return idx[np.lexsort((idx, key))][:limit].tolist()
        order = np.lexsort((idx, key))
        return idx[order].tolist()

    def summary(self, n_best: int = 3) -> dict:
        """Counts, and the best and worst runs by the study's objective (streamed: the
        objective and the status are read as arrays, the rows shown one by one)."""
        objective, sense = self.study.objective, self.study.sense
        n_ok = int(((self.array("status") == "ok") & np.isfinite(self.array(objective))).sum())
        n_best = min(n_best, max(1, n_ok // 2))
        names = self.study.parameter_names
        rows = self.rows
        brief = lambda r: {"index": r["index"], "value": r[objective],  # noqa: E731
                           "parameters": {k: r[k] for k in names}}
        best = [brief(rows[k]) for k in self._ranked_indices(objective, sense, n_best)]
        worst = [brief(rows[k]) for k in self._ranked_indices(
            objective, "max" if sense == "min" else "min", n_best)] if n_ok else []
        failures = []
        for k in np.flatnonzero(self.array("status") != "ok")[:10]:
            r = rows[int(k)]
            failures.append({"index": r["index"], "status": r["status"],
                             "cause": r.get("cause", ""), "message": r["message"]})
        return {
            "study": self.study.name, "n_runs": len(self.rows), "counts": self.counts(),
            "objective": objective, "sense": sense, "best": best, "worst": worst,
            "wall_time": self.wall_time, "n_workers": self.n_workers, "n_new": self.n_new,
            "failures": failures,
        }

    def summary_text(self, n_best: int = 3) -> str:
        s = self.summary(n_best)
        c = s["counts"]
        lines = [f"study {s['study']!r}: {s['n_runs']} runs: {c['ok']} ok, {c['failed']} failed, "
                 f"{c['diverged']} diverged"
                 + (f" ({s['n_new']} run now on {s['n_workers']} worker(s) in "
                    f"{s['wall_time']:.1f} s)" if s["n_new"] else "")]
        arrow = "lowest" if s["sense"] == "min" else "highest"
        if s["best"]:
            lines.append(f"best by {s['objective']} ({arrow} first):")
            lines += [f"  run {b['index']:>5}: {s['objective']} = {b['value']:.6g}  "
                      + _params_text(b["parameters"]) for b in s["best"]]
            lines.append(f"worst by {s['objective']}:")
            lines += [f"  run {b['index']:>5}: {s['objective']} = {b['value']:.6g}  "
                      + _params_text(b["parameters"]) for b in s["worst"]]
        else:
            lines.append(f"no ok run with a finite {s['objective']}")
        if s["failures"]:
            lines.append("first runs not ok:")
            lines += [f"  run {f['index']:>5} {f['status']}: {_one_line(f['message'])}"
                      for f in s["failures"][:5]]
        return "\n".join(lines)


def _one_line(message: str, limit: int = 400) -> str:
    text = " | ".join(part.strip() for part in message.splitlines() if part.strip())
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _params_text(p: dict) -> str:
    return ", ".join(f"{k} = {v:.6g}" if isinstance(v, float) else f"{k} = {v}"
                     for k, v in p.items())


def write_record(records, index: int, table, columns) -> Path:
    """``records/run_<index>.csv``: the recorded trajectory of run ``index`` (``time`` and
    ``columns``), written atomically.  ``records`` is the folder (an
    :class:`tpsmc.output.OutputFolder`, e.g. ``OutputFolder(OUT).folder("records")``, or
    the study folder ``OUT`` as a path)."""
    if not isinstance(records, OutputFolder):
        with OutputFolder(records) as out, out.folder("records") as folder:
            return write_record(folder, index, table, columns)
    name = f"run_{int(index):07d}.csv"
    cols = ["time", *columns]
    with records.atomic(name, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for row in zip(*(np.asarray(table[c]).tolist() for c in cols)):
            w.writerow([repr(v) for v in row])
    return records.path / name

