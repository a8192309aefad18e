"""The paper's adaptive sliding-mode controllers (pure numerics, no FMI).

One controller covers TPASMC, TPAISMC and TPAISMC with sigma-adaptation:

    u    = u_eq + u_as                                        (12), (21)
    u_eq = -(sum_i w_i(p) K_i) x                               (10)
    u_as = -k(t) (C B(p))^-1 sat(sigma / psi)                  (29)

with the sliding surface either conventional, ``sigma = C (x - xd)`` (TPASMC),
or the integral surface (11)

    sigma = C x(t) - C x(t0) - C int_{t0}^{t} (A(p) x + B(p) u_eq) dtau,

and the adaptive gain either fixed, ``k' = kbar |sigma|`` (13), or the
sigma-adaptation (22) after Plestan et al. (2010)::

    k' = kbar |sigma| sgn(|sigma| - eps)   if k > mu
    k' = mu                                if k <= mu

``A(p), B(p)`` and the blended gain come from the TP model (vertex systems and
weighting functions) and the PDC gains ``K_i``; the scheduling variables
``p = p(x)`` are a function of the state (the plant's ``scheduling``).

Several inputs (docs/mimo.md)
-----------------------------
With ``m > 1`` inputs ``C`` is ``m x n``, ``B(p)`` is ``n x m``, ``sigma``, ``u``,
``u_eq``, ``u_as`` and ``k`` have ``m`` entries (one adaptive gain per channel) and

    u_as = -(C B(p))^-1 [k_j sat(sigma_j / psi_j)]_j                     (switching 0)
    u_as = -(C B(p))^-1 [k_j sigma_j / (||sigma|| + psi_j)]_j             (switching 1)

the componentwise law (29) and the unit-vector law; each ``k_j`` follows (13) or (22)
with its own ``kbar_j``, ``eps_j``, ``mu_j`` and ``|sigma_j|`` (the unit-vector law:
``||sigma||``, so equal constants give the textbook law ``-rho (C B)^-1 sigma /
(||sigma|| + psi)`` with ``rho = k``).  ``(C B(p))^-1 v`` is solved by an LU
factorization with partial pivoting in a written operation order
(:func:`lu_factor`, :func:`lu_solve`; model_controller.c does the same), and ``C B(p)``
counts as singular when a pivot is not above ``CB_RTOL sum|C| sum|B(p)|``.  With
``m = 1`` every operation is the scalar law's.

Sampled-data semantics (docs/method.md, section 6)
---------------------------------------
The controller samples ``x(t_k)`` (and ``xd(t_k)``) at its sample instants,
outputs ``u_k`` held (zero-order hold) until the next one, and advances its
memory over the hold interval ``H`` at once:

* the sample instants: every communication point (``sample_period = 0``, the
  default; ``H = h``), or ``t_k = t_s + k T_s`` for ``sample_period = T_s > 0``
  (``t_s`` the first communication point; ``H = T_s``).  A communication point
  between two instants returns the held outputs and leaves the memory alone.
  A step that would pass an instant without a communication point on it is
  refused (:class:`ControllerError`); a step longer than ``T_s`` taken at an
  instant makes the controller sample at every communication point from then
  on (``H = h``), which :meth:`AdaptiveSMC.step` reports once
  (:attr:`ControllerState.every_point`, :meth:`AdaptiveSMC.rate_message`);
* the integral term of (11) is integrated along the *nominal* trajectory
  predicted from ``x(t_k)`` with the held (applied) inputs
  (``x' = A(p) x + B(p) u``, integrand ``A(p) x + B(p) u_eq``), classical RK4
  on ``ceil(H / internal_step)`` substeps.  This is the paper's reading of the
  integral as a "trajectory of the nominal system" (Remark 1) made exact for a
  held input: without uncertainty and disturbance ``sigma`` stays zero to
  round-off;
* the adaptive gain is advanced by one explicit Euler step with
  ``sigma(t_k)``: ``k_{k+1} = k_k + H k'(sigma_k, k_k)``;
* ``computation_delay = 1``: the control computed at ``t_k`` is applied over
  ``[t_{k+1}, t_{k+2})`` (0 before the first is applied); ``u``, ``u_eq`` and
  ``u_as`` are the applied control, ``sigma`` and ``k`` those of the latest
  sample, and the nominal prediction of the integral uses the applied control.

Both converge to the continuous-time laws as ``h, T_s -> 0``.  With ``T_s = h``
the controller computes exactly what it computes with ``sample_period = 0``.

The memory (``x(t0)``, the integral term, ``k``, time, step count) is an
explicit :class:`ControllerState`; :class:`AdaptiveSMC` itself holds only
constant data, so a state can be copied, saved and restored exactly.  A host
that reads the outputs before it steps (an FMU) passes what
:meth:`AdaptiveSMC.evaluate` returned to :meth:`AdaptiveSMC.step`, so the law
is evaluated once per sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import IntEnum
from typing import Callable, NamedTuple

import numpy as np

from .errors import (ControllerDivergedError, ControllerError, DimensionError, DomainError,
                     SlidingSurfaceError)
from .integrate import n_substeps

__all__ = [
    "Surface", "Adaptation", "Switching", "SMCParams", "ControllerState", "ControlOutput",
    "Evaluation", "AdaptiveSMC", "sat", "CB_RTOL", "TIME_RTOL", "time_tolerance",
    "lu_factor", "lu_solve", "CHANNEL_FIELDS",
]

#: ``C B(p)`` counts as not invertible when ``|C B(p)| <= CB_RTOL * sum|C| * sum|B(p)|``
#: (Assumption 2; with m > 1 inputs: a pivot of its LU factorization, :func:`lu_factor`).
#: (The native controller uses the same value.)
CB_RTOL = 1e-12
#: Relative tolerance of two times being the same instant (a communication point on a
#: sample instant, a step that continues the last one): ``|a - b| <= TIME_RTOL max(1, |b|)``.
#: (The native FMUs use the same value.)
TIME_RTOL = 1e-9


def time_tolerance(t: float) -> float:
    """How far a time may lie from ``t`` and still be ``t`` (:data:`TIME_RTOL`)."""
    return TIME_RTOL * max(1.0, abs(t))


class Surface(IntEnum):
    """Sliding surface type (integer codes are the FMU parameter values)."""

    CONVENTIONAL = 0  #: sigma = C (x - xd)            (TPASMC)
    INTEGRAL = 1      #: integral surface (11)          (TPAISMC)


class Adaptation(IntEnum):
    """Adaptation law of the switching gain k (integer codes are the FMU values)."""

    FIXED = 0   #: k' = 0
    LINEAR = 1  #: k' = kbar |sigma|                   (13)
    SIGMA = 2   #: sigma-adaptation                    (22)


class Switching(IntEnum):
    """The switching law of ``m > 1`` inputs (integer codes are the FMU values)."""

    COMPONENTWISE = 0  #: u_as = -(C B)^-1 [k_j sat(sigma_j / psi_j)]_j       (29)
    UNIT_VECTOR = 1    #: u_as = -(C B)^-1 [k_j sigma_j / (||sigma|| + psi_j)]_j


#: The constants of :class:`SMCParams` that have one value per input channel (m > 1).
CHANNEL_FIELDS = ("k0", "kbar", "psi", "eps", "mu")


def _enum(enum_type, value, name):
    try:
        if isinstance(value, str):
            return enum_type[value.upper()]
        if int(value) != value:
            raise ValueError
        return enum_type(int(value))
    except (KeyError, ValueError, TypeError):
        allowed = ", ".join(f"{m.value} ({m.name.lower()})" for m in enum_type)
        raise ControllerError(f"{name} = {value!r} is not allowed; allowed: {allowed}") from None


def sat(s: float) -> float:
    """Boundary-layer saturation (29): ``s`` for ``|s| <= 1``, ``sign(s)`` otherwise."""
    return s if -1.0 <= s <= 1.0 else (1.0 if s > 0.0 else -1.0)


# The sums of the control law in one written order: from 0.0, term by term, in index
# order, every product rounded before it is added.  numpy's ``@`` hands these small
# products to BLAS, whose order (unrolled, several accumulators) and fused
# multiply-adds depend on the machine; the native controller (model_controller.c,
# compiled with -ffp-contract=off) writes these loops, so with them the library, the
# PythonFMU units and the native units compute the same bits.  ``np.add.accumulate``
# is sequential by definition (``out[i] = out[i-1] + a[i]``); the final ``+ 0.0`` turns
# the one result that can differ from a sum started at 0.0, a zero of sign -, into +0.0.

def _dot(a, b) -> float:
    """``sum_j a_j b_j``, term by term from 0.0 (model_controller.c ``dot``)."""
    s = 0.0
    for x, y in zip(a.tolist(), b.tolist()):
        s += x * y
    return s


def _abs_sum(a) -> float:
    """``sum_j |a_j|``, term by term from 0.0."""
    s = 0.0
    for x in a.tolist():
        s += abs(x)
    return s


def _sum_squares(a) -> float:
    """``sum_j a_j^2``, term by term from 0.0."""
    s = 0.0
    for x in a:
        s += x * x
    return s


def _k_rate(adaptation, a: float, k: float, kbar: float, eps: float, mu: float) -> float:
    """``k'`` of one channel with ``a = |sigma|`` (model_controller.c ``k_rate``)."""
    if adaptation is Adaptation.FIXED:
        return 0.0
    if adaptation is Adaptation.LINEAR:
        return kbar * a
    if k > mu:
        d = a - eps
        return kbar * a * ((d > 0.0) - (d < 0.0))
    return mu


