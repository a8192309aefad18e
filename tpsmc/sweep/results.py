"""Result rows of a study: the incremental store, resume, CSV and the summary.

Layout of a study's output folder::

    OUT/
      manifest.json   the study definition, its digest, the engine's content
                      hashes, the number of runs (written first)
      study.toml      a copy of the study file
      runs.jsonl      one JSON object per finished run, appended (flushed and
                      fsync'ed) as runs finish: the source of truth
      results.csv     every run once, sorted by index (written at the end)
      summary.json, summary.txt
      plots/*.png

A row holds ``index``, ``param_hash`` (hash of the run's varied values),
``status`` (ok / failed / diverged), ``message``, the varied parameters,
the metrics (:data:`tpsmc.metrics.METRICS`), ``elapsed`` (wall time of the
run on its worker, s), ``sim_time`` (of the stepping alone), ``t_end``
(time reached) and ``worker``.

Resume reads ``runs.jsonl``, drops a truncated last line (a run that was
being written when the process died), checks that every row belongs to the
same study (manifest digest, index and parameter hash) and returns the rows
done; the study then runs only the others.
"""

from __future__ import annotations

import csv
import datetime as _dt
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

from ..metrics import METRICS
from .study import Study, StudyError, param_hash

__all__ = ["ResultStore", "StudyResult", "row_columns", "STATUSES", "FORMAT_VERSION"]

FORMAT_VERSION = 1
STATUSES = ("ok", "failed", "diverged")
_INFO_COLUMNS = ["elapsed", "sim_time", "t_end", "worker", "param_hash", "message"]


