"""Tests of tpsmc.design.pdc: PDC design by the decay-rate and input-constraint LMIs.

Reference case: the TP vertices (28) of the paper's plant (docs/method.md, section 1),
A_i = [[0, 1, 0], [0, 0, 1], [a, -1.5, -1]] with a = +3 (vertex 0, weight
(3 - p)/6) and a = -3 (vertex 1, weight (3 + p)/6), B = [0, 0, 3]^T, p = x1 on
[-3, 3]; the paper's settings (docs/method.md, section 3): Figs 1-2 gamma = 0.5,
phi = 0.1, alpha = 0.1; Figs 3-6 gamma = 5, phi = 0.5, alpha = 1.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

pytest.importorskip("cvxpy")

import tpsmc.design.lmis as lmis
import tpsmc.design.pdc as pdc
from tpsmc.runtime.errors import DimensionError, DomainError, InfeasibleDesignError  # noqa: E402
from tpsmc.design.pdc import PDCDesign, design_pdc, overlapping_pairs
from tpsmc.design.hull_choice import best_hull
from tpsmc.design.decay import max_decay_rate
from tpsmc.design.lmis import INPUT_MARGIN_REL, verify_pdc

B0 = np.array([[0.0], [0.0], [3.0]])


def paper_vertices():
    """The paper's vertices (28) as a list of (A_i, B_i); vertex 0 has a = +3."""
    return [(np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [a, -1.5, -1.0]]), B0.copy())
            for a in (3.0, -3.0)]


def paper_weights(p):
    """Exact convex weights of the paper's vertices at p = x1 (A(3,1) = -p)."""
    return np.array([(3.0 - p) / 6.0, (3.0 + p) / 6.0])


SETTINGS = {
    "figs1-2": dict(alpha=0.1, gamma=0.5, phi=0.1),
    "figs3-6": dict(alpha=1.0, gamma=5.0, phi=0.5),
}


@pytest.fixture(scope="module", params=sorted(SETTINGS))
def paper_design(request):
    kw = SETTINGS[request.param]
    return kw, design_pdc(paper_vertices(), **kw)


def stacked():
    A = np.stack([a for a, _ in paper_vertices()])
    B = np.stack([b for _, b in paper_vertices()])
    return A, B


# --------------------------------------------------------------------------
# feasibility and the LMIs, recomputed here from K and X only


def test_paper_settings_feasible(paper_design):
    kw, d = paper_design
    assert d.K.shape == (2, 1, 3) and d.X.shape == (3, 3) and d.M.shape == (2, 1, 3)
    assert d.solver == "CLARABEL" and d.status == "optimal"
    assert d.pairs == ((0, 1),)
    assert (d.alpha, d.gamma, d.phi) == (kw["alpha"], kw["gamma"], kw["phi"])
    assert set(d.margins) == {"X_posdef", "decay_vertex", "decay_pair", "input_X", "input_M"}
    assert all(v >= 0.0 for v in d.margins.values())
    assert d.margins["decay_vertex"] > 0.0 and d.margins["X_posdef"] > 0.0
    # one record per LMI: X > 0, 2 vertices, 1 pair, phi^2 I <= X, 2 input blocks
    assert d.n_lmis == 7 and len(d.details) == 7
    assert d.design_rate == pytest.approx(kw["alpha"] * 1.01 + 1e-3)
    assert d.certified_rate >= kw["alpha"]
    assert d.input_gain_bound <= kw["gamma"] / kw["phi"]
    np.testing.assert_allclose(d.M, d.K @ d.X, rtol=0, atol=1e-14)


def test_lmis_hold_recomputed(paper_design):
    kw, d = paper_design
    alpha, gamma, phi = kw["alpha"], kw["gamma"], kw["phi"]
    A, B = stacked()
    K, X = d.K, d.X
    np.testing.assert_array_equal(X, X.T)
    P = np.linalg.inv(X)
    assert np.linalg.eigvalsh(X)[0] > 0.0
    # vertex: (A_i - B_i K_i)^T P + P (A_i - B_i K_i) + 2 alpha P < 0
    worst_vertex = np.inf
    for i in range(2):
        G = A[i] - B[i] @ K[i]
        Q = G.T @ P + P @ G + 2 * alpha * P
        assert np.linalg.eigvalsh(Q)[-1] < 0.0
        # the same LMI in the X variables, as the design reports it
        L = G @ X + X @ G.T + 2 * alpha * X
        worst_vertex = min(worst_vertex, -np.linalg.eigvalsh(L)[-1])
    assert d.margins["decay_vertex"] == pytest.approx(worst_vertex, rel=1e-9)
    # pair: (G_01 + G_10)^T P + P (G_01 + G_10) + 4 alpha P <= 0
    G = (A[0] - B[0] @ K[1]) + (A[1] - B[1] @ K[0])
    assert np.linalg.eigvalsh(G.T @ P + P @ G + 4 * alpha * P)[-1] <= 0.0
    L = G @ X + X @ G.T + 4 * alpha * X
    assert d.margins["decay_pair"] == pytest.approx(-np.linalg.eigvalsh(L)[-1], rel=1e-9)
    # input: K_i X K_i^T <= gamma^2 (||K_i x|| <= gamma on x^T X^-1 x <= 1), phi^2 I <= X
    for i in range(2):
        assert (K[i] @ X @ K[i].T).item() <= gamma ** 2
    assert np.linalg.eigvalsh(X)[0] >= phi ** 2
    assert d.margins["input_X"] == pytest.approx(np.linalg.eigvalsh(X)[0] - phi ** 2, abs=1e-15)
    # certified rate: the largest alpha' with every decay LMI holding
    assert d.certified_rate == pytest.approx(d.design_rate, rel=1e-6)