def _blend(w, table) -> np.ndarray:
    """``sum_i w_i table[i]`` (table (r, m)), vertex by vertex from 0.0
    (model_controller.c ``blend``)."""
    return np.add.accumulate(w[:, None] * table, axis=0)[-1] + 0.0


def _matvec(M, v) -> np.ndarray:
    """``M v`` (M (n, n)), each row's sum column by column from 0.0
    (model_controller.c ``nominal_rhs``)."""
    return np.add.accumulate(M * v, axis=1)[:, -1] + 0.0


def lu_factor(M: list, tol: float):
    """The LU factorization with partial pivoting of the ``m x m`` matrix ``M`` (a list
    of rows of floats), in a written operation order (model_controller.c ``lu_factor``).

    Column by column: the pivot is the first entry of largest magnitude on or below the
    diagonal; its row is swapped up; each row below is reduced by its multiplier
    ``l = a_ik / a_kk`` (stored in its place), ``a_ij = a_ij - l a_kj`` for ``j > k``.

    Returns
    -------
    (LU, perm, None) or (None, k, pivot)
        ``LU`` holds ``L`` (below the diagonal, unit diagonal) and ``U``; ``perm[i]`` the
        row of ``M`` that became row ``i``.  A pivot ``|a_kk| <= tol`` (or 0) makes ``M``
        count as singular: then the column ``k`` (0-based) and that pivot.
    """
    m = len(M)
    a = [list(row) for row in M]
    perm = list(range(m))
    for k in range(m):
        p, best = k, abs(a[k][k])
        for i in range(k + 1, m):
            v = abs(a[i][k])
            if v > best:
                p, best = i, v
        if not (best > tol and best > 0.0):
            return None, k, a[p][k]
        if p != k:
            a[k], a[p] = a[p], a[k]
            perm[k], perm[p] = perm[p], perm[k]
        piv = a[k][k]
        rk = a[k]
        for i in range(k + 1, m):
            ri = a[i]
            lik = ri[k] / piv
            ri[k] = lik
            for j in range(k + 1, m):
                ri[j] = ri[j] - lik * rk[j]
    return a, perm, None