def row_columns(study: Study) -> list[str]:
    """CSV column order: index, status, parameters, metrics, run information."""
    return ["index", "status", *study.parameter_names, *METRICS, *_INFO_COLUMNS]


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
        self._file = None
        self._hashes = [param_hash(s) for s in study.samples()]

    # -- opening -------------------------------------------------------------
    def open(self, *, resume: bool = False, overwrite: bool = False) -> dict:
        """Create (or, with ``resume``, reopen) the folder; return the rows done ``{index: row}``.

        Raises
        ------
        StudyError
            The folder holds another study or results without ``resume``, or
            the study changed since it was started.
        """
        if resume and overwrite:
            raise StudyError("resume and overwrite exclude each other")
        exists = self.manifest_path.exists() or self.runs_path.exists()
        if resume:
            if not self.manifest_path.exists():
                raise StudyError(f"nothing to resume in {str(self.out_dir)!r}: it has no "
                                 f"manifest.json (start the study without --resume)")
            done = self._check_and_load()
        else:
            if exists and not overwrite:
                raise StudyError(f"{str(self.out_dir)!r} already holds study results; use "
                                 f"--resume to complete them, --overwrite to start over, or "
                                 f"another --out folder")
            self.out_dir.mkdir(parents=True, exist_ok=True)
            stale = [self.out_dir / n for n in ("runs.jsonl", "results.csv", "summary.json",
                                                 "summary.txt")]
            stale += sorted((self.out_dir / "plots").glob("*.png"))
            for p in stale:
                if p.exists():
                    p.unlink()
            self._write_manifest()
            done = {}
        self._file = open(self.runs_path, "a", encoding="utf-8")
        return done

    def _write_manifest(self):
        m = dict(self.manifest)
        m["created"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        tmp = self.manifest_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(m, indent=2) + "\n", encoding="utf-8")
        os.replace(tmp, self.manifest_path)
        src = self.study.source
        if src is not None and Path(src).is_file():
            (self.out_dir / "study.toml").write_bytes(Path(src).read_bytes())

    def _check_and_load(self) -> dict:
        try:
            old = json.loads(self.manifest_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise StudyError(f"cannot read {str(self.manifest_path)!r}: {exc}") from None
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
        if not self.runs_path.exists():
            return {}
        raw = self.runs_path.read_text(encoding="utf-8")
        lines = raw.split("\n")
        done, kept, dropped = {}, [], 0
        n = len(self._hashes)
        for lineno, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
                index = row["index"]
                phash = row["param_hash"]
            except (ValueError, KeyError, TypeError):
                last = all(not rest.strip() for rest in lines[lineno:])
                if last:  # a write cut short when the process died
                    dropped += 1
                    continue
                raise StudyError(f"{str(self.runs_path)!r} line {lineno} is corrupt "
                                 f"(not a run row): {line[:80]!r}") from None
            if not (isinstance(index, int) and 0 <= index < n) or phash != self._hashes[index]:
                raise StudyError(f"{str(self.runs_path)!r} line {lineno}: run {index!r} with "
                                 f"parameter hash {phash!r} is not a run of this study")
            if index in done:
                dropped += 1
                continue
            done[index] = row
            kept.append(line)
        if dropped or not raw.endswith("\n") and raw:
            tmp = self.runs_path.with_suffix(".tmp")
            tmp.write_text("".join(k + "\n" for k in kept), encoding="utf-8")
            os.replace(tmp, self.runs_path)
        return done

    # -- writing -------------------------------------------------------------
    def append(self, rows) -> None:
        """Append finished rows and make them durable (flush + fsync)."""
        if self._file is None:
            raise RuntimeError("ResultStore.append before open()")
        for row in rows:
            self._file.write(json.dumps(row, allow_nan=True) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def write_csv(self, rows: list[dict], path=None) -> Path:
        """Every row once, sorted by index, in :func:`row_columns` order."""
        path = self.out_dir / "results.csv" if path is None else Path(path)
        cols = row_columns(self.study)
        tmp = path.with_suffix(".tmp")
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(cols)
            for row in sorted(rows, key=lambda r: r["index"]):
                w.writerow([_csv_value(row.get(c, "")) for c in cols])
        os.replace(tmp, path)
        return path


def _csv_value(v):
    if isinstance(v, float):
        return repr(v)
    return v


@dataclass
class StudyResult:
    """Rows of a finished (or resumed) study and its summary.

    Attributes
    ----------
    study : Study
    rows : list of dict
        One per run, sorted by index.
    out_dir : Path or None
    wall_time : float
        Wall time (s) of this invocation (excluding runs done before a resume).
    n_workers : int
    n_new : int
        Runs executed by this invocation.
    files : dict
        Paths written (csv, summary, plots).
    timings : dict
        Wall times (s) of this invocation: ``prepare`` (study, FMUs or
        scenario, output folder), ``cluster`` (start or connect, wait for a
        worker), ``execute`` (first task submitted to last row written),
        ``finalize`` (CSV, summary, plots).
    """

    study: Study
    rows: list
    out_dir: Path | None = None
    wall_time: float = 0.0
    n_workers: int = 0
    n_new: int = 0
    files: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)

    def counts(self) -> dict:
        c = {s: 0 for s in STATUSES}
        for r in self.rows:
            c[r["status"]] = c.get(r["status"], 0) + 1
        return c

    def column(self, name: str) -> list:
        return [r.get(name) for r in self.rows]

    def ranked(self, metric: str | None = None, sense: str | None = None) -> list[dict]:
        """The ok rows with a finite ``metric``, best first."""
        metric = metric or self.study.objective
        sense = sense or self.study.sense
        ok = [r for r in self.rows if r["status"] == "ok"
              and isinstance(r.get(metric), (int, float)) and math.isfinite(r[metric])]
        return sorted(ok, key=lambda r: (r[metric] if sense == "min" else -r[metric], r["index"]))

    def summary(self, n_best: int = 3) -> dict:
        """Counts, and the best and worst runs by the study's objective."""
        ranked = self.ranked()
        n_best = min(n_best, max(1, len(ranked) // 2))
        names = self.study.parameter_names
        brief = lambda r: {"index": r["index"], "value": r[self.study.objective],  # noqa: E731
                           "parameters": {k: r[k] for k in names}}
        return {
            "study": self.study.name, "n_runs": len(self.rows), "counts": self.counts(),
            "objective": self.study.objective, "sense": self.study.sense,
            "best": [brief(r) for r in ranked[:n_best]],
            "worst": [brief(r) for r in ranked[::-1][:n_best]],
            "wall_time": self.wall_time, "n_workers": self.n_workers, "n_new": self.n_new,
            "failures": [{"index": r["index"], "status": r["status"], "message": r["message"]}
                         for r in self.rows if r["status"] != "ok"][:10],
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
