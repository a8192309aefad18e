"""Hand-written reference implementations of bundled plants, independent of the plant-file
compiler (plant_models.plant_file / codegen): the tests compare the generated code with them.

``paper27_rhs`` is the plant (27) of Zhao, Sun, Li (2013) written by hand in the operation
order of its plant file, ``paper27_lpv`` its nominal LPV form
(docs/method.md, section 1).
"""

import math

import numpy as np

PAPER27_DEFAULTS = dict(x0=(0.0, 0.0, -0.35), d1=0.3, d2=0.2, d3=0.4, db=1.0, w_offset=0.05,
                        w_amplitude=0.05, w_hold=1e-3, w_seed=0, internal_step=1e-3)


def paper27_rhs(t, x, u, w, params):
    """x' of (27): x1' = x2, x2' = x3, x3' = -(1 + d1 sin t) x1^2 - (1.5 + d2 cos t) x2
    - (1 + d3 sin t) x3 + (3 + db cos x1) u + w."""
    x1, x2, x3 = x[0], x[1], x[2]
    st = math.sin(t)
    dx3 = (-(1.0 + params.d1 * st) * x1 * x1
           - (1.5 + params.d2 * math.cos(t)) * x2
           - (1.0 + params.d3 * st) * x3
           + (3.0 + params.db * math.cos(x1)) * u + w)
    return np.array((x2, x3, dx3))


def paper27_lpv(p):
    """S(p) = [A(p) B] of the nominal (27), p = x1: (1,) -> (3, 4); (K, 1) -> (K, 3, 4)."""
    p = np.asarray(p, dtype=float)
    single = p.ndim <= 1
    pk = p.reshape(-1)
    S = np.zeros((pk.size, 3, 4))
    S[:, 0, 1] = 1.0
    S[:, 1, 2] = 1.0
    S[:, 2, 0] = -pk
    S[:, 2, 1] = -1.5
    S[:, 2, 2] = -1.0
    S[:, 2, 3] = 3.0
    return S[0] if single else S
