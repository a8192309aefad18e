"""The input constraint with a bound per input channel (|u_eq,j| <= gamma_j), for plants
with several inputs.

References: the LMI's own meaning (for x in the invariant ellipsoid x^T X^-1 x <= 1,
max |K_i[j] x| = sqrt(K_i[j] X K_i[j]^T), and the ball ||x|| <= phi lies inside it when
X >= phi^2 I), the norm inequalities |u_j| <= ||u|| <= sqrt(m) max_j |u_j| (which order
the feasible sets, so the decay rates they allow), and m = 1, where both forms are one.
"""

import math

import numpy as np
import pytest

from tpsmc.design.decay import max_decay_rate
from tpsmc.design.lmis import verify_pdc
from tpsmc.design.pdc import PDCDesign, design_pdc
from tpsmc.runtime.errors import DimensionError, InfeasibleDesignError


def two_input_vertices():
    """Two double integrators, coupled through a scheduled term (two vertex systems),
    each driven by its own input."""
    A0 = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0],
                   [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    B = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 2.0]])
    out = []
    for c in (-0.5, 0.5):
        A = A0.copy()
        A[1, 2] = c
        A[3, 0] = -c
        out.append((A, B))
    return out


def test_every_channel_stays_within_its_own_bound():
    gamma, phi = (3.0, 8.0), 0.5
    d = design_pdc(two_input_vertices(), alpha=0.5, gamma=gamma, phi=phi)
    assert d.gamma == gamma and d.K.shape == (2, 2, 4)
    assert np.linalg.eigvalsh(d.X)[0] >= phi ** 2 * (1 - 1e-9)      # the phi-ball inside
    for Ki in d.K:
        for j, g in enumerate(gamma):
            assert math.sqrt(Ki[j] @ d.X @ Ki[j]) <= g * (1 + 1e-9)  # max over the ellipsoid
    assert {tuple(x["index"]) for x in d.details if x["family"] == "input_M"} == \
        {(i, j) for i in range(2) for j in range(2)}
    # the check of the solution sees the same: tightening a bound below what K needs fails
    need = max(math.sqrt(Ki[1] @ d.X @ Ki[1]) for Ki in d.K)
    A = np.stack([a for a, _ in two_input_vertices()])
    B = np.stack([b for _, b in two_input_vertices()])
    assert "input_M" in verify_pdc(A, B, d.K, d.X, alpha=0.5, gamma=(3.0, 0.9 * need),
                                   phi=phi)[2]
    assert PDCDesign.from_dict(d.to_dict()).gamma == gamma


def test_bounds_per_channel_lie_between_the_norm_forms():
    """||u|| <= g implies |u_j| <= g, and |u_j| <= g implies ||u|| <= g sqrt(2): the decay
    rates are ordered the same way (to the bisection's tolerance)."""
    g, phi, tol = 2.0, 0.5, 1e-3
    v = two_input_vertices()
    norm = max_decay_rate(v, gamma=g, phi=phi, tol=tol).rate
    per = max_decay_rate(v, gamma=(g, g), phi=phi, tol=tol).rate
    wide = max_decay_rate(v, gamma=g * math.sqrt(2.0), phi=phi, tol=tol).rate
    assert norm <= per * (1 + 2 * tol) and per <= wide * (1 + 2 * tol)


def test_one_input_the_two_forms_are_one():
    A = [np.array([[0.0, 1.0], [p, -1.0]]) for p in (-1.0, 1.0)]
    B = [np.array([[0.0], [1.0]])] * 2
    a = design_pdc(list(zip(A, B)), alpha=0.5, gamma=4.0, phi=0.5)
    b = design_pdc(list(zip(A, B)), alpha=0.5, gamma=[4.0], phi=0.5)
    np.testing.assert_allclose(a.K, b.K, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(a.X, b.X, rtol=1e-9, atol=1e-12)


def test_too_tight_bounds_say_by_how_much_to_relax():
    v = two_input_vertices()
    gamma, phi, alpha = (0.2, 0.4), 0.5, 1.0
    with pytest.raises(InfeasibleDesignError, match=r"a bound per input channel") as err:
        design_pdc(v, alpha=alpha, gamma=gamma, phi=phi)
    assert err.value.family == "input"
    factor = float(err.value.args[0].split("a factor >= ")[1].split(" ")[0])
    assert factor > 1.0
    # the factor is what the bounds need: grown by a little more, the design exists
    design_pdc(v, alpha=alpha, gamma=tuple(1.01 * factor * g for g in gamma), phi=phi)
    with pytest.raises(InfeasibleDesignError):
        design_pdc(v, alpha=alpha, gamma=tuple(0.95 * factor * g for g in gamma), phi=phi)


def test_a_bound_per_channel_needs_one_per_input():
    with pytest.raises(DimensionError, match=r"m = 2 numbers .*got 3"):
        design_pdc(two_input_vertices(), alpha=0.5, gamma=(1.0, 2.0, 3.0), phi=0.5)
    with pytest.raises(ValueError, match=r"gamma\[2\] must be finite and > 0"):
        design_pdc(two_input_vertices(), alpha=0.5, gamma=(1.0, -2.0), phi=0.5)


def test_a_scenario_takes_a_bound_per_input():
    from tpsmc.scenario import Scenario, ScenarioError, load_scenario

    data = load_scenario("fig34").to_dict()
    data["pdc"]["gamma"] = [5.0]
    one = Scenario.from_dict(data).design()
    np.testing.assert_allclose(one.pdc.K, load_scenario("fig34").design().pdc.K,
                               rtol=1e-9, atol=1e-12)
    data["pdc"]["gamma"] = [5.0, 5.0]
    with pytest.raises(ScenarioError, match=r"gamma: 2 bounds for a plant with 1 input"):
        Scenario.from_dict(data)