def test_paper_gains_reference():
    """Reference gains (Clarabel, this objective) for the two paper settings.

    For the Figs 3-6 setting the minimum-effort design makes both closed-loop
    vertex matrices equal (K_0 - K_1 = [2, 0, 0]: B is common, so the gains
    cancel the difference of the vertices) with poles about -1.01 +- 1.78j and
    -1.01.
    """
    d1 = design_pdc(paper_vertices(), **SETTINGS["figs1-2"])
    np.testing.assert_allclose(d1.K[:, 0, :], [[1.1254, 0.69692, 0.2575],
                                               [-0.03702, 0.27213, 0.23136]], atol=2e-3)
    d3 = design_pdc(paper_vertices(), **SETTINGS["figs3-6"])
    np.testing.assert_allclose(d3.K[:, 0, :], [[2.40895, 1.57504, 0.67767],
                                               [0.40895, 1.57504, 0.67767]], atol=2e-3)
    A, B = stacked()
    np.testing.assert_allclose(A[0] - B[0] @ d3.K[0], A[1] - B[1] @ d3.K[1], atol=1e-5)
    poles = np.sort_complex(np.linalg.eigvals(A[0] - B[0] @ d3.K[0]))
    assert np.all(poles.real < -1.0)


def test_without_input_constraint_same_gains():
    """Without gamma/phi the design is the same minimum-effort one, scaled to X >= I."""
    d = design_pdc(paper_vertices(), alpha=1.0)
    assert set(d.margins) == {"X_posdef", "decay_vertex", "decay_pair"}
    assert np.linalg.eigvalsh(d.X)[0] == pytest.approx(1.0, abs=1e-6)
    d3 = design_pdc(paper_vertices(), **SETTINGS["figs3-6"])
    np.testing.assert_allclose(d.K, d3.K, rtol=1e-4, atol=1e-5)
    assert d.gamma is None and d.phi is None


# --------------------------------------------------------------------------
# closed loop


def test_closed_loop_decay_and_input_bound(paper_design):
    """Nominal plant f0(x) + b0 u with u = -(sum_i w_i(x1) K_i) x from ||x0|| = phi."""
    from scipy.integrate import solve_ivp

    kw, d = paper_design
    alpha, gamma, phi = kw["alpha"], kw["gamma"], kw["phi"]
    P = np.linalg.inv(d.X)

    def u_of(x):
        return -(d.gain(paper_weights(x[0])) @ x)

    def f(t, x):
        u = u_of(x)[0]
        return np.array([x[1], x[2], -x[0] ** 2 - 1.5 * x[1] - x[2] + 3.0 * u])

    # the vertex-blended PDC loop equals the nominal plant: x' = sum w_i w_j (A_i - B_i K_j) x
    A, B = stacked()
    x = np.array([0.3, -0.2, 0.1])
    w = paper_weights(x[0])
    blended = sum(w[i] * w[j] * (A[i] - B[i] @ d.K[j]) for i in range(2) for j in range(2))
    np.testing.assert_allclose(blended @ x, f(0.0, x), atol=1e-14)

    lam, vec = np.linalg.eigh(d.X)
    x0s = [phi * vec[:, 0], -phi * vec[:, 0], np.array([0.0, 0.0, -phi]),
           phi * np.array([1.0, 1.0, 1.0]) / np.sqrt(3.0)]
    horizon = 3.0
    t_eval = np.linspace(0.0, horizon, 301)
    for x0 in x0s:
        assert np.linalg.norm(x0) == pytest.approx(phi)
        sol = solve_ivp(f, (0.0, horizon), x0, t_eval=t_eval, rtol=1e-10, atol=1e-13,
                        method="DOP853")
        assert sol.success
        X_t = sol.y.T
        V = np.einsum("ti,ij,tj->t", X_t, P, X_t)
        assert V[0] <= 1.0 + 1e-9                      # x0 lies in the ellipsoid
        bound = V[0] * np.exp(-2.0 * alpha * sol.t)
        assert np.all(V <= bound * (1.0 + 1e-7) + 1e-13)
        # pointwise: dV/dt = 2 x^T P f(x) <= -2 alpha V
        dV = np.array([2.0 * xt @ P @ f(0.0, xt) for xt in X_t])
        assert np.all(dV <= -2.0 * alpha * V + 1e-12)
        u = np.array([u_of(xt)[0] for xt in X_t])
        assert np.max(np.abs(u)) <= gamma
        assert np.max(np.abs(X_t[:, 0])) <= 3.0        # p = x1 stays in the TP domain


# --------------------------------------------------------------------------
# damping floor: the conic-sector pole region (Chilali and Gahinet 1996)


def sector_block(E, theta):
    """[[sin (E + E^T), cos (E - E^T)], [cos (E^T - E), sin (E + E^T)]], written out here."""
    st, ct = np.sin(theta), np.cos(theta)
    return np.block([[st * (E + E.T), ct * (E - E.T)], [ct * (E.T - E), st * (E + E.T)]])


def in_sector(eigs, zeta):
    """Re < 0 and |Im| <= tan(theta) |Re|, theta = arccos(zeta): damping ratio >= zeta."""
    tan_t = np.tan(np.arccos(zeta))
    return bool(np.all(eigs.real < 0.0) and np.all(np.abs(eigs.imag) <= tan_t * np.abs(eigs.real)))