def lu_solve(lu, perm, r) -> list:
    """``M^-1 r`` from :func:`lu_factor`'s ``(LU, perm)``: ``y = P r``, forward
    substitution ``y_i = y_i - sum_{j<i} l_ij y_j`` and back substitution ``v_i = (y_i -
    sum_{j>i} u_ij v_j) / u_ii`` (i from m-1 down), each sum term by term in index order
    (model_controller.c ``lu_solve``)."""
    m = len(lu)
    y = [r[perm[i]] for i in range(m)]
    for i in range(1, m):
        row = lu[i]
        s = y[i]
        for j in range(i):
            s = s - row[j] * y[j]
        y[i] = s
    v = [0.0] * m
    for i in range(m - 1, -1, -1):
        row = lu[i]
        s = y[i]
        for j in range(i + 1, m):
            s = s - row[j] * v[j]
        v[i] = s / row[i]
    return v


def _channel_values(name: str, value, m: int) -> tuple:
    """A per-channel constant of m > 1 inputs: a number for every channel, or m numbers."""
    if isinstance(value, (list, tuple, np.ndarray)):
        vals = list(value)
        if len(vals) != m:
            raise DimensionError(f"{name} must have m = {m} entries (one per input channel), "
                                 f"got {len(vals)}")
        return tuple(vals)
    return (value,) * m


