"""The plant descriptor shared by the TP transformation, the reference
simulation and the plant FMU."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

__all__ = ["PlantModel", "ParamInfo"]


@dataclass(frozen=True)
class ParamInfo:
    """Metadata of one plant parameter (used for FMU variable tables and CLIs)."""

    name: str
    unit: str
    description: str


@dataclass(frozen=True)
class PlantModel:
    """A plant ``x' = rhs(t, x, u, w, params)`` and its nominal LPV form.

    Attributes
    ----------
    name : str
        Registry key.
    n_states, n_inputs : int
    state_names : tuple of str
    rhs : callable
        ``rhs(t, x, u, w, params) -> dx`` (1-D array of length ``n_states``);
        ``u`` a float for single-input plants, ``w`` the scalar disturbance.
    params_type : type
        Frozen dataclass of the plant parameters (uncertainty, disturbance, x0).
    lpv : callable
        ``lpv(p) -> S(p) = [A(p) B(p)]`` of the *nominal* plant, shape
        ``(n, n+m)``; vectorized: ``p`` of shape ``(K, N)`` gives ``(K, n, n+m)``.
    lpv_domain : tuple of (low, high)
        Domain of the scheduling parameters.
    scheduling : 2-D array
        ``p = scheduling @ x`` (shape ``(N, n)``).
    param_info : tuple of ParamInfo
        Units and descriptions of the fields of ``params_type``.
    """

    name: str
    n_states: int
    n_inputs: int
    state_names: tuple[str, ...]
    rhs: Callable[..., np.ndarray]
    params_type: type
    lpv: Callable[[Any], np.ndarray]
    lpv_domain: tuple[tuple[float, float], ...]
    scheduling: np.ndarray
    param_info: tuple[ParamInfo, ...]
    description: str = ""

    def default_params(self, **changes):
        """Parameter object with the defaults of the paper, ``changes`` applied."""
        return self.params_type(**changes)

    def nominal_params(self, params=None):
        """``params`` with every uncertainty coefficient and the disturbance removed."""
        params = self.params_type() if params is None else params
        return params.nominal()

    def with_params(self, params, **changes):
        """Validated copy of ``params`` with ``changes``; unknown names raise TypeError."""
        names = {f.name for f in dataclasses.fields(self.params_type)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise TypeError(
                f"unknown parameter(s) {unknown} for plant {self.name!r}; allowed: {sorted(names)}")
        return dataclasses.replace(params, **changes)