@pytest.fixture(scope="module", params=sorted(SETTINGS))
def damped_design(request):
    kw = SETTINGS[request.param]
    return kw, design_pdc(paper_vertices(), damping=0.7, **kw)


def test_damping_vertex_eigenvalues_in_sector(damped_design):
    """Independent check: the eigenvalues of every A_i - B_i K_i have damping >= 0.7."""
    kw, d = damped_design
    A, B = stacked()
    assert d.damping == 0.7
    for i in range(2):
        eigs = np.linalg.eigvals(A[i] - B[i] @ d.K[i])
        assert in_sector(eigs, 0.7), eigs
        assert np.min(-eigs.real / np.abs(eigs)) >= 0.7
    # frozen-parameter blended loop sum_ij w_i w_j (A_i - B_i K_j): also in the sector
    for p in np.linspace(-3.0, 3.0, 13):
        w = paper_weights(p)
        G = sum(w[i] * w[j] * (A[i] - B[i] @ d.K[j]) for i in range(2) for j in range(2))
        assert in_sector(np.linalg.eigvals(G), 0.7), p
    # the undamped design does not meet the floor (Figs 3-6: damping ratio about 0.49)
    if kw == SETTINGS["figs3-6"]:
        ref = design_pdc(paper_vertices(), **kw)
        assert not in_sector(np.linalg.eigvals(A[0] - B[0] @ ref.K[0]), 0.7)


def test_damping_lmis_and_the_others_hold(damped_design):
    kw, d = damped_design
    alpha, gamma, phi = kw["alpha"], kw["gamma"], kw["phi"]
    A, B = stacked()
    K, X = d.K, d.X
    assert set(d.margins) == {"X_posdef", "decay_vertex", "decay_pair", "damping_vertex",
                              "damping_pair", "input_X", "input_M"}
    assert all(v >= 0.0 for v in d.margins.values())
    assert d.margins["damping_vertex"] > 0.0
    # X > 0, 2 decay vertex, 1 decay pair, 2 damping vertex, 1 damping pair, input 1 + 2
    assert d.n_lmis == 10
    assert sorted({r["family"] for r in d.details}) == sorted(d.margins)
    theta = np.arccos(0.7)
    M = K @ X
    E = [[A[i] @ X - B[i] @ M[j] for j in range(2)] for i in range(2)]
    worst = min(-np.linalg.eigvalsh(sector_block(E[i][i], theta))[-1] for i in range(2))
    assert worst > 0.0
    assert d.margins["damping_vertex"] == pytest.approx(worst, rel=1e-9)
    pair = -np.linalg.eigvalsh(sector_block(0.5 * (E[0][1] + E[1][0]), theta))[-1]
    assert pair >= 0.0
    assert d.margins["damping_pair"] == pytest.approx(pair, rel=1e-9)
    # the decay and input LMIs, recomputed from K and X
    P = np.linalg.inv(X)
    for i in range(2):
        G = A[i] - B[i] @ K[i]
        assert np.linalg.eigvalsh(G.T @ P + P @ G + 2 * alpha * P)[-1] < 0.0
        assert (K[i] @ X @ K[i].T).item() <= gamma ** 2
    G = (A[0] - B[0] @ K[1]) + (A[1] - B[1] @ K[0])
    assert np.linalg.eigvalsh(G.T @ P + P @ G + 4 * alpha * P)[-1] <= 0.0
    assert np.linalg.eigvalsh(X)[0] >= phi ** 2
    assert d.certified_rate >= alpha
    assert d.input_gain_bound <= gamma / phi
    # verify_pdc agrees and flags the undamped design
    margins, _, failed = verify_pdc(A, B, K, X, alpha=alpha, gamma=gamma, phi=phi,
                                    pairs=d.pairs, damping=0.7)
    assert failed == [] and margins == d.margins
    if kw == SETTINGS["figs3-6"]:
        ref = design_pdc(paper_vertices(), **kw)
        _, _, failed = verify_pdc(A, B, ref.K, ref.X, alpha=alpha, pairs=ref.pairs,
                                  damping=0.7)
        assert failed == ["damping_vertex", "damping_pair"]


def test_damping_none_is_bit_identical(paper_design):
    kw, d = paper_design                                  # designed without the keyword
    e = design_pdc(paper_vertices(), damping=None, **kw)
    np.testing.assert_array_equal(e.K, d.K)
    np.testing.assert_array_equal(e.X, d.X)
    assert e.margins == d.margins and e.details == d.details
    assert d.damping is None and "damping_vertex" not in d.margins


def test_damping_serialization_round_trip(damped_design):
    _, d = damped_design
    data = json.loads(json.dumps(d.to_dict(), allow_nan=False))
    assert data["damping"] == 0.7
    e = PDCDesign.from_dict(data)
    assert e.damping == 0.7 and e.margins == d.margins and e.details == d.details
    np.testing.assert_array_equal(e.K, d.K)
    # a dict written before the field existed reads as "no damping floor"
    old = {k: v for k, v in data.items() if k != "damping"}
    assert PDCDesign.from_dict(old).damping is None
    assert PDCDesign.from_dict({**data, "damping": None}).to_dict()["damping"] is None


def test_damping_infeasible_names_the_family():
    # a lightly damped mode (-0.1 +- 1j, damping 0.0995) that the input cannot move
    osc = [(np.array([[-0.1, 1.0], [-1.0, -0.1]]), np.zeros((2, 1)))]
    design_pdc(osc, alpha=0.05, damping=0.05)             # below its damping: feasible
    with pytest.raises(InfeasibleDesignError,
                       match=r"failed in the damping \(pole-region\) LMIs.*decay-rate LMIs "
                             r"alone are feasible.*Relax: lower damping") as exc:
        design_pdc(osc, alpha=0.05, damping=0.5)
    assert exc.value.family == "damping" and exc.value.suggestion == "lower damping"
    with pytest.raises(InfeasibleDesignError, match=r"damping \(pole-region\)") as exc:
        design_pdc(osc, alpha=0.05, gamma=1.0, phi=0.5, damping=0.5)
    assert exc.value.family == "damping"