@dataclass(frozen=True)
class SMCParams:
    """Sliding-surface and adaptation constants.

    Attributes
    ----------
    C : 1-D array_like, length n, or 2-D, shape (m, n)
        Sliding-surface row vector (one input), or matrix of m > 1 inputs (one row per
        input channel; a matrix of one row is the row vector).
    k0 : float, or m floats
        Initial switching gain k(t0) >= 0 (per input channel; a number applies to every
        channel).
    kbar : float, or m floats
        Adaptation rate >= 0 of (13) and (22).
    psi : float, or m floats
        Boundary-layer width >= 0; 0 means the plain signum.
    eps, mu : float, or m floats
        Constants >= 0 of the sigma-adaptation (22).
    surface : Surface or int or str
    adaptation : Adaptation or int or str
    switching : Switching or int or str
        m > 1 inputs: the componentwise law (29) (default) or the unit-vector law (see
        the module documentation); one input has the law (29) only.
    internal_step : float
        Largest RK4 substep (s) of the nominal prediction of the integral term.
    sample_period : float
        The controller's sample period ``T_s >= 0`` (s); 0 samples at every
        communication point (see the module documentation).
    computation_delay : int
        0, or 1: the control computed at a sample instant is applied from the next.
    """

    C: tuple
    k0: float
    kbar: float = 0.0
    psi: float = 0.0
    eps: float = 0.0
    mu: float = 0.0
    surface: Surface = Surface.INTEGRAL
    adaptation: Adaptation = Adaptation.LINEAR
    internal_step: float = 1e-3
    sample_period: float = 0.0
    computation_delay: int = 0
    switching: Switching = Switching.COMPONENTWISE

    def __post_init__(self):
        try:
            C = np.asarray(self.C, dtype=float)
        except (TypeError, ValueError):
            raise DimensionError(f"C must be a row vector of n numbers or an m x n matrix, "
                                 f"got {self.C!r}") from None
        if C.ndim == 2 and C.shape[0] == 1:
            C = C[0]  # one row: the row vector of one input
        if C.ndim not in (1, 2) or C.size == 0:
            raise DimensionError(f"C must be a row vector of n numbers or an m x n matrix "
                                 f"(m > 1 inputs), got an array of shape {C.shape}")
        if not np.all(np.isfinite(C)):
            raise ControllerError(f"C must be finite, got {C.tolist()}")
        if C.ndim == 1:
            if not np.any(C):
                raise SlidingSurfaceError("C = 0 gives C B(p) = 0: the surface must be nonzero")
            object.__setattr__(self, "C", tuple(float(c) for c in C))
        else:
            zero = [i + 1 for i in range(C.shape[0]) if not np.any(C[i])]
            if zero:
                raise SlidingSurfaceError(f"row {zero[0]} of C is 0: C B(p) is singular; every "
                                          f"row of the surface must be nonzero")
            object.__setattr__(self, "C", tuple(tuple(float(c) for c in row) for row in C))
        m = self.n_inputs
        for name in CHANNEL_FIELDS:
            v = getattr(self, name)
            if m == 1 and isinstance(v, (list, tuple, np.ndarray)) and len(v) == 1:
                v = v[0]
            vals = _channel_values(name, v, m) if m > 1 else (v,)
            out = []
            for j, e in enumerate(vals):
                label = name if m == 1 else f"{name}[{j + 1}]"
                try:
                    e = float(e)
                except (TypeError, ValueError):
                    raise ControllerError(f"{label} must be a real number, got {e!r}") from None
                if not math.isfinite(e) or e < 0.0:
                    raise ControllerError(f"{label} must be finite and >= 0, got {e!r}")
                out.append(e)
            object.__setattr__(self, name, out[0] if m == 1 else tuple(out))
        step = self.internal_step
        if not (isinstance(step, (int, float)) and math.isfinite(step) and step > 0.0):
            raise ControllerError(f"internal_step must be finite and > 0 s, got {step!r}")
        object.__setattr__(self, "internal_step", float(step))
        ts = self.sample_period
        if isinstance(ts, bool) or not isinstance(ts, (int, float)) or not math.isfinite(ts) \
                or ts < 0.0:
            raise ControllerError(f"sample_period must be finite and >= 0 s (0: every "
                                  f"communication point), got {ts!r}")
        object.__setattr__(self, "sample_period", float(ts))
        d = self.computation_delay
        if isinstance(d, bool) or d not in (0, 1):
            raise ControllerError(f"computation_delay = {d!r} is not allowed; allowed: 0 (the "
                                  f"control applied at its sample instant), 1 (from the next)")
        object.__setattr__(self, "computation_delay", int(d))
        object.__setattr__(self, "surface", _enum(Surface, self.surface, "surface"))
        object.__setattr__(self, "adaptation", _enum(Adaptation, self.adaptation, "adaptation"))
        object.__setattr__(self, "switching", _enum(Switching, self.switching, "switching"))
        if m == 1 and self.switching is not Switching.COMPONENTWISE:
            raise ControllerError("switching = unit_vector needs m > 1 inputs: with one input "
                                  "the law is (29), u_as = -k (C B)^-1 sat(sigma / psi)")

    @property
    def n_inputs(self) -> int:
        """m, the number of inputs: the rows of ``C``."""
        return len(self.C) if self.C and isinstance(self.C[0], tuple) else 1

    @property
    def C_rows(self) -> tuple:
        """``C`` as m rows (one row for one input)."""
        return self.C if self.n_inputs > 1 else (self.C,)

    def channel(self, name: str) -> tuple:
        """The per-channel constant ``name`` (:data:`CHANNEL_FIELDS`) as m values."""
        v = getattr(self, name)
        return v if self.n_inputs > 1 else (v,)

    def replace(self, **changes) -> "SMCParams":
        """Validated copy with ``changes`` (unknown names raise TypeError)."""
        return replace(self, **changes)

    def to_dict(self) -> dict:
        """Plain data (m > 1: C as a list of rows, the per-channel constants as lists, and
        ``switching``)."""
        m = self.n_inputs
        plain = (lambda v: v) if m == 1 else list
        d = {"C": list(self.C) if m == 1 else [list(r) for r in self.C],
             **{name: plain(getattr(self, name)) for name in CHANNEL_FIELDS},
             "surface": self.surface.name.lower(), "adaptation": self.adaptation.name.lower(),
             "internal_step": self.internal_step, "sample_period": self.sample_period,
             "computation_delay": self.computation_delay}
        if m > 1:
            d["switching"] = self.switching.name.lower()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "SMCParams":
        return cls(**d)


