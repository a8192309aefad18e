"""Performance metrics of one closed-loop run: pure functions on result tables.

Every function takes plain arrays (sample times and signal values) and
returns a float; :func:`run_metrics` applies the standard set of a
parameter study to a result table with the columns of
:func:`tpsmc.result.result_columns` (``time``, ``x1..xn``, optionally
``xd1..xdn``, ``u``, ``sigma``, ``k``; with m > 1 inputs ``u1..um``, ``sigma1..sigmam``,
``k1..km``: the metrics of ``u`` and ``sigma`` then combine the channels, see
:data:`METRICS`).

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

from .errors import shown

_trapezoid = getattr(np, "trapezoid", None) or np.trapz  # numpy < 2 has only trapz

__all__ = [
    "ise", "iae", "max_abs", "total_variation", "settling_time", "fraction_within",
    "final_value", "exceeds_bound", "MetricSettings", "METRICS", "run_metrics",
    "nan_metrics", "table_signals", "figure_metrics", "SETTLE_FRACTION", "ONLINE_METRICS",
    "MetricAccumulator", "online_metrics", "CHANNEL_METRICS",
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
                raise ValueError(f"metrics.{f.name} must be a finite number, got {shown(v)}")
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
    "max_abs_u": "max |u| over the run (m > 1 inputs: over every channel)",
    "max_abs_sigma": "max |sigma| for t >= start_time (m > 1 inputs: over every channel)",
    "k_final": "adaptive gain k at the end (m > 1 inputs: the largest of the channels)",
    "tv_u": "total variation of u, sum |u[k+1] - u[k]| (chattering; m > 1 inputs: summed "
            "over the channels)",
    "settling_time": "first time after which max_i |x_i - xd_i| <= settle_band up to the end "
                     "(nan: not settled)",
    "sliding_fraction": "fraction of samples with t >= start_time where |sigma| <= sigma_band "
                        "(m > 1 inputs: max_j |sigma_j| <= sigma_band)",
    "diverged": "1 if the state became non-finite or left |x_i| <= divergence_bound, else 0",
}


def table_signals(table) -> dict:
    """Time, state, tracking error, u, sigma, k of a result table.

    ``table`` is a structured array (or a mapping of column arrays) with the
    columns ``time``, ``x1..xn``, optionally ``xd1..xdn`` (0 when absent),
    ``u``, ``sigma`` and ``k`` (1-D), or with m > 1 inputs ``u1..um``,
    ``sigma1..sigmam`` and ``k1..km`` (``u``, ``sigma``, ``k`` of shape (rows, m)).
    """
    names = list(table.dtype.names) if hasattr(table, "dtype") else list(table)
    n = 0
    while f"x{n + 1}" in names:
        n += 1
    m = 0
    while "u" not in names and f"u{m + 1}" in names:
        m += 1
    if m > 1:
        missing = [c for c in ("time", "x1") + tuple(f"{q}{j}" for q in ("u", "sigma", "k")
                                                       for j in range(1, m + 1))
                   if c not in names]
        if missing:
            raise ValueError(f"result table lacks the column(s) {missing}; it has {names}")

        def channels(q):
            return np.column_stack([np.asarray(table[f"{q}{j}"], dtype=float)
                                    for j in range(1, m + 1)])

        t = np.asarray(table["time"], dtype=float)
        x = np.column_stack([np.asarray(table[f"x{i + 1}"], dtype=float) for i in range(n)])
        if all(f"xd{i + 1}" in names for i in range(n)):
            xd = np.column_stack([np.asarray(table[f"xd{i + 1}"], dtype=float)
                                  for i in range(n)])
        else:
            xd = np.zeros_like(x)
        return {"t": t, "x": x, "e": x - xd, "u": channels("u"), "sigma": channels("sigma"),
                "k": channels("k")}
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
    out["k_final"] = final_value(sig["k"]) if sig["k"].ndim == 1 else float(sig["k"][-1].max())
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
        attribute (a :class:`tpsmc.result.SimulationResult`).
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
    s0 = s[0] if s.ndim == 1 else s[0][np.argmax(np.abs(s[0]))]  # m > 1: the largest |sigma_j|
    return {
        "rows": int(t.size), "t_end": float(t[-1]),
        "sigma0": float(s0) if has_t0 else math.nan,
        "max_abs_sigma": float(np.abs(s).max()),
        "u_min": float(u.min()), "u_max": float(u.max()),
        "k0": float(np.max(k[0])), "k_end": float(np.max(k[-1])), "k_max": float(k.max()),
        "settling_time": t_settle,
        "final_error": float(np.linalg.norm(e[-1])),
        "final_abs_x": float(np.linalg.norm(x[-1])),
        "x_min": float(x.min()), "x_max": float(x.max()),
        "max_abs_sigma_after": float(np.abs(after).max()) if after.size else math.nan,
    }


# ---------------------------------------------------------------------------
# online metrics: the same numbers, one sample at a time

#: The metrics the controller FMU computes online, in the order of its outputs: the names
#: of :data:`METRICS` (``k_final`` is the FMU's ``k`` output at the end) and
#: ``last_outside_time``, the last sample time with ``max_i |x_i - xd_i| > settle_band``
#: (nan while there was none).
ONLINE_METRICS = ("ise_x", "ise_e", "max_abs_u", "max_abs_sigma", "tv_u", "settling_time",
                  "sliding_fraction", "diverged", "last_outside_time")
#: With m > 1 inputs the online metrics of each input channel j as well, named
#: ``<name>[j]`` (the controller FMU's outputs ``max_abs_u_channel[j]``, ...).
CHANNEL_METRICS = ("max_abs_u_channel", "max_abs_sigma_channel", "tv_u_channel",
                   "sliding_fraction_channel")


def _nsum(s: float, c: float, v: float) -> tuple[float, float]:
    """One step of Neumaier's compensated summation: ``(s, c)`` with ``v`` added."""
    t = s + v
    if abs(s) >= abs(v):
        c += (s - t) + v
    else:
        c += (v - t) + s
    return t, c


