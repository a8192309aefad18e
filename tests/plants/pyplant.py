"""A plant written in Python (``"plants.pyplant:PLANT"``): the scalar test plant
x' = -a x + sin(x) + u + w with its LPV form A(q) = -a + sinc(q), q = x.  Such a plant gets
PythonFMU units only (they bundle this module; it may import numpy, math and plant_models)."""

import math

import numpy as np

from plant_models import ParamInfo, PlantModel, make_params_type

Params, INFO = make_params_type(
    "PyScalarParams", 1, (1.0,),
    [(ParamInfo("a", "1", "decay rate", min=0.0, tunable=True, nominal=2.0), 2.0)],
    w_amplitude=0.05, w_seed=3)


def rhs(t, x, u, w, p):
    x1 = float(x[0])
    return np.array((-p.a * x1 + math.sin(x1) + u + w,))


def lpv(P):
    P = np.asarray(P, dtype=float)
    single = P.ndim <= 1
    q = P.reshape(-1)
    safe = np.where(q != 0.0, q, 1.0)
    S = np.empty((q.size, 1, 2))
    S[:, 0, 0] = -2.0 + np.where(q != 0.0, np.sin(safe) / safe, 1.0)
    S[:, 0, 1] = 1.0
    return S[0] if single else S


def scheduling(x):
    return (float(x[0]),)


PLANT = PlantModel(name="pyscalar", n_states=1, n_inputs=1, state_names=("x",), rhs=rhs,
                   params_type=Params, lpv=lpv, lpv_domain=((-2.0, 2.0),),
                   scheduling=scheduling, param_info=INFO,
                   description="a scalar plant written in Python")