@dataclass
class ControllerState:
    """The controller's memory; everything :class:`AdaptiveSMC` needs to continue.

    Attributes
    ----------
    t : float
        Time of the next communication point.
    k : float, or tuple of m floats
        Adaptive switching gain (one per input channel with m > 1 inputs).
    integral : 1-D array, length n
        ``int_{t0}^{t} (A(p) x + B(p) u_eq) dtau`` of (11).
    x_init : 1-D array or None
        ``x(t0)``, captured at the first :meth:`AdaptiveSMC.advance`.
    n_steps : int
        Number of communication steps taken.
    held : ControlOutput or None
        The outputs held since the last sample (None before the first).
    pending : ControlOutput or None
        ``computation_delay = 1``: the control computed at the last sample, applied
        from the next one.
    sample_start : float or None
        The time of the first sample (the origin of the sample instants).
    n_samples : int
        Number of samples taken.
    every_point : bool
        The controller samples at every communication point, since a step longer
        than ``sample_period`` was taken at a sample instant.
    """

    t: float
    k: "float | tuple"
    integral: np.ndarray
    x_init: np.ndarray | None = None
    n_steps: int = 0
    held: "ControlOutput | None" = None
    pending: "ControlOutput | None" = None
    sample_start: float | None = None
    n_samples: int = 0
    every_point: bool = False

    def copy(self) -> "ControllerState":
        return replace(self, integral=self.integral.copy(),
                       x_init=None if self.x_init is None else self.x_init.copy())

    def to_dict(self) -> dict:
        """JSON-serializable form (floats round-trip exactly through ``repr``)."""
        return {"t": self.t, "k": list(self.k) if isinstance(self.k, tuple) else self.k,
                "integral": self.integral.tolist(),
                "x_init": None if self.x_init is None else self.x_init.tolist(),
                "n_steps": self.n_steps,
                "held": None if self.held is None else self.held.to_list(),
                "pending": None if self.pending is None else self.pending.to_list(),
                "sample_start": self.sample_start, "n_samples": self.n_samples,
                "every_point": self.every_point}

    @classmethod
    def from_dict(cls, d: dict) -> "ControllerState":
        x_init = d.get("x_init")

        def output(v):
            if v is None:
                return None
            if len(v) != len(ControlOutput._fields):
                raise ValueError(f"a held output has {len(ControlOutput._fields)} entries, "
                                 f"got {len(v)}")
            return ControlOutput(*map(_floats, v))

        start = d.get("sample_start")
        return cls(float(d["t"]), _floats(d["k"]), np.array(d["integral"], dtype=float),
                   None if x_init is None else np.array(x_init, dtype=float), int(d["n_steps"]),
                   output(d.get("held")), output(d.get("pending")),
                   None if start is None else float(start), int(d.get("n_samples", 0)),
                   bool(d.get("every_point", False)))

    def __eq__(self, other):
        if not isinstance(other, ControllerState):
            return NotImplemented
        return self.to_dict() == other.to_dict()


def _floats(v):
    """A float, or a list of floats as a tuple (an entry per input channel)."""
    return tuple(float(e) for e in v) if isinstance(v, (list, tuple)) else float(v)


class ControlOutput(NamedTuple):
    """Controller outputs at one sample: floats, or with m > 1 inputs tuples of m floats
    (one per input channel)."""

    u: "float | tuple"
    u_eq: "float | tuple"
    u_as: "float | tuple"
    sigma: "float | tuple"
    k: "float | tuple"

    def to_list(self) -> list:
        """Plain data (tuples as lists)."""
        return [list(v) if isinstance(v, tuple) else v for v in self]


def _no_control(m: int) -> ControlOutput:
    """The control applied before the first one computed arrives (``computation_delay =
    1``)."""
    zero = 0.0 if m == 1 else (0.0,) * m
    return ControlOutput(zero, zero, zero, zero, zero)


class Evaluation(NamedTuple):
    """What :meth:`AdaptiveSMC.evaluate` computed at one communication point: the outputs,
    the checked input ``x``, and at a sample instant the vertex weights there and the
    control the law computed (``computed``; with ``computation_delay = 1`` it is applied
    from the next sample on, ``output`` holds the applied one); between sample instants
    ``weights`` and ``computed`` are None and ``output`` is the held one."""

    output: ControlOutput
    x: np.ndarray
    weights: np.ndarray | None
    computed: ControlOutput | None = None

    @property
    def sampled(self) -> bool:
        """True at a sample instant."""
        return self.computed is not None