def test_damping_with_tight_input_constraint_names_the_input_family():
    """Paper vertices: damping 0.999 is reachable, but not with gamma / phi = 10."""
    design_pdc(paper_vertices(), alpha=1.0, damping=0.999)
    with pytest.raises(InfeasibleDesignError,
                       match=r"failed in the input constraint.*decay-rate and damping LMIs "
                             r"alone are feasible at alpha = 1.0, damping = 0.999.*"
                             r"lower damping") as exc:
        design_pdc(paper_vertices(), damping=0.999, **SETTINGS["figs3-6"])
    assert exc.value.family == "input"
    assert "lower damping" in exc.value.suggestion


@pytest.mark.parametrize("value", [0, 0.0, 1, 1.0, -0.5, float("nan"), float("inf"), "0.7",
                                   True])
def test_damping_validation(value):
    with pytest.raises(DomainError,
                       match=r"damping must be a real number in the open interval \(0, 1\).*"
                             r"got " + repr(value).replace("(", r"\(").replace(".", r"\.")):
        design_pdc(paper_vertices(), alpha=1.0, damping=value)


# --------------------------------------------------------------------------
# infeasibility, determinism, solvers


def test_infeasible_input_constraint():
    # alpha = 5 is reachable (controllable, common B) but not with gamma / phi = 1
    with pytest.raises(InfeasibleDesignError,
                       match=r"failed in the input constraint.*raise gamma, lower phi, or "
                             r"lower alpha") as exc:
        design_pdc(paper_vertices(), alpha=5.0, gamma=0.5, phi=0.5)
    assert exc.value.family == "input"
    assert isinstance(exc.value, ValueError)
    # the message gives the gamma / phi ratio that would suffice
    assert "needs gamma / phi >=" in str(exc.value)


def test_infeasible_input_ratio_is_tight():
    """The ratio printed by the diagnosis is feasible (just above it) and tight."""
    with pytest.raises(InfeasibleDesignError) as exc:
        design_pdc(paper_vertices(), alpha=1.0, gamma=0.1, phi=0.5)
    msg = str(exc.value)
    ratio = float(msg.split("needs gamma / phi >= ")[1].split(" ")[0])
    assert 3.0 < ratio < 4.5
    design_pdc(paper_vertices(), alpha=1.0, gamma=1.01 * ratio * 0.5, phi=0.5)
    with pytest.raises(InfeasibleDesignError, match="input constraint"):
        design_pdc(paper_vertices(), alpha=1.0, gamma=0.97 * ratio * 0.5, phi=0.5)


def test_infeasible_decay_uncontrollable():
    # x' = x + 0 u: unstable and not stabilizable
    with pytest.raises(InfeasibleDesignError,
                       match=r"failed in the decay-rate LMIs.*Relax: lower alpha") as exc:
        design_pdc([([[1.0]], [[0.0]])], alpha=0.0)
    assert exc.value.family == "decay"


def test_infeasible_decay_pair_lmi():
    # each vertex is stabilizable on its own, the pair LMI (opposite input signs) is not
    verts = [([[1.0]], [[1.0]]), ([[1.0]], [[-1.0]])]
    with pytest.raises(InfeasibleDesignError, match=r"decay-rate.*1 pair LMIs"):
        design_pdc(verts, alpha=0.0)
    d = design_pdc(verts, alpha=0.0, pairs=[])      # vertices only: feasible
    assert d.pairs == () and "decay_pair" not in d.margins
    assert d.K[0, 0, 0] > 1.0 and d.K[1, 0, 0] < -1.0


