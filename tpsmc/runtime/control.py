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
    "Surface", "Adaptation", "SMCParams", "ControllerState", "ControlOutput", "Evaluation",
    "AdaptiveSMC", "sat", "CB_RTOL", "TIME_RTOL", "time_tolerance",
]

#: ``C B(p)`` counts as not invertible when ``|C B(p)| <= CB_RTOL * sum|C| * sum|B(p)|``
#: (Assumption 2).  (The native controller uses the same value.)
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


def _blend(w, table) -> np.ndarray:
    """``sum_i w_i table[i]`` (table (r, m)), vertex by vertex from 0.0
    (model_controller.c ``blend``)."""
    return np.add.accumulate(w[:, None] * table, axis=0)[-1] + 0.0


def _matvec(M, v) -> np.ndarray:
    """``M v`` (M (n, n)), each row's sum column by column from 0.0
    (model_controller.c ``nominal_rhs``)."""
    return np.add.accumulate(M * v, axis=1)[:, -1] + 0.0


@dataclass(frozen=True)
class SMCParams:
    """Sliding-surface and adaptation constants.

    Attributes
    ----------
    C : 1-D array_like, length n
        Sliding-surface row vector.
    k0 : float
        Initial switching gain k(t0) >= 0.
    kbar : float
        Adaptation rate >= 0 of (13) and (22).
    psi : float
        Boundary-layer width >= 0; 0 means the plain signum.
    eps, mu : float
        Constants >= 0 of the sigma-adaptation (22).
    surface : Surface or int or str
    adaptation : Adaptation or int or str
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

    def __post_init__(self):
        C = np.asarray(self.C, dtype=float).reshape(-1)
        if C.size == 0:
            raise DimensionError("C must have at least one entry, got an empty array")
        if not np.all(np.isfinite(C)):
            raise ControllerError(f"C must be finite, got {C.tolist()}")
        if not np.any(C):
            raise SlidingSurfaceError("C = 0 gives C B(p) = 0: the surface must be nonzero")
        object.__setattr__(self, "C", tuple(float(c) for c in C))
        for name in ("k0", "kbar", "psi", "eps", "mu"):
            v = getattr(self, name)
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise ControllerError(f"{name} must be a real number, got {v!r}") from None
            if not math.isfinite(v) or v < 0.0:
                raise ControllerError(f"{name} must be finite and >= 0, got {v!r}")
            object.__setattr__(self, name, v)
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

    def replace(self, **changes) -> "SMCParams":
        """Validated copy with ``changes`` (unknown names raise TypeError)."""
        return replace(self, **changes)

    def to_dict(self) -> dict:
        return {"C": list(self.C), "k0": self.k0, "kbar": self.kbar, "psi": self.psi,
                "eps": self.eps, "mu": self.mu, "surface": self.surface.name.lower(),
                "adaptation": self.adaptation.name.lower(),
                "internal_step": self.internal_step, "sample_period": self.sample_period,
                "computation_delay": self.computation_delay}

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
    k : float
        Adaptive switching gain.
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
    k: float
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
        return {"t": self.t, "k": self.k, "integral": self.integral.tolist(),
                "x_init": None if self.x_init is None else self.x_init.tolist(),
                "n_steps": self.n_steps,
                "held": None if self.held is None else list(self.held),
                "pending": None if self.pending is None else list(self.pending),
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
            return ControlOutput(*map(float, v))

        start = d.get("sample_start")
        return cls(float(d["t"]), float(d["k"]), np.array(d["integral"], dtype=float),
                   None if x_init is None else np.array(x_init, dtype=float), int(d["n_steps"]),
                   output(d.get("held")), output(d.get("pending")),
                   None if start is None else float(start), int(d.get("n_samples", 0)),
                   bool(d.get("every_point", False)))

    def __eq__(self, other):
        if not isinstance(other, ControllerState):
            return NotImplemented
        return self.to_dict() == other.to_dict()


class ControlOutput(NamedTuple):
    """Controller outputs at one sample."""

    u: float
    u_eq: float
    u_as: float
    sigma: float
    k: float


#: The control applied before the first one computed arrives (``computation_delay = 1``).
_NO_CONTROL = ControlOutput(0.0, 0.0, 0.0, 0.0, 0.0)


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
    B : 3-D array_like, shape (r, n, 1)
        Vertex input matrices (single input).
    K : 3-D array_like, shape (r, 1, n)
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
    Works for any TP model with ``n`` states and one input.  Use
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
        if B.ndim == 2:
            B = B[:, :, None]
        if B.shape != (r, n, 1):
            raise DimensionError(
                f"B must have shape (r, n, 1) = ({r}, {n}, 1) for a single-input plant, got {B.shape}")
        if K.ndim == 2:
            K = K[:, None, :]
        if K.shape != (r, 1, n):
            raise DimensionError(f"K must have shape (r, 1, n) = ({r}, 1, {n}), got {K.shape}")
        for name, arr in (("A", A), ("B", B), ("K", K)):
            if not np.all(np.isfinite(arr)):
                raise ControllerError(f"{name} must be finite; got non-finite entries in {name}")
        if not callable(scheduling):
            raise TypeError(f"scheduling must be a function x -> p, got {type(scheduling).__name__}")
        if len(params.C) != n:
            raise DimensionError(f"C must have n = {n} entries, got {len(params.C)}")
        self.params = params
        self.n_states = n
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
        self._B = B.reshape(r, n)
        self._K = K.reshape(r, n)
        self._AB = np.hstack([self._A, self._B])
        self._C = np.array(params.C)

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
        """The same controller with other PDC gains ``K`` (r, 1, n)."""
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

    def _law(self, state: ControllerState, x: np.ndarray, xd, w: np.ndarray):
        """Outputs and the blended B(p) at sample x with vertex weights w (pure)."""
        prm = self.params
        C = self._C
        Bp = _blend(w, self._B)
        CB = _dot(C, Bp)
        scale = _abs_sum(C) * _abs_sum(Bp)
        if not (abs(CB) > CB_RTOL * scale and abs(CB) > 0.0):
            p = self.scheduling_parameter(x)
            raise SlidingSurfaceError(
                f"C B(p) = {CB!r} at p = {list(p)} is not invertible (Assumption 2); "
                f"choose C with C B(p) != 0 over the whole domain")
        u_eq = -_dot(_blend(w, self._K), x)
        if prm.surface is Surface.CONVENTIONAL:
            sigma = _dot(C, x) if xd is None else _dot(C, x - xd)
        else:
            x_init = x if state.x_init is None else state.x_init
            sigma = _dot(C, x - x_init - state.integral)
        k = state.k
        if prm.psi > 0.0:
            switch = sat(sigma / prm.psi)
        else:
            switch = (sigma > 0.0) - (sigma < 0.0)
        u_as = -k * switch / CB
        return ControlOutput(u_eq + u_as, u_eq, u_as, sigma, k), Bp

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
        computed = self._law(state, x, xd, w)[0]
        if self.params.computation_delay:
            a = state.pending if state.pending is not None else _NO_CONTROL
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

    def k_rate(self, sigma: float, k: float) -> float:
        """``k'`` of the selected adaptation law."""
        prm = self.params
        if prm.adaptation is Adaptation.FIXED:
            return 0.0
        a = abs(sigma)
        if prm.adaptation is Adaptation.LINEAR:
            return prm.kbar * a
        if k > prm.mu:
            d = a - prm.eps
            return prm.kbar * a * ((d > 0.0) - (d < 0.0))
        return prm.mu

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
        k = state.k + hold * self.k_rate(computed.sigma, state.k)
        if not math.isfinite(k) or not np.isfinite(integral).all():
            raise ControllerDivergedError(
                f"controller memory became non-finite at t = {t!r} s (k = {k!r}, "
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
        """int over [t, t+h] of A(p) xh + B(p) u_eq along xh' = A(p) xh + B(p) (u_eq + u_as)."""
        n = self.n_states
        try:
            nsub = n_substeps(h, self.params.internal_step)
        except ValueError as exc:
            raise ControllerError(str(exc)) from None
        dt = h / nsub
        AB, nn = self._AB, n * n

        def f(xh, w):
            ab = _blend(w, AB)  # A(p) and B(p) at once (each entry its own sum)
            Ap = ab[:nn].reshape(n, n)
            Bp = ab[nn:]
            z = _matvec(Ap, xh) + Bp * u_eq
            return z + Bp * u_as, z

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