class AdaptiveSMC:
    """TP-PDC equivalent control plus adaptive (integral) sliding-mode control.

    Parameters
    ----------
    A : 3-D array_like, shape (r, n, n)
        Vertex system matrices of the TP model.
    B : 3-D array_like, shape (r, n, m)
        Vertex input matrices (m inputs, those of ``params.C``).
    K : 3-D array_like, shape (r, m, n)
        PDC gains, one per vertex.
    weights : callable
        ``weights(p) -> (r,)`` vertex weights at the scheduling variables ``p``
        (e.g. ``TPModel.vertex_weights``); it raises for ``p`` outside its domain.
    scheduling : callable
        ``scheduling(x) -> p``, a sequence of N floats (the plant's ``p = p(x)``).
    params : SMCParams
    bounds : sequence of N (low, high, tol), optional
        The domain of ``p`` (the TP model's :meth:`~tpsmc.design.tp.TPModel.weight_tables`),
        for the message when ``p`` leaves it.
    names : sequence of N str, optional
        The names of the scheduling variables, for messages (default p1..pN).

    Notes
    -----
    Works for any TP model with ``n`` states and ``1 <= m <= n`` inputs.  Use
    :meth:`from_design` to build it from a ``TPModel`` and a ``PDCDesign``.
    """

    def __init__(self, A, B, K, weights: Callable, scheduling: Callable, params: SMCParams, *,
                 bounds=None, names=None):
        A = np.asarray(A, dtype=float)
        B = np.asarray(B, dtype=float)
        K = np.asarray(K, dtype=float)
        if A.ndim != 3 or A.shape[1] != A.shape[2]:
            raise DimensionError(f"A must have shape (r, n, n), got {A.shape}")
        r, n, _ = A.shape
        m = params.n_inputs
        if B.ndim == 2 and m == 1:
            B = B[:, :, None]
        if B.shape != (r, n, m):
            raise DimensionError(
                f"B must have shape (r, n, m) = ({r}, {n}, {m}) for the m = {m} input(s) of C, "
                f"got {B.shape}")
        if K.ndim == 2 and m == 1:
            K = K[:, None, :]
        if K.shape != (r, m, n):
            raise DimensionError(f"K must have shape (r, m, n) = ({r}, {m}, {n}), got {K.shape}")
        for name, arr in (("A", A), ("B", B), ("K", K)):
            if not np.all(np.isfinite(arr)):
                raise ControllerError(f"{name} must be finite; got non-finite entries in {name}")
        if not callable(scheduling):
            raise TypeError(f"scheduling must be a function x -> p, got {type(scheduling).__name__}")
        if any(len(row) != n for row in params.C_rows):
            raise DimensionError(f"C must have n = {n} entries" + ("" if m == 1 else " per row")
                                 + f", got {len(params.C_rows[0])}")
        self.params = params
        self.n_states = n
        self.n_inputs = m
        self.n_vertices = r
        self.A = A
        self.B = B
        self.K = K
        self.scheduling = scheduling
        self.bounds = None if bounds is None else tuple(tuple(map(float, b)) for b in bounds)
        self.names = tuple(names) if names is not None else tuple(
            f"p{k + 1}" for k in range(len(self.bounds or ())))
        self._weights = weights
        self._A = A.reshape(r, n * n)
        self._B = B.reshape(r, n * m)  # entry (l, j) of B at l m + j
        self._K = K.reshape(r, m * n)  # entry (i, l) of K at i n + l
        self._AB = np.hstack([self._A, self._B])
        self._C = [np.array(row) for row in params.C_rows]
        self._C_abs = sum(_abs_sum(c) for c in self._C)  # sum |C| over every entry

    @classmethod
    def from_design(cls, model, design, scheduling, params: SMCParams, *, outside: str = "error",
                    names=None):
        """Build from a ``TPModel`` (``vertex_matrices``, ``vertex_weights``, its domain)
        and a ``PDCDesign``; ``scheduling`` is ``x -> p`` (a plant's ``scheduling``)."""
        A, B = model.vertex_matrices()
        if outside not in ("error", "clamp"):
            raise ValueError(f"outside must be 'error' or 'clamp', got {outside!r}")
        weights = (lambda p: model.vertex_weights(p, outside=outside))
        bounds = [(t.lo, t.hi, t.tol) for t in model.weight_tables()]
        return cls(A, B, design.K, weights, scheduling, params, bounds=bounds, names=names)

    def with_params(self, params: SMCParams) -> "AdaptiveSMC":
        """The same TP model and gains with other surface/adaptation constants."""
        return AdaptiveSMC(self.A, self.B, self.K, self._weights, self.scheduling, params,
                           bounds=self.bounds, names=self.names)

    def with_gains(self, K) -> "AdaptiveSMC":
        """The same controller with other PDC gains ``K`` (r, m, n)."""
        return AdaptiveSMC(self.A, self.B, K, self._weights, self.scheduling, self.params,
                           bounds=self.bounds, names=self.names)

    # -- pieces --------------------------------------------------------------
    def scheduling_parameter(self, x: np.ndarray) -> tuple:
        """``p = p(x)``."""
        return tuple(self.scheduling(x))

    def domain_message(self, p, x) -> str | None:
        """Why ``p`` (at state ``x``) cannot be weighted: the first scheduling variable that
        is not finite or lies outside its domain (the native controller says the same)."""
        xs = [float(v) for v in x]
        for k, (v, (lo, hi, tol)) in enumerate(zip(p, self.bounds or ())):
            name = self.names[k] if k < len(self.names) else f"p{k + 1}"
            if not math.isfinite(v):
                return f"scheduling variable {name} = {float(v)!r} is not finite at x = {xs}"
            if not lo - tol <= v <= hi + tol:
                return (f"scheduling variable {name} = {float(v)!r} is outside the domain "
                        f"[{lo!r}, {hi!r}] at x = {xs}")
        return None

    def vertex_weights(self, x: np.ndarray) -> np.ndarray:
        p = self.scheduling(x)
        try:
            return self._weights(p)
        except ValueError as exc:
            msg = self.domain_message(p, x)
            raise DomainError(msg or f"scheduling variables p = {list(p)} at x = "
                                     f"{[float(v) for v in x]}: {exc}") from exc

    def _check_x(self, x, name="x") -> np.ndarray:
        if type(x) is not np.ndarray or x.dtype != float or x.ndim != 1:
            x = np.asarray(x, dtype=float).reshape(-1)
        if x.size != self.n_states:
            raise DimensionError(f"{name} must have n = {self.n_states} entries, got {x.size}")
        if not np.isfinite(x).all():
            raise ControllerError(f"{name} must be finite, got {x.tolist()}")
        return x

    def initial_state(self, t0: float = 0.0) -> ControllerState:
        """Fresh memory at ``t0``: ``k = k0``, zero integral, ``x(t0)`` taken at the first step."""
        return ControllerState(float(t0), self.params.k0, np.zeros(self.n_states), None, 0)

    def _pack(self, values: list):
        """A list of m channel values as an output field: a float (one input) or a tuple."""
        return values[0] if self.n_inputs == 1 else tuple(values)

    def surface_gain(self, w: np.ndarray):
        """``(C B(p), sum|C| sum|B(p)|)`` at the vertex weights ``w``: the m x m matrix as a
        list of rows, each entry summed term by term (model_controller.c ``surface_gain``)."""
        m = self.n_inputs
        Bp = _blend(w, self._B)
        cols = [Bp[j::m] for j in range(m)] if m > 1 else [Bp]
        CB = [[_dot(c, col) for col in cols] for c in self._C]
        return CB, self._C_abs * _abs_sum(Bp)

    def _law(self, state: ControllerState, x: np.ndarray, xd, w: np.ndarray):
        """Outputs at sample x with vertex weights w (pure)."""
        prm = self.params
        n, m = self.n_states, self.n_inputs
        CB, scale = self.surface_gain(w)
        lu, perm, pivot = lu_factor(CB, CB_RTOL * scale)
        if lu is None:
            p = self.scheduling_parameter(x)
            if m == 1:
                raise SlidingSurfaceError(
                    f"C B(p) = {pivot!r} at p = {list(p)} is not invertible (Assumption 2); "
                    f"choose C with C B(p) != 0 over the whole domain")
            raise SlidingSurfaceError(
                f"C B(p) at p = {list(p)} is not invertible (Assumption 2): its LU "
                f"factorization meets the pivot {pivot!r} in column {perm + 1}; choose C with "
                f"C B(p) nonsingular over the whole domain")
        Kp = _blend(w, self._K)
        u_eq = [-_dot(Kp[i * n:(i + 1) * n], x) for i in range(m)]
        if prm.surface is Surface.CONVENTIONAL:
            e = x if xd is None else x - xd
        else:
            x_init = x if state.x_init is None else state.x_init
            e = x - x_init - state.integral
        sigma = [_dot(c, e) for c in self._C]
        k = [state.k] if m == 1 else list(state.k)
        psi = prm.channel("psi")
        if prm.switching is Switching.UNIT_VECTOR:
            norm = math.sqrt(_sum_squares(sigma))
            switch = [s / (norm + ps) if norm + ps > 0.0 else 0.0 for s, ps in zip(sigma, psi)]
        else:
            switch = [sat(s / ps) if ps > 0.0 else (s > 0.0) - (s < 0.0)
                      for s, ps in zip(sigma, psi)]
        u_as = lu_solve(lu, perm, [-kj * sw for kj, sw in zip(k, switch)])
        pack = self._pack
        return ControlOutput(pack([a + b for a, b in zip(u_eq, u_as)]), pack(u_eq), pack(u_as),
                             pack(sigma), state.k)

    def next_sample(self, state: ControllerState) -> float | None:
        """The next sample instant of ``state``; None: the next communication point."""
        ts = self.params.sample_period
        if ts == 0.0 or state.every_point or state.sample_start is None:
            return None
        return state.sample_start + state.n_samples * ts

    def is_sample(self, state: ControllerState) -> bool:
        """True if the communication point ``state.t`` is a sample instant."""
        nxt = self.next_sample(state)
        return nxt is None or state.t >= nxt - time_tolerance(nxt)

    def evaluate(self, state: ControllerState, x, xd=None) -> "Evaluation":
        """The control outputs at the communication point ``state.t`` with input ``x``
        (and reference ``xd``), with what :meth:`step` needs to advance from them without
        evaluating the law again: at a sample instant the law at ``x``, between sample
        instants the held outputs.

        ``xd`` only enters the conventional surface; None means 0.
        """
        x = self._check_x(x)
        if xd is not None:
            xd = self._check_x(xd, "xd")
        if not self.is_sample(state):
            return Evaluation(state.held, x, None, None)
        w = self.vertex_weights(x)
        computed = self._law(state, x, xd, w)
        if self.params.computation_delay:
            a = state.pending if state.pending is not None else _no_control(self.n_inputs)
            return Evaluation(ControlOutput(a.u, a.u_eq, a.u_as, computed.sigma, computed.k),
                              x, w, computed)
        return Evaluation(computed, x, w, computed)

    def output(self, state: ControllerState, x, xd=None) -> ControlOutput:
        """The control outputs at the communication point ``state.t`` with input ``x``
        (and reference ``xd``) (:meth:`evaluate`'s ``output``)."""
        return self.evaluate(state, x, xd).output

    def rate_message(self, t: float, h: float) -> str:
        """What :meth:`step` reports once when a step of ``h`` at the sample instant ``t``
        is longer than the sample period (:attr:`ControllerState.every_point`)."""
        ts = self.params.sample_period
        return (f"the communication step h = {h!r} s at t = {t!r} s is longer than "
                f"sample_period = {ts!r} s: from t = {t!r} s on the controller samples at "
                f"every communication point (every {h!r} s), not every {ts!r} s; choose a "
                f"communication step that divides sample_period for the controller's own "
                f"rate")

    def k_rate(self, sigma, k):
        """``k'`` of the selected adaptation law: a float (one input), or a tuple of the
        channels' rates (m > 1: ``sigma``, ``k`` per channel; the unit-vector law adapts
        every channel on ``||sigma||``)."""
        prm = self.params
        if self.n_inputs == 1:
            return _k_rate(prm.adaptation, abs(sigma), k, prm.kbar, prm.eps, prm.mu)
        if prm.switching is Switching.UNIT_VECTOR:
            norm = math.sqrt(_sum_squares(sigma))
            a = (norm,) * self.n_inputs
        else:
            a = tuple(abs(s) for s in sigma)
        return tuple(_k_rate(prm.adaptation, *args) for args in
                     zip(a, k, prm.kbar, prm.eps, prm.mu))

    def step(self, state: ControllerState, x, xd, h: float, *,
             evaluated: "Evaluation | None" = None) -> tuple[ControlOutput, ControllerState]:
        """Outputs at the communication point ``state.t`` and the state after the step
        ``[state.t, state.t + h]``.

        At a sample instant the memory advances over the hold interval (the sample
        period, or ``h`` when the controller samples at every communication point);
        between instants only the time does.  Returns ``(output, new_state)``;
        ``state`` is not modified.  ``evaluated``: what :meth:`evaluate` returned for
        this very ``state``, ``x`` and ``xd`` (a host that read the outputs first); the
        law is then not evaluated again.

        Raises
        ------
        ControllerError
            ``h`` not finite and > 0, or a step between two sample instants that passes
            the next one (no communication point on it).
        """
        if not (isinstance(h, (int, float)) and math.isfinite(h) and h > 0.0):
            raise ControllerError(f"communication step h must be finite and > 0 s, got {h!r}")
        if evaluated is None:
            evaluated = self.evaluate(state, x, xd)
        out, x, w, computed = evaluated
        t = state.t
        ts = self.params.sample_period
        if computed is None:  # between sample instants: the outputs are held
            nxt = self.next_sample(state)
            if t + h > nxt + time_tolerance(nxt):
                raise ControllerError(
                    f"the step from t = {t!r} s over h = {h!r} s passes the sample instant "
                    f"{nxt!r} s: with sample_period = {ts!r} s the controller samples at "
                    f"t = {state.sample_start!r} s + k {ts!r} s and needs a communication "
                    f"point on each (choose h dividing sample_period, or sample_period = 0 "
                    f"to sample at every communication point)")
            return out, replace(state, t=t + h, n_steps=state.n_steps + 1)
        every = state.every_point or (ts > 0.0 and h > ts + time_tolerance(ts))
        hold = h if ts == 0.0 or every else ts
        x_init = x.copy() if state.x_init is None else state.x_init
        integral = state.integral
        if self.params.surface is Surface.INTEGRAL:  # along the applied (held) control
            integral = integral + self._nominal_integral(x, w, out.u_eq, out.u_as, hold)
        rate = self.k_rate(computed.sigma, state.k)
        if self.n_inputs == 1:
            k = state.k + hold * rate
            finite = math.isfinite(k)
        else:
            k = tuple(kj + hold * r for kj, r in zip(state.k, rate))
            finite = all(math.isfinite(kj) for kj in k)
        if not finite or not np.isfinite(integral).all():
            raise ControllerDivergedError(
                f"controller memory became non-finite at t = {t!r} s (k = "
                f"{list(k) if isinstance(k, tuple) else k!r}, "
                f"integral = {np.asarray(integral).tolist()})")
        new = ControllerState(t + h, k, integral, x_init, state.n_steps + 1, out,
                              computed if self.params.computation_delay else None,
                              t if state.sample_start is None else state.sample_start,
                              state.n_samples + 1, every)
        return out, new

    def advance(self, state: ControllerState, x, xd, h: float) -> ControllerState:
        """The state after holding the output for ``x`` over ``h`` (see :meth:`step`)."""
        return self.step(state, x, xd, h)[1]

    def _nominal_integral(self, x, w0, u_eq, u_as, h):
        """int over [t, t+h] of A(p) xh + B(p) u_eq along xh' = A(p) xh + B(p) (u_eq + u_as)
        (``B(p) v`` added channel by channel, model_controller.c ``nominal_rhs``)."""
        n, m = self.n_states, self.n_inputs
        if m == 1:
            u_eq, u_as = (u_eq,), (u_as,)
        try:
            nsub = n_substeps(h, self.params.internal_step)
        except ValueError as exc:
            raise ControllerError(str(exc)) from None
        dt = h / nsub
        AB, nn = self._AB, n * n

        def f(xh, w):
            ab = _blend(w, AB)  # A(p) and B(p) at once (each entry its own sum)
            Ap = ab[:nn].reshape(n, n)
            z = _matvec(Ap, xh)
            for j in range(m):
                z = z + ab[nn + j::m] * u_eq[j]
            d = z
            for j in range(m):
                d = d + ab[nn + j::m] * u_as[j]
            return d, z

        xh = x
        acc = np.zeros(n)
        w = w0
        for i in range(nsub):
            if i:
                w = self.vertex_weights(xh)
            d1, z1 = f(xh, w)
            x2 = xh + (0.5 * dt) * d1
            d2, z2 = f(x2, self.vertex_weights(x2))
            x3 = xh + (0.5 * dt) * d2
            d3, z3 = f(x3, self.vertex_weights(x3))
            x4 = xh + dt * d3
            d4, z4 = f(x4, self.vertex_weights(x4))
            xh = xh + (dt / 6.0) * (d1 + 2.0 * (d2 + d3) + d4)
            acc = acc + (dt / 6.0) * (z1 + 2.0 * (z2 + z3) + z4)
        return acc
