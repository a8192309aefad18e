"""The uncertain nonlinear plant (27) of Zhao, Sun, Li (2013)::

    x1' = x2
    x2' = x3
    x3' = -(1 + d1 sin t) x1^2 - (1.5 + d2 cos t) x2 - (1 + d3 sin t) x3
          + (3 + db cos x1) u + w

with the paper's values d1 = 0.3, d2 = 0.2, d3 = 0.4, db = 1 and x(0) = [0, 0, -0.35].

Nominal part (uncertainty removed, SPEC section 1)::

    f0(x) = [x2, x3, -x1^2 - 1.5 x2 - x3],  b0 = [0, 0, 3]

(the paper prints ``+x1^2``, which contradicts (27); read as a typo).  Its LPV
form with the scheduling parameter p = x1 on [-3, 3] is
``A(p) = [[0, 1, 0], [0, 0, 1], [-p, -1.5, -1]]``, ``B = [0, 0, 3]^T``, exact
because ``-x1^2 = (-x1) x1``.

The disturbance ``w`` is :class:`plant_models.disturbance.Disturbance` with the
settings of :class:`Paper27Params`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .base import ParamInfo, PlantModel
from .disturbance import Disturbance

__all__ = ["Paper27Params", "rhs", "lpv", "PLANT", "LPV_DOMAIN", "SCHEDULING"]


@dataclass(frozen=True)
class Paper27Params:
    """Parameters of plant (27); defaults are the paper's.

    Attributes
    ----------
    x0 : tuple of 3 floats
        Initial state.
    d1, d2, d3 : float
        Uncertainty amplitudes of the x1^2, x2 and x3 coefficients
        (``sin t``, ``cos t``, ``sin t``).
    db : float
        Uncertainty of the input gain, ``(3 + db cos x1)``.
    w_offset, w_amplitude, w_hold, w_seed :
        Disturbance ``w = w_offset + w_amplitude * eta_j`` held for ``w_hold``
        seconds, ``eta_j`` = SplitMix64(w_seed, j) mapped to [-1, 1).
    internal_step : float
        Largest internal RK4 step of the plant integrator (s).
    """

    x0: tuple[float, float, float] = (0.0, 0.0, -0.35)
    d1: float = 0.3
    d2: float = 0.2
    d3: float = 0.4
    db: float = 1.0
    w_offset: float = 0.05
    w_amplitude: float = 0.05
    w_hold: float = 1e-3
    w_seed: int = 0
    internal_step: float = 1e-3

    def __post_init__(self):
        x0 = tuple(float(v) for v in np.asarray(self.x0, dtype=float).reshape(-1))
        if len(x0) != 3:
            raise ValueError(f"x0 must have 3 entries, got {len(x0)}: {self.x0!r}")
        object.__setattr__(self, "x0", x0)
        for name in ("d1", "d2", "d3", "db", "w_offset", "w_amplitude", "w_hold", "internal_step", *()):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v!r}")
        if not all(math.isfinite(v) for v in x0):
            raise ValueError(f"x0 must be finite, got {x0!r}")
        if self.internal_step <= 0.0:
            raise ValueError(f"internal_step must be > 0 s, got {self.internal_step!r}")
        if self.w_hold <= 0.0:
            raise ValueError(f"w_hold must be > 0 s, got {self.w_hold!r}")
        if self.w_amplitude < 0.0:
            raise ValueError(f"w_amplitude must be >= 0, got {self.w_amplitude!r}")
        if int(self.w_seed) != self.w_seed:
            raise ValueError(f"w_seed must be an integer, got {self.w_seed!r}")

    def nominal(self) -> "Paper27Params":
        """The nominal plant: no uncertainty, no disturbance."""
        return replace(self, d1=0.0, d2=0.0, d3=0.0, db=0.0, w_offset=0.0, w_amplitude=0.0)

    def disturbance(self) -> Disturbance:
        """A fresh disturbance generator for these settings."""
        return Disturbance(self.w_offset, self.w_amplitude, self.w_hold, self.w_seed)


def rhs(t: float, x, u: float, w: float, params: Paper27Params) -> np.ndarray:
    """Right-hand side of (27): ``x' = f(t, x) + b(x) u + [0, 0, w]``."""
    x1, x2, x3 = x[0], x[1], x[2]
    st = math.sin(t)
    dx3 = (-(1.0 + params.d1 * st) * x1 * x1
           - (1.5 + params.d2 * math.cos(t)) * x2
           - (1.0 + params.d3 * st) * x3
           + (3.0 + params.db * math.cos(x1)) * u + w)
    return np.array((x2, x3, dx3))


LPV_DOMAIN = ((-3.0, 3.0),)
SCHEDULING = np.array([[1.0, 0.0, 0.0]])


def lpv(p) -> np.ndarray:
    """Nominal LPV system matrix ``S(p) = [A(p) B]`` with ``p = x1``.

    ``p`` of shape ``(1,)`` gives ``(3, 4)``; ``(K, 1)`` gives ``(K, 3, 4)``.
    """
    p = np.asarray(p, dtype=float)
    single = p.ndim <= 1
    pk = p.reshape(-1, 1)[:, 0] if not single else p.reshape(-1)[:1]
    if p.ndim > 2 or (p.ndim == 2 and p.shape[1] != 1) or (single and p.size != 1):
        raise ValueError(f"p must have 1 entry (x1) per point, got shape {p.shape}")
    S = np.zeros((pk.size, 3, 4))
    S[:, 0, 1] = 1.0
    S[:, 1, 2] = 1.0
    S[:, 2, 0] = -pk
    S[:, 2, 1] = -1.5
    S[:, 2, 2] = -1.0
    S[:, 2, 3] = 3.0
    return S[0] if single else S


_INFO = (
    ParamInfo("x0", "", "initial state x(0)"),
    ParamInfo("d1", "1", "uncertainty amplitude of the x1^2 coefficient: -(1 + d1 sin t) x1^2"),
    ParamInfo("d2", "1", "uncertainty amplitude of the x2 coefficient: -(1.5 + d2 cos t) x2"),
    ParamInfo("d3", "1", "uncertainty amplitude of the x3 coefficient: -(1 + d3 sin t) x3"),
    ParamInfo("db", "1", "uncertainty of the input gain: (3 + db cos x1) u"),
    ParamInfo("w_offset", "1", "disturbance offset: w = w_offset + w_amplitude * eta_j"),
    ParamInfo("w_amplitude", "1", "disturbance amplitude (eta_j uniform on [-1, 1))"),
    ParamInfo("w_hold", "s", "hold time of each disturbance value"),
    ParamInfo("w_seed", "", "seed of the counter-based disturbance generator (SplitMix64)"),
    ParamInfo("internal_step", "s", "largest internal RK4 step of the plant"),
)

PLANT = PlantModel(
    name="paper27",
    n_states=3,
    n_inputs=1,
    state_names=("x1", "x2", "x3"),
    rhs=rhs,
    params_type=Paper27Params,
    lpv=lpv,
    lpv_domain=LPV_DOMAIN,
    scheduling=SCHEDULING,
    param_info=_INFO,
    description="Uncertain third-order nonlinear plant (27) of Zhao, Sun, Li (2013)",
)
