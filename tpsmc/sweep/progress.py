"""A small progress bar with ETA on stderr (no dependency).

On a terminal it redraws one line (carriage return) at most every
``interval`` seconds; otherwise (a log file, CI) it prints a line at every
10 % of progress.
"""

from __future__ import annotations

import math
import sys
import time

__all__ = ["ProgressBar", "format_duration"]


def format_duration(seconds: float) -> str:
    """``h:mm:ss`` or ``m:ss``; ``--:--`` when unknown."""
    if not math.isfinite(seconds) or seconds < 0:
        return "--:--"
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class ProgressBar:
    """Progress of ``total`` runs, ``initial`` of them done before (resume).

    Parameters
    ----------
    total : int
    initial : int
        Runs already done; the rate and ETA count only the runs of this session.
    stream : file, default sys.stderr
    width : int
        Bar width in characters.
    interval : float
        Least time (s) between two redraws on a terminal.
    enabled : bool
    """

    def __init__(self, total: int, initial: int = 0, *, stream=None, width: int = 30,
                 interval: float = 0.2, enabled: bool = True):
        self.total = int(total)
        self.done = int(initial)
        self.initial = int(initial)
        self.counts = {"ok": 0, "failed": 0, "diverged": 0}
        self.stream = sys.stderr if stream is None else stream
        self.width = width
        self.interval = interval
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.started = time.monotonic()
        self._last_draw = -math.inf
        self._last_decile = (10 * self.done) // max(self.total, 1)

    def update(self, statuses) -> None:
        """Count finished runs (an iterable of their statuses) and redraw."""
        for s in statuses:
            self.done += 1
            self.counts[s] = self.counts.get(s, 0) + 1
        self._draw()

    def update_counts(self, codes) -> None:
        """Count finished runs given as status codes (an int array of
        :data:`tpsmc.sweep.blocks.STATUS_CODES`) and redraw."""
        import numpy as np

        counts = np.bincount(np.asarray(codes, dtype=np.int64), minlength=3)
        for name, k in (("ok", 0), ("failed", 1), ("diverged", 2)):
            self.counts[name] = self.counts.get(name, 0) + int(counts[k])
        self.done += int(counts.sum())
        self._draw()

    def text(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        filled = int(round(frac * self.width))
        bar = "#" * filled + "." * (self.width - filled)
        elapsed = time.monotonic() - self.started
        new = self.done - self.initial
        rate = new / elapsed if elapsed > 0 and new > 0 else math.nan
        eta = (self.total - self.done) / rate if rate == rate and rate > 0 else math.nan
        c = self.counts
        return (f"[{bar}] {self.done}/{self.total} {100 * frac:3.0f}% "
                f"{rate:.3g} runs/s elapsed {format_duration(elapsed)} ETA {format_duration(eta)} "
                f"(ok {c['ok']}, failed {c['failed']}, diverged {c['diverged']})").replace(
                    "nan runs/s", "- runs/s")

    def _draw(self, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if self.tty:
            if force or now - self._last_draw >= self.interval or self.done == self.total:
                self.stream.write("\r" + self.text() + "\x1b[K")
                self.stream.flush()
                self._last_draw = now
            return
        decile = (10 * self.done) // max(self.total, 1)
        if force or decile > self._last_decile:
            self._last_decile = decile
            self.stream.write(self.text() + "\n")
            self.stream.flush()

    def start(self) -> None:
        self._draw(force=True)

    def close(self) -> None:
        if self.enabled and self.tty:
            self._draw(force=True)
            self.stream.write("\n")
            self.stream.flush()
