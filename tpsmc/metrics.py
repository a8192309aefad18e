"""Performance metrics of one closed-loop run: pure functions on result tables.

Every function takes plain arrays (sample times and signal values) and
returns a float; :func:`run_metrics` applies the standard set of a
parameter study to a result table with the columns of
:func:`tpsmc.simulate.result_columns` (``time``, ``x1..xn``, optionally
``xd1..xdn``, ``u``, ``sigma``, ``k``).

Conventions
-----------
* Integrals use the trapezoidal rule on the sample times (which need not be
  uniform).
* A "start time" restricts a metric to the samples with ``t >= start_time``.
* Vector signals (shape ``(rows, n)``) are reduced per sample: the squared
  Euclidean norm for the ISE, the largest absolute component for bands and
  maxima.
* Nothing is clamped or guessed: a signal that never settles has the settling
  time ``nan``; an empty selection is an error naming the argument.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

_trapezoid = getattr(np, "trapezoid", None) or np.trapz  # numpy < 2 has only trapz

__all__ = [
    "ise", "iae", "max_abs", "total_variation", "settling_time", "fraction_within",
    "final_value", "exceeds_bound", "MetricSettings", "METRICS", "run_metrics",
    "nan_metrics", "table_signals", "figure_metrics", "SETTLE_FRACTION",
]


def _times(t) -> np.ndarray:
    t = np.asarray(t, dtype=float).reshape(-1)
    if t.size == 0:
        raise ValueError("t must have at least one sample, got an empty array")
    if t.size > 1 and np.any(np.diff(t) < 0.0):
        raise ValueError("t must be non-decreasing")
    return t


def _signal(t: np.ndarray, y, name: str = "y") -> np.ndarray:
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    if y.ndim != 2 or y.shape[0] != t.size:
        raise ValueError(f"{name} must have shape ({t.size},) or ({t.size}, n) to match t, "
                         f"got {np.shape(y)}")
    return y


def _after(t: np.ndarray, start_time) -> np.ndarray:
    if start_time is None:
        return np.ones(t.size, dtype=bool)
    if not math.isfinite(start_time):
        raise ValueError(f"start_time must be finite, got {start_time!r}")
    sel = t >= start_time
    if not np.any(sel):
        raise ValueError(f"start_time = {start_time!r} s is after the last sample "
                         f"t = {float(t[-1])!r} s: no samples to evaluate")
    return sel


def ise(t, y, start_time: float | None = None) -> float:
    """Integral of the squared error, ``int ||y(t)||^2 dt`` (trapezoidal rule).

    Parameters
    ----------
    t : 1-D array_like, shape (rows,)
        Sample times, non-decreasing.
    y : array_like, shape (rows,) or (rows, n)
        Error signal; for a vector the squared Euclidean norm is integrated.
    start_time : float, optional
        Integrate over ``t >= start_time`` only.

    Returns
    -------
    float

    Examples
    --------
    >>> t = np.linspace(0.0, 1.0, 1001)
    >>> round(ise(t, np.ones_like(t)), 12)
    1.0
    """
    t = _times(t)
    y = _signal(t, y)
    sel = _after(t, start_time)
    return float(_trapezoid(np.sum(y[sel] ** 2, axis=1), t[sel]))


def iae(t, y, start_time: float | None = None) -> float:
    """Integral of the absolute error, ``int ||y(t)||_1 dt`` (trapezoidal rule)."""
    t = _times(t)
    y = _signal(t, y)
    sel = _after(t, start_time)
    return float(_trapezoid(np.sum(np.abs(y[sel]), axis=1), t[sel]))


def max_abs(t, y, start_time: float | None = None) -> float:
    """Largest absolute value of ``y`` (over all components) for ``t >= start_time``."""
    t = _times(t)
    y = _signal(t, y)
    sel = _after(t, start_time)
    return float(np.max(np.abs(y[sel])))


def total_variation(y) -> float:
    """Total variation ``sum_k |y[k+1] - y[k]|`` of a sampled signal (a chattering measure).

    For a vector signal the variations of the components are added.
    """
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    if y.ndim != 2:
        raise ValueError(f"y must be 1-D or 2-D, got shape {y.shape}")
    if y.shape[0] < 2:
        return 0.0
    return float(np.sum(np.abs(np.diff(y, axis=0))))


def settling_time(t, y, band: float, start_time: float | None = None) -> float:
    """First sample time after which ``|y|`` stays within ``band`` up to the end.

    Parameters
    ----------
    t : 1-D array_like
        Sample times.
    y : array_like, shape (rows,) or (rows, n)
        Signal (e.g. the tracking error); for a vector the largest absolute
        component is compared with the band.
    band : float
        Half-width > 0 of the band around 0.
    start_time : float, optional
        Ignore the samples before ``start_time``.

    Returns
    -------
    float
        The smallest sample time ``t_k`` such that ``|y(t_j)| <= band`` for
        every ``j >= k``; the first considered time when the signal is always
        inside; ``nan`` when the last sample is outside the band (the signal
        has not settled within the horizon).
    """
    if not (math.isfinite(band) and band > 0.0):
        raise ValueError(f"band must be finite and > 0, got {band!r}")
    t = _times(t)
    y = _signal(t, y)
    sel = _after(t, start_time)
    ts = t[sel]
    outside = np.max(np.abs(y[sel]), axis=1) > band
    outside |= ~np.all(np.isfinite(y[sel]), axis=1)
    if not np.any(outside):
        return float(ts[0])
    last = int(np.flatnonzero(outside)[-1])
    if last == ts.size - 1:
        return math.nan
    return float(ts[last + 1])


def fraction_within(t, y, band: float, start_time: float | None = None) -> float:
    """Fraction of the samples with ``t >= start_time`` where ``|y| <= band``.

    With uniform sampling this is the fraction of time spent inside the band,
    e.g. of ``|sigma| <= band`` (how well the sliding mode is kept).
    """
    if not (math.isfinite(band) and band >= 0.0):
        raise ValueError(f"band must be finite and >= 0, got {band!r}")
    t = _times(t)
    y = _signal(t, y)
    sel = _after(t, start_time)
    inside = np.max(np.abs(y[sel]), axis=1) <= band
    return float(np.count_nonzero(inside) / inside.size)


def final_value(y) -> float:
    """Last sample of a scalar signal."""
    y = np.asarray(y, dtype=float).reshape(-1)
    if y.size == 0:
        raise ValueError("y must have at least one sample, got an empty array")
    return float(y[-1])


def exceeds_bound(y, bound: float) -> bool:
    """True when ``y`` has a non-finite entry or an entry with ``|y| > bound``."""
    if not (bound > 0.0):
        raise ValueError(f"bound must be > 0, got {bound!r}")
    y = np.asarray(y, dtype=float)
    return bool(not np.all(np.isfinite(y)) or np.any(np.abs(y) > bound))


@dataclass(frozen=True)
class MetricSettings:
    """Settings of the standard metrics of a study (``[metrics]`` in a study file).

    Attributes
    ----------
    start_time : float
        Start (s) of the windows of ``max_abs_sigma`` and ``sliding_fraction``
        (skips the initial transient).
    sigma_band : float
        Band of ``sliding_fraction``: the sliding mode counts as kept while
        ``|sigma| <= sigma_band``.
    settle_band : float
        Band of ``settling_time`` on the tracking error ``max_i |x_i - xd_i|``.
    divergence_bound : float
        A run whose state leaves ``max_i |x_i| <= divergence_bound`` (or
        becomes non-finite) is diverged.
    """

    start_time: float = 0.0
    sigma_band: float = 0.01
    settle_band: float = 0.02
    divergence_bound: float = 1e3

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"metrics.{f.name} must be a finite number, got {v!r}")
            object.__setattr__(self, f.name, float(v))
        if self.start_time < 0.0:
            raise ValueError(f"metrics.start_time must be >= 0 s, got {self.start_time!r}")
        if self.sigma_band < 0.0:
            raise ValueError(f"metrics.sigma_band must be >= 0, got {self.sigma_band!r}")
        for name in ("settle_band", "divergence_bound"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"metrics.{name} must be > 0, got {getattr(self, name)!r}")

    def to_dict(self) -> dict:
        return asdict(self)


#: The standard metrics of a study run, in column order, with their meaning.
METRICS = {
    "ise_x": "int ||x||^2 dt over the run",
    "ise_e": "int ||x - xd||^2 dt over the run (tracking error; xd = 0 without a reference)",
    "max_abs_u": "max |u| over the run",
    "max_abs_sigma": "max |sigma| for t >= start_time",
    "k_final": "adaptive gain k at the end",
    "tv_u": "total variation of u, sum |u[k+1] - u[k]| (chattering)",
    "settling_time": "first time after which max_i |x_i - xd_i| <= settle_band up to the end "
                     "(nan: not settled)",
    "sliding_fraction": "fraction of samples with t >= start_time where |sigma| <= sigma_band",
    "diverged": "1 if the state became non-finite or left |x_i| <= divergence_bound, else 0",
}


def table_signals(table) -> dict:
    """Time, state, tracking error, u, sigma, k of a result table.

    ``table`` is a structured array (or a mapping of column arrays) with the
    columns ``time``, ``x1..xn``, optionally ``xd1..xdn`` (0 when absent),
    ``u``, ``sigma`` and ``k``.
    """
    names = list(table.dtype.names) if hasattr(table, "dtype") else list(table)
    n = 0
    while f"x{n + 1}" in names:
        n += 1
    missing = [c for c in ("time", "x1", "u", "sigma", "k") if c not in names]
    if missing:
        raise ValueError(f"result table lacks the column(s) {missing}; it has {names}")
    t = np.asarray(table["time"], dtype=float)
    x = np.column_stack([np.asarray(table[f"x{i + 1}"], dtype=float) for i in range(n)])
    if all(f"xd{i + 1}" in names for i in range(n)):
        xd = np.column_stack([np.asarray(table[f"xd{i + 1}"], dtype=float) for i in range(n)])
    else:
        xd = np.zeros_like(x)
    return {"t": t, "x": x, "e": x - xd, "u": np.asarray(table["u"], dtype=float),
            "sigma": np.asarray(table["sigma"], dtype=float),
            "k": np.asarray(table["k"], dtype=float)}


def nan_metrics() -> dict:
    """The metric dict of a run that produced no usable trajectory (all nan)."""
    return {name: math.nan for name in METRICS}


def run_metrics(table, settings: MetricSettings | None = None) -> dict:
    """The standard metrics (:data:`METRICS`) of one complete run.

    Parameters
    ----------
    table : structured ndarray or mapping
        Result table (see :func:`table_signals`).
    settings : MetricSettings, optional

    Returns
    -------
    dict
        ``{name: float}`` in the order of :data:`METRICS`; ``diverged`` is
        1.0 or 0.0.  The other metrics are nan when the table has a
        non-finite entry.
    """
    s = MetricSettings() if settings is None else settings
    sig = table_signals(table)
    t = sig["t"]
    diverged = exceeds_bound(sig["x"], s.divergence_bound)
    out = nan_metrics()
    out["diverged"] = 1.0 if diverged else 0.0
    finite = all(np.all(np.isfinite(sig[c])) for c in ("x", "e", "u", "sigma", "k"))
    if not finite:
        return out
    out["ise_x"] = ise(t, sig["x"])
    out["ise_e"] = ise(t, sig["e"])
    out["max_abs_u"] = max_abs(t, sig["u"])
    out["max_abs_sigma"] = max_abs(t, sig["sigma"], s.start_time)
    out["k_final"] = final_value(sig["k"])
    out["tv_u"] = total_variation(sig["u"])
    out["settling_time"] = settling_time(t, sig["e"], s.settle_band)
    out["sliding_fraction"] = fraction_within(t, sig["sigma"], s.sigma_band, s.start_time)
    return out


#: Settling band of :func:`figure_metrics`: ``||x - xd||_inf`` within this fraction of
#: ``||x(0) - xd(0)||_inf``.
SETTLE_FRACTION = 0.02


def figure_metrics(table, *, t0: float | None = None,
                   settle_fraction: float = SETTLE_FRACTION) -> dict:
    """The figures of one run that the reproduction report and the CLI summary print.

    Parameters
    ----------
    table : structured ndarray or mapping
        Result table (see :func:`table_signals`), or an object with a ``table``
        attribute (a :class:`tpsmc.simulate.SimulationResult`).
    t0 : float, optional
        The run's start time: when given and the table has no row there (FMPy's
        SSP simulator records none), ``sigma0`` is nan.
    settle_fraction : float
        Settling band as a fraction of the initial error (see Returns).

    Returns
    -------
    dict
        ``rows``, ``t_end``, ``sigma0``, ``max_abs_sigma``, ``u_min``, ``u_max``,
        ``k0``, ``k_end``, ``k_max``, ``settling_time`` (first time after which
        ``||x - xd||_inf`` stays within ``settle_fraction * ||x(0) - xd(0)||_inf``;
        nan if never), ``final_error`` (``||x - xd||_2`` at the end),
        ``final_abs_x`` (``||x||_2`` at the end), ``x_min``, ``x_max`` (over all
        states and times) and ``max_abs_sigma_after`` (``max |sigma|`` after the
        settling time).
    """
    table = getattr(table, "table", table)
    sig = table_signals(table)
    t, x, e, s, u, k = sig["t"], sig["x"], sig["e"], sig["sigma"], sig["u"], sig["k"]
    if t.size == 0:
        raise ValueError("figure_metrics needs a table with at least one row")
    err0 = float(np.abs(e[0]).max())
    t_settle = settling_time(t, e, settle_fraction * err0) if err0 > 0.0 else float(t[0])
    after = s[t >= t_settle] if math.isfinite(t_settle) else s[:0]
    has_t0 = t0 is None or abs(t[0] - t0) <= 1e-12 * max(1.0, abs(t0))
    return {
        "rows": int(t.size), "t_end": float(t[-1]),
        "sigma0": float(s[0]) if has_t0 else math.nan,
        "max_abs_sigma": float(np.abs(s).max()),
        "u_min": float(u.min()), "u_max": float(u.max()),
        "k0": float(k[0]), "k_end": float(k[-1]), "k_max": float(k.max()),
        "settling_time": t_settle,
        "final_error": float(np.linalg.norm(e[-1])),
        "final_abs_x": float(np.linalg.norm(x[-1])),
        "x_min": float(x.min()), "x_max": float(x.max()),
        "max_abs_sigma_after": float(np.abs(after).max()) if after.size else math.nan,
    }