def test_inaccurate_solution_rejected(monkeypatch):
    """A solution that does not verify is never returned (here: tolerance forced huge)."""
    monkeypatch.setattr(lmis, "VERIFY_RTOL", 10.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(InfeasibleDesignError,
                           match=r"CLARABEL: optimal, verification failed for X_posdef"):
            design_pdc(paper_vertices(), alpha=1.0, solver="CLARABEL")


def test_deterministic():
    d1 = design_pdc(paper_vertices(), **SETTINGS["figs3-6"])
    d2 = design_pdc(paper_vertices(), **SETTINGS["figs3-6"])
    np.testing.assert_array_equal(d1.K, d2.K)
    np.testing.assert_array_equal(d1.X, d2.X)


def test_scs_solver_verified():
    d = design_pdc(paper_vertices(), solver="scs", **SETTINGS["figs3-6"])
    assert d.solver == "SCS" and d.status in ("optimal", "optimal_inaccurate")
    assert all(v >= 0.0 for v in d.margins.values())
    ref = design_pdc(paper_vertices(), **SETTINGS["figs3-6"])
    np.testing.assert_allclose(d.K, ref.K, rtol=1e-4, atol=1e-4)


def test_fallback_to_scs(monkeypatch):
    real = pdc.solve_sdp

    def broken_clarabel(problem, name):
        if name == "CLARABEL":
            return "solver_error", 0.0, "simulated failure"
        return real(problem, name)

    monkeypatch.setattr(pdc, "solve_sdp", broken_clarabel)
    d = design_pdc(paper_vertices(), **SETTINGS["figs1-2"])
    assert d.solver == "SCS"
    assert d.margins["decay_vertex"] > 0.0 and d.margins["input_M"] >= 0.0


# --------------------------------------------------------------------------
# input forms, pairs, TP models


def test_input_forms_agree():
    A, B = stacked()
    d_pairs = design_pdc(paper_vertices(), alpha=0.5)
    d_stacked = design_pdc((A, B), alpha=0.5)
    d_b2d = design_pdc((A, B[:, :, 0]), alpha=0.5)               # B as (r, n): m = 1
    d_b1d = design_pdc([(a, b[:, 0]) for a, b in paper_vertices()], alpha=0.5)
    for d in (d_stacked, d_b2d, d_b1d):
        np.testing.assert_array_equal(d.K, d_pairs.K)


class FakeTPModel:
    """Duck-typed TP model: vertex_matrices() and sampled weights U."""

    def __init__(self, A, B, U):
        self._A, self._B, self.U = A, B, tuple(U)
        self.n_vertices = A.shape[0]

    def vertex_matrices(self):
        return self._A, self._B


def test_tp_model_duck_typed():
    A, B = stacked()
    grid = np.linspace(-3.0, 3.0, 101)
    model = FakeTPModel(A, B, [np.column_stack(paper_weights(grid))])
    d = design_pdc(model, **SETTINGS["figs3-6"])
    assert d.pairs == ((0, 1),)
    np.testing.assert_array_equal(d.K, design_pdc(paper_vertices(), **SETTINGS["figs3-6"]).K)


def test_overlapping_pairs():
    g = np.linspace(0.0, 1.0, 5)                      # 0, .25, .5, .75, 1
    hat0 = np.clip(1 - 2 * g, 0, None)                # > 0 on [0, .5)
    hat2 = np.clip(2 * g - 1, 0, None)                # > 0 on (.5, 1]
    U1 = np.column_stack([hat0, 1 - hat0 - hat2, hat2])
    assert overlapping_pairs([U1]) == [(0, 1), (1, 2)]
    # two parameters: linear index in C order over (i1, i2); mode 2 always overlaps
    U2 = np.column_stack([1 - g, g])
    pairs = overlapping_pairs([U1, U2])
    # vertex (i1, i2) -> 2 i1 + i2; pairs with i1 in {0, 2} on both sides never overlap
    assert (0, 4) not in pairs and (1, 5) not in pairs and (0, 5) not in pairs
    assert (0, 1) in pairs and (0, 2) in pairs and (2, 5) in pairs and (4, 5) in pairs
    assert len(pairs) == 15 - 4
    # linear interpolation: positive at neighbouring grid points only -> overlap
    U3 = np.array([[1.0, 0.0], [0.0, 1.0]])
    assert overlapping_pairs([U3]) == [(0, 1)]
    # round-off noise is not an overlap
    assert overlapping_pairs([np.array([[1.0, -1e-17], [1.0, 1e-17], [1.0, 0.0]])]) == []


def test_tp_model_overlap_prunes_pairs():
    g = np.linspace(0.0, 1.0, 5)
    hat0 = np.clip(1 - 2 * g, 0, None)
    hat2 = np.clip(2 * g - 1, 0, None)
    U = [np.column_stack([hat0, 1 - hat0 - hat2, hat2])]
    A = np.stack([a for a, _ in paper_vertices()] + [paper_vertices()[0][0] * 0.5])
    B = np.stack([B0] * 3)
    model = FakeTPModel(A, B, U)
    d = design_pdc(model, alpha=0.5)
    assert d.pairs == ((0, 1), (1, 2))
    assert design_pdc(model, alpha=0.5, pairs="all").pairs == ((0, 1), (0, 2), (1, 2))
    assert design_pdc(model, alpha=0.5, pairs=[(2, 0), (0, 2)]).pairs == ((0, 2),)


def test_tp_transform_model():
    """With the real TP transformation of the paper's LPV model, if available."""
    tp = pytest.importorskip("tpsmc.design.tp")
    if not hasattr(tp, "tp_transform"):
        pytest.skip("tpsmc.design.tp has no tp_transform yet")

    def lpv(p):
        return np.array([[0, 1, 0, 0], [0, 0, 1, 0], [-p[0], -1.5, -1, 3]], dtype=float)

    model = tp.tp_transform(lpv, [(-3.0, 3.0)], 101)
    A, B = model.vertex_matrices()
    assert A.shape == (2, 3, 3) and B.shape == (2, 3, 1)
    d = design_pdc(model, **SETTINGS["figs3-6"])
    assert d.pairs == ((0, 1),)
    assert all(v >= 0.0 for v in d.margins.values())
    # the vertices are (28) in some order: the blended gain at a point is the same
    ref = design_pdc(paper_vertices(), **SETTINGS["figs3-6"])
    order = [0, 1] if A[0][2, 0] > 0 else [1, 0]
    np.testing.assert_allclose(d.K, ref.K[order], rtol=1e-3, atol=1e-3)


# --------------------------------------------------------------------------
# the largest feasible decay rate (the design figure)


def _design_sup(a, b, gamma, phi):
    """Supremum of the alpha design_pdc accepts for one scalar vertex x' = a x + b u
    (b > 0) under ||u|| <= gamma for |x(0)| <= phi.

    The LMIs on the normalized scale: X >= 1 + eps, eta <= (gamma/phi)^2 (1 - eps),
    M^2 <= eta X and 2 (a + rate) X - 2 b M <= 0, so (a + rate)^2 X <= b^2 eta:
    rate <= b (gamma/phi) sqrt((1 - eps)/(1 + eps)) - a, with rate = 1.01 alpha + 1e-3.
    """
    eps = INPUT_MARGIN_REL
    rate = b * gamma / phi * np.sqrt((1 - eps) / (1 + eps)) - a
    return (rate - pdc.DECAY_MARGIN_ABS) / (1 + pdc.DECAY_MARGIN_REL)


@pytest.mark.parametrize("a, b, gamma, phi", [(1.0, 1.0, 2.0, 1.0), (-0.5, 2.0, 0.3, 0.5)])
def test_max_decay_rate_scalar_input_limit_is_analytic(a, b, gamma, phi):
    r = max_decay_rate([([[a]], [[b]])], gamma=gamma, phi=phi, tol=1e-3)
    sup = _design_sup(a, b, gamma, phi)
    lo, hi = r.bracket
    assert r.rate == lo and r.limit == "input" and r.feasible
    assert lo <= sup + 1e-9 and hi >= sup - 1e-6 and hi - lo <= 1e-3 * max(1.0, lo)
    assert (r.gamma, r.phi, r.damping, r.n_vertices, r.n_pairs) == (gamma, phi, None, 1, 0)
    # one solve at 0, the doublings, the halvings and one to tell decay from input
    assert r.n_solves >= 3 + int(np.log2(max(1.0, sup) / 1e-3))
    json.dumps(r.to_dict(), allow_nan=False)


def test_max_decay_rate_bracket_is_what_design_pdc_does():
    """Paper vertices, Figs 3-6 constraints and a damping floor: design_pdc accepts the
    reported rate and refuses the upper end for the reported reason."""
    kw = dict(gamma=5.0, phi=0.5, damping=0.6)
    r = max_decay_rate(paper_vertices(), tol=2e-2, solver="CLARABEL", **kw)
    lo, hi = r.bracket
    d = design_pdc(paper_vertices(), alpha=lo, solver="CLARABEL", **kw)
    assert d.certified_rate >= lo and r.limit in ("input", "damping")
    with pytest.raises(InfeasibleDesignError) as exc:
        design_pdc(paper_vertices(), alpha=hi, solver="CLARABEL", **kw)
    assert exc.value.family == r.limit
    assert lo >= 1.0                          # the paper designs at alpha = 1 under these
    assert hi - lo <= 2e-2 * max(1.0, lo)


def test_max_decay_rate_uncontrollable_mode_and_balancing():
    """An uncontrollable mode at -0.7 caps the decay rate at 0.7 (less the design
    margins).  The same system in coordinates scaled by 1e3 defeats the solver;
    balance=True solves it in balanced coordinates, where the LMIs are congruent,
    and finds the same bracket."""
    A = np.array([[-0.7, 0.0], [1.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    sup = (0.7 - pdc.DECAY_MARGIN_ABS) / (1 + pdc.DECAY_MARGIN_REL)
    r = max_decay_rate([(A, B)])
    assert r.bracket[0] <= sup < r.bracket[1] and r.limit == "decay"
    assert r.state_scaling is None
    D = np.diag([1e3, 1.0])
    As, Bs = np.linalg.inv(D) @ A @ D, np.linalg.inv(D) @ B      # A21 = 1000
    assert max_decay_rate([(As, Bs)]).rate is None               # numerically, not truly
    rb = max_decay_rate([(As, Bs)], balance=True)
    assert rb.bracket == r.bracket and rb.n_solves == r.n_solves
    assert rb.state_scaling[1] == 1.0 and 5e2 < 1 / rb.state_scaling[0] < 2e3
    with pytest.raises(DomainError, match=r"balance=True needs gamma = phi = None"):
        max_decay_rate([(A, B)], balance=True, gamma=1.0, phi=1.0)


def test_max_decay_rate_infeasible_and_unbounded():
    # opposite input signs: the pair LMI fails at alpha = 0 already
    r = max_decay_rate([([[1.0]], [[1.0]]), ([[1.0]], [[-1.0]])])
    assert r.rate is None and not r.feasible and r.bracket == (None, 0.0)
    assert r.limit == "decay" and r.n_solves == 1 and r.n_pairs == 1
    assert r.to_dict()["rate"] is None
    # common B, controllable: any rate is reachable without an input constraint
    r = max_decay_rate(paper_vertices(), alpha_max=8.0)
    assert (r.rate, r.bracket, r.limit, r.n_solves) == (8.0, (8.0, None), "alpha_max", 5)
    design_pdc(paper_vertices(), alpha=8.0)


@pytest.mark.parametrize("kwargs, match", [
    (dict(tol=0.0), r"tol must be finite and > 0; got 0.0"),
    (dict(start=-1.0), r"start must be finite and > 0; got -1.0"),
    (dict(start=2.0, alpha_max=1.0), r"alpha_max must be >= start = 2.0; got 1.0"),
    (dict(gamma=1.0), r"needs both gamma and phi; gamma was given but phi is None"),
    (dict(damping=1.5), r"damping must be a real number in the open interval"),
])
def test_max_decay_rate_validation(kwargs, match):
    with pytest.raises(DomainError, match=match):
        max_decay_rate(paper_vertices(), **kwargs)


# --------------------------------------------------------------------------
# the hull chosen by the design figure


def quadratic_lpv(p):
    """A one-parameter model with weights {1, p, p^2} (three functions), where the
    input gain grows with p^2: under an input constraint CLOSE allows more than CNO."""
    x = float(p[0])
    return np.array([[0.0, 1.0, 0.0], [-(1.0 + x), -0.5 - 0.3 * x * x, 1.0 + 0.5 * x * x]])


@pytest.fixture(scope="module")
def quadratic_selection():
    return best_hull(quadratic_lpv, [(-1.0, 2.0)], 31, hulls=("cno", "close", "box", "snnn"),
                     keep=4, tol=1e-2, gamma=2.0, phi=1.0)


def test_best_hull_picks_the_largest_feasible_rate(quadratic_selection):
    sel = quadratic_selection
    recs = sel.candidates
    assert [(r["hull"], r["keep"]) for r in recs] == [
        (h, [k]) for k in (3, 4) for h in ("cno", "close", "box", "snnn")]
    rated = [r for r in recs if r["rate"] is not None]
    best = max(rated, key=lambda r: r["rate"])
    assert sel.hull == best["hull"] == sel.model.hull and sel.keep == (best["keep"][0],)
    assert sel.figure.rate == best["rate"] and sel.model.n_vertices == best["n_vertices"]
    assert sel.hull != "cno"            # beyond the default: another hull allows more here
    assert any(r["rate"] is None for r in recs)                  # SNNN: infeasible at 0
    for r in rated:
        assert r["limit"] == "input" and r["bracket"][0] == r["rate"]
    # the figure is one design_pdc accepts for the chosen model
    d = design_pdc(sel.model, alpha=sel.figure.rate, gamma=2.0, phi=1.0)
    assert d.certified_rate >= sel.figure.rate
    data = json.loads(json.dumps(sel.to_dict(), allow_nan=False))
    assert data["hull"] == sel.hull and data["figure"]["rate"] == sel.figure.rate
    assert len(data["candidates"]) == 8 and data["rule"].startswith("largest feasible decay rate")


def test_best_hull_shares_the_figure_of_identical_models():
    """Two functions: every normal hull is the same closed form, bisected once; the
    default hull wins the tie."""
    verts = paper_vertices()

    def lpv(p):
        return np.concatenate([verts[0][0] * (3 - p[0]) / 6 + verts[1][0] * (3 + p[0]) / 6,
                               B0], axis=1)

    sel = best_hull(lpv, [(-3.0, 3.0)], 11, hulls=("cno", "close", "irno"), tol=0.05,
                    gamma=5.0, phi=0.5)
    assert sel.hull == "cno" and [r["same_as"] for r in sel.candidates] == [None, 0, 0]
    assert [r["n_solves"] for r in sel.candidates][1:] == [0, 0]
    assert len({r["rate"] for r in sel.candidates}) == 1 and sel.figure.rate >= 1.0


@pytest.mark.parametrize("kwargs, match", [
    (dict(hulls=()), r"hulls must name at least one hull type"),
    (dict(hulls=("cno", "tight")), r"hull = 'tight' is unknown"),
    (dict(max_vertices=0), r"max_vertices must be an integer >= 1; got 0"),
    (dict(keep=0), r"keep\[0\] = 0 is too small"),
])
def test_best_hull_validation(kwargs, match):
    with pytest.raises(DomainError, match=match):
        best_hull(quadratic_lpv, [(-1.0, 2.0)], 7, **kwargs)


def test_best_hull_skips_what_it_cannot_design():
    with pytest.raises(DomainError, match=r"every candidate was skipped.*3 vertices > "
                                          r"max_vertices = 2"):
        best_hull(quadratic_lpv, [(-1.0, 2.0)], 7, hulls=("cno",), max_vertices=2)


# --------------------------------------------------------------------------
# result object


def test_gain_and_serialization(tmp_path):
    d = design_pdc(paper_vertices(), **SETTINGS["figs3-6"])
    w = paper_weights(1.2)
    np.testing.assert_allclose(d.gain(w), w[0] * d.K[0] + w[1] * d.K[1], rtol=0, atol=1e-15)
    assert d.gain(np.stack([w, w])).shape == (2, 1, 3)
    with pytest.raises(DimensionError, match=r"weights w must have shape \(2,\)"):
        d.gain([1.0, 0.0, 0.0])
    with pytest.raises(DomainError, match="weights w must be finite"):
        d.gain([np.nan, 1.0])
    path = tmp_path / "pdc.json"
    path.write_text(json.dumps(d.to_dict()))
    e = PDCDesign.from_dict(json.loads(path.read_text()))
    np.testing.assert_array_equal(e.K, d.K)
    np.testing.assert_array_equal(e.X, d.X)
    assert e.margins == d.margins and e.pairs == d.pairs and e.details == d.details
    assert (e.alpha, e.gamma, e.phi, e.solver, e.status, e.objective) == \
        (d.alpha, d.gamma, d.phi, d.solver, d.status, d.objective)
    assert e.certified_rate == d.certified_rate
    # strict JSON: an unknown optional figure is null, not NaN
    f = PDCDesign.from_dict({k: v for k, v in d.to_dict().items() if k != "solver_time"})
    assert np.isnan(f.solver_time)
    json.dumps(f.to_dict(), allow_nan=False)
    assert f.to_dict()["solver_time"] is None
    with pytest.raises(ValueError, match="read-only"):
        d.K[0, 0, 0] = 1.0
    with pytest.raises(AttributeError):
        d.alpha = 2.0
    with pytest.raises(DomainError, match="lacks the keys"):
        PDCDesign.from_dict({"K": d.K.tolist()})
    with pytest.raises(DomainError, match="unknown PDC design format"):
        PDCDesign.from_dict({**d.to_dict(), "format": "other/9"})


def test_verify_pdc_detects_violation():
    d = design_pdc(paper_vertices(), **SETTINGS["figs3-6"])
    A, B = stacked()
    margins, details, failed = verify_pdc(A, B, d.K, d.X, alpha=1.0, gamma=5.0, phi=0.5,
                                          pairs=d.pairs)
    assert failed == [] and margins == d.margins
    # the same gains with a much higher rate or a much smaller gamma fail
    _, _, failed = verify_pdc(A, B, d.K, d.X, alpha=3.0, pairs=d.pairs)
    assert failed == ["decay_vertex", "decay_pair"]
    _, _, failed = verify_pdc(A, B, d.K, d.X, alpha=1.0, gamma=0.5, phi=0.5, pairs=d.pairs)
    assert failed == ["input_M"]
    _, _, failed = verify_pdc(A, B, d.K, d.X, alpha=1.0, gamma=5.0, phi=0.6, pairs=d.pairs)
    assert failed == ["input_X"]


# --------------------------------------------------------------------------
# validation


@pytest.mark.parametrize("kwargs, exc, match", [
    (dict(alpha=-0.1), DomainError, r"alpha must be finite and >= 0; got -0.1"),
    (dict(alpha=float("inf")), DomainError, r"alpha must be finite and >= 0; got inf"),
    (dict(alpha=float("nan")), DomainError, r"alpha must be finite and >= 0; got nan"),
    (dict(alpha="1"), DomainError, r"alpha must be a real number; got '1'"),
    (dict(alpha=True), DomainError, r"alpha must be a real number; got True"),
    (dict(alpha=1.0, gamma=0.0, phi=0.5), DomainError, r"gamma must be finite and > 0; got 0.0"),
    (dict(alpha=1.0, gamma=5.0, phi=-1.0), DomainError, r"phi must be finite and > 0; got -1.0"),
    (dict(alpha=1.0, gamma=5.0), DomainError,
     r"needs both gamma and phi; gamma was given but phi is None"),
    (dict(alpha=1.0, phi=0.5), DomainError,
     r"needs both gamma and phi; phi was given but gamma is None"),
    (dict(alpha=1.0, pairs="some"), DomainError, r"pairs must be 'overlap', 'all' or a list"),
    (dict(alpha=1.0, pairs=[(0, 2)]), DomainError,
     r"pair \(0, 2\) must hold two different vertex indices in \[0, 1\]"),
    (dict(alpha=1.0, pairs=[(1, 1)]), DomainError, r"two different vertex indices"),
    (dict(alpha=1.0, pairs=[(0, 1.0)]), DomainError, r"pair of vertex indices; got \(0, 1.0\)"),
    (dict(alpha=1.0, solver="NOSUCH"), DomainError, r"solver 'NOSUCH' is not an installed"),
    (dict(alpha=1.0, solver=3), DomainError, r"solver must be None or a cvxpy solver name"),
])
def test_argument_validation(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        design_pdc(paper_vertices(), **kwargs)


def test_matrix_validation():
    A, B = stacked()
    with pytest.raises(DimensionError, match=r"stacked vertex matrices A must have shape"):
        design_pdc((A[:, :2, :], B), alpha=1.0)
    with pytest.raises(DimensionError, match=r"B must have shape \(2, 3, m\) to match A"):
        design_pdc((A, B[:1]), alpha=1.0)
    with pytest.raises(DimensionError, match=r"vertex 1 has A_1 \(2, 2\).*expected the sizes"):
        design_pdc([paper_vertices()[0], (np.eye(2), np.ones((2, 1)))], alpha=1.0)
    with pytest.raises(DimensionError, match=r"B_0 must have shape \(3, m\)"):
        design_pdc([(A[0], np.ones((2, 1)))], alpha=1.0)
    with pytest.raises(DimensionError, match=r"A_0 must be a square"):
        design_pdc([(np.ones((3, 2)), B0)], alpha=1.0)
    with pytest.raises(DimensionError, match=r"vertex 0 must be a pair"):
        design_pdc([(A[0], B0, B0)], alpha=1.0)
    with pytest.raises(DimensionError, match=r"model_or_vertices must be a TP model"):
        design_pdc(A, alpha=1.0)
    with pytest.raises(DimensionError, match=r"model_or_vertices must be a TP model"):
        design_pdc([], alpha=1.0)
    bad = A.copy()
    bad[1, 2, 0] = np.nan
    with pytest.raises(DomainError, match=r"A must have finite entries only"):
        design_pdc((bad, B), alpha=1.0)
    with pytest.raises(DomainError, match=r"B_1 must have finite entries only"):
        design_pdc([paper_vertices()[0], (A[1], np.array([[0.0], [np.inf], [3.0]]))],
                   alpha=1.0)
    model = FakeTPModel(A, B, [np.ones((5, 3))])
    with pytest.raises(DimensionError, match=r"product must equal the number of vertices 2"):
        design_pdc(model, alpha=1.0)


def test_verify_pdc_validation():
    A, B = stacked()
    d = design_pdc(paper_vertices(), alpha=1.0)
    with pytest.raises(DimensionError, match=r"K has shape \(1, 1, 3\); expected \(2, 1, 3\)"):
        verify_pdc(A, B, d.K[:1], d.X, alpha=1.0)
    with pytest.raises(DimensionError, match=r"X has shape \(2, 2\); expected \(3, 3\)"):
        verify_pdc(A, B, d.K, d.X[:2, :2], alpha=1.0)
    with pytest.raises(DomainError, match=r"give both gamma and phi or neither"):
        verify_pdc(A, B, d.K, d.X, alpha=1.0, gamma=5.0)


def test_module_doctests():
    import doctest

    assert doctest.testmod(pdc).failed == 0