def _sum_squares(v) -> float:
    s = 0.0
    for a in v:
        s += a * a
    return s


def _max_abs(v) -> float:
    m = 0.0
    for a in v:
        b = abs(a)
        if b > m:
            m = b
    return m


class MetricAccumulator:
    """The standard metrics of a run (:func:`run_metrics`), one sample at a time.

    The samples are the communication points ``t_0..t_N`` of a run with their
    state ``x``, tracking error ``e = x - xd``, ``u``, ``sigma`` and ``k`` (floats, or
    with ``m > 1`` inputs sequences of m: the combined metrics take the largest
    ``|u_j|``, ``|sigma_j|`` and add the variations of the channels, in channel order,
    and the metrics of every channel, :data:`CHANNEL_METRICS`, are kept besides).
    :meth:`advanced` returns the accumulator with one more sample (the object
    itself is never changed); :meth:`values` the metrics of the samples so far,
    equal to :func:`run_metrics` on the table of those samples up to round-off
    (the sums are compensated: about 1e-15 relative where :func:`run_metrics`'
    pairwise sums differ from the exact ones by a few ulps; the maxima, counts,
    times and the flag are exact).

    The controller FMU keeps one over its completed steps and reports
    ``acc.advanced(current sample).values()`` as its outputs, so the outputs
    read at ``t_N`` are the metrics of the whole run (``tpsmc.runtime.units``,
    ``tpsmc/native/model_controller.c`` in the same operation order).

    Parameters
    ----------
    settings : MetricSettings
    n_inputs : int
        m, the number of entries of ``u``, ``sigma``, ``k`` (1: floats).
    """

    __slots__ = ("settings", "_s", "_ch", "n_inputs")
    #: Names of the state fields (the FMU state and the C struct hold the same fields).
    FIELDS = ("n", "n_after", "n_inside", "t_first", "t_last", "fx_last", "fe_last", "u_last",
              "ise_x", "ise_x_c", "ise_e", "ise_e_c", "tv_u", "tv_u_c", "max_abs_u",
              "max_abs_sigma", "settle_time", "last_outside", "outside_last", "diverged",
              "nonfinite")
    #: m > 1 inputs: the state fields of the channels (m values each; ``u_last`` too has m).
    CHANNEL_FIELDS = ("ch_max_abs_u", "ch_max_abs_sigma", "ch_tv_u", "ch_tv_u_c", "ch_inside")

    def __init__(self, settings: MetricSettings | None = None, state=None, n_inputs: int = 1,
                 channels=None):
        self.settings = MetricSettings() if settings is None else settings
        self.n_inputs = m = int(n_inputs)
        if state is None:
            nan = math.nan
            state = (0, 0, 0, nan, nan, nan, nan, nan if m == 1 else (nan,) * m, 0.0, 0.0,
                     0.0, 0.0, 0.0, 0.0, 0.0, 0.0, nan, nan, False, False, False)
        if len(state) != len(self.FIELDS):
            raise ValueError(f"a metric accumulator state has {len(self.FIELDS)} fields, "
                             f"got {len(state)}")
        self._s = tuple(state)
        if m > 1 and channels is None:
            channels = ((0.0,) * m, (0.0,) * m, (0.0,) * m, (0.0,) * m, (0,) * m)
        if m > 1 and (len(channels) != len(self.CHANNEL_FIELDS)
                      or any(len(c) != m for c in channels)):
            raise ValueError(f"a metric accumulator of m = {m} inputs has "
                             f"{len(self.CHANNEL_FIELDS)} channel fields of m entries")
        self._ch = None if m == 1 else tuple(tuple(c) for c in channels)

    @property
    def n(self) -> int:
        """Samples accumulated."""
        return self._s[0]

    def advanced(self, t: float, x, e, u, sigma, k) -> "MetricAccumulator":
        """The accumulator with the sample at time ``t`` added (``t`` after the last one);
        with m > 1 inputs in the operation order of model_controller.c ``metric_advance``
        (the channels in order)."""
        (n, n_after, n_inside, t_first, t_last, fx_last, fe_last, u_last, ise_x, ise_x_c,
         ise_e, ise_e_c, tv, tv_c, max_u, max_sigma, settle, last_out, out_last, diverged,
         nonfinite) = self._s
        s = self.settings
        one = self._ch is None
        t = float(t)
        if one:
            u, sigma, k = float(u), float(sigma), float(k)
            values = (u, sigma, k)
        else:
            u, sigma, k = ([float(v) for v in q] for q in (u, sigma, k))
            ch_u, ch_sigma, ch_tv, ch_tv_c, ch_inside = (list(c) for c in self._ch)
            values = u + sigma + k
        finite_x = all(math.isfinite(a) for a in x)
        finite_e = all(math.isfinite(a) for a in e)
        if not (finite_x and finite_e and all(math.isfinite(v) for v in values)):
            nonfinite = True
        if not finite_x or _max_abs(x) > s.divergence_bound:
            diverged = True
        fx, fe = _sum_squares(x), _sum_squares(e)
        if n == 0:
            t_first = t
        else:
            d = t - t_last
            ise_x, ise_x_c = _nsum(ise_x, ise_x_c, d * (fx + fx_last) / 2.0)
            ise_e, ise_e_c = _nsum(ise_e, ise_e_c, d * (fe + fe_last) / 2.0)
            if one:
                var = abs(u - u_last)
            else:
                var = 0.0
                for j, (a, b) in enumerate(zip(u, u_last)):
                    dj = abs(a - b)
                    ch_tv[j], ch_tv_c[j] = _nsum(ch_tv[j], ch_tv_c[j], dj)
                    var += dj
            tv, tv_c = _nsum(tv, tv_c, var)
        au = abs(u) if one else _max_abs(u)
        if n == 0 or au > max_u:
            max_u = au
        if not one:
            for j, a in enumerate(u):
                if n == 0 or abs(a) > ch_u[j]:
                    ch_u[j] = abs(a)
        if t >= s.start_time:
            a_sigma = abs(sigma) if one else _max_abs(sigma)
            if n_after == 0 or a_sigma > max_sigma:
                max_sigma = a_sigma
            if not one:
                for j, a in enumerate(sigma):
                    a = abs(a)
                    if n_after == 0 or a > ch_sigma[j]:
                        ch_sigma[j] = a
                    if a <= s.sigma_band:
                        ch_inside[j] += 1
            n_after += 1
            if a_sigma <= s.sigma_band:
                n_inside += 1
        if not finite_e or _max_abs(e) > s.settle_band:
            out_last, last_out = True, t
        else:
            if out_last or n == 0:
                settle = t
            out_last = False
        state = (n + 1, n_after, n_inside, t_first, t, fx, fe, u if one else tuple(u), ise_x,
                 ise_x_c, ise_e, ise_e_c, tv, tv_c, max_u, max_sigma, settle, last_out,
                 out_last, diverged, nonfinite)
        if one:
            return MetricAccumulator(s, state)
        return MetricAccumulator(s, state, self.n_inputs,
                                 (ch_u, ch_sigma, ch_tv, ch_tv_c, ch_inside))

    def values(self) -> dict:
        """``{name: float}`` of :data:`ONLINE_METRICS` for the samples so far: the values of
        :func:`run_metrics` (nan but ``diverged`` when a sample was not finite; nan before
        the first sample and, for the windowed metrics, before ``start_time``)."""
        (n, n_after, n_inside, _, _, _, _, _, ise_x, ise_x_c, ise_e, ise_e_c, tv, tv_c, max_u,
         max_sigma, settle, last_out, out_last, diverged, nonfinite) = self._s
        nan = math.nan
        out = dict.fromkeys(ONLINE_METRICS, nan)
        if self._ch is not None:
            out.update(dict.fromkeys((f"{name}[{j + 1}]" for name in CHANNEL_METRICS
                                      for j in range(self.n_inputs)), nan))
        out["diverged"] = 1.0 if diverged else 0.0
        if n == 0 or nonfinite:
            return out
        out.update(ise_x=ise_x + ise_x_c, ise_e=ise_e + ise_e_c, max_abs_u=max_u,
                   tv_u=tv + tv_c, settling_time=nan if out_last else settle,
                   last_outside_time=last_out)
        if n_after:
            out["max_abs_sigma"] = max_sigma
            out["sliding_fraction"] = n_inside / n_after
        if self._ch is not None:
            ch_u, ch_sigma, ch_tv, ch_tv_c, ch_inside = self._ch
            for j in range(self.n_inputs):
                out[f"max_abs_u_channel[{j + 1}]"] = ch_u[j]
                out[f"tv_u_channel[{j + 1}]"] = ch_tv[j] + ch_tv_c[j]
                out[f"max_abs_sigma_channel[{j + 1}]"] = ch_sigma[j] if n_after else nan
                out[f"sliding_fraction_channel[{j + 1}]"] = \
                    ch_inside[j] / n_after if n_after else nan
        return out

    def to_list(self) -> list:
        """The state as JSON-able data (:meth:`from_list` restores it; m > 1 inputs: the
        channel fields follow, ``u_last`` and each of them a list of m)."""
        out = [list(v) if isinstance(v, tuple) else bool(v) if isinstance(v, bool) else v
               for v in self._s]
        return out if self._ch is None else out + [list(c) for c in self._ch]

    @classmethod
    def from_list(cls, settings: MetricSettings, data, n_inputs: int = 1) -> "MetricAccumulator":
        data = list(data)
        m = int(n_inputs)
        size = len(cls.FIELDS) + (0 if m == 1 else len(cls.CHANNEL_FIELDS))
        if len(data) != size:
            raise ValueError(f"a metric accumulator state of m = {m} input(s) has {size} "
                             f"fields, got {len(data)}")
        ints = [int(v) for v in data[:3]]
        if m == 1:
            floats = [float(v) for v in data[3:18]]
        else:
            floats = [float(v) if i != 7 else tuple(float(e) for e in _entries(v, m))
                      for i, v in enumerate(data[3:18], 3)]
        flags = [bool(v) for v in data[18:21]]
        if m == 1:
            return cls(settings, ints + floats + flags)
        ch = [tuple(float(e) for e in _entries(c, m)) for c in data[21:25]] + \
            [tuple(int(e) for e in _entries(data[25], m))]
        return cls(settings, ints + floats + flags, m, ch)

    def __eq__(self, other):
        """Same settings and state (nan equal to nan)."""
        if not isinstance(other, MetricAccumulator) or self.settings != other.settings:
            return NotImplemented if not isinstance(other, MetricAccumulator) else False
        a = self.to_list()
        b = other.to_list()
        flat = lambda v: [e for q in v for e in (q if isinstance(q, list) else [q])]  # noqa: E731
        return len(a) == len(b) and all(x == y or (x != x and y != y)
                                        for x, y in zip(flat(a), flat(b)))

    __hash__ = None


def _entries(v, m: int) -> list:
    if not isinstance(v, (list, tuple)) or len(v) != m:
        raise ValueError(f"a channel field of a metric accumulator has m = {m} entries, got "
                         f"{v!r}")
    return list(v)


def online_metrics(table, settings: MetricSettings | None = None) -> dict:
    """:class:`MetricAccumulator` over every row of a result table (see
    :func:`table_signals`): the online counterpart of :func:`run_metrics`."""
    sig = table_signals(table)
    acc = MetricAccumulator(settings, n_inputs=1 if sig["u"].ndim == 1 else sig["u"].shape[1])
    for i in range(sig["t"].size):
        acc = acc.advanced(sig["t"][i], sig["x"][i], sig["e"][i], sig["u"][i],
                           sig["sigma"][i], sig["k"][i])
    return acc.values()
