"""TP model transformation (tpsmc.design.tp) against reference LPV models with known results.

The catalogue:

* ``paper27`` -- the nominal plant (27) of Zhao, Sun, Li (2013) in LPV form, p = x1 on
  [-3, 3]; exact with two vertices (28), affine weights (3 - p)/6, (3 + p)/6.
* ``tora`` -- the translational oscillator with a rotating actuator (RTAC benchmark:
  R. T. Bupp, D. S. Bernstein, V. T. Coppola, "A benchmark problem for nonlinear
  control design", Int. J. Robust Nonlinear Control 8:307-310, 1998), p = (x3, x4)
  on [-pi/4, pi/4] x [-0.5, 0.5]; exact ranks 5 and 2 (TPtool's example).
* ``wing`` -- the prototypical aeroelastic wing section (T. W. Strganac, J. Ko,
  A. J. Kurdila, 1997-2000; TP form of P. Baranyi, IEEE TIE 51(2) 2004),
  p = (U, alpha) on [15, 45] x [-0.1, 0.1]; exact ranks 3 and 2.

TPtool's CNO tightness (mean of the p1 weight maxima, measured in GNU Octave; docs/tp.md):
TORA 0.747, wing 0.855.
"""

import doctest
import json
import math
from pathlib import Path

import numpy as np
import pytest

import tpsmc.design.lp as lp
import tpsmc.design.hulls as hulls
import tpsmc.design.tp as tp
from tpsmc.runtime.errors import DimensionError, DomainError, ModelError
from tpsmc.design.tp import (HULLS, TPModel, core_tensor, hosvd_lpv, make_grid, sample_lpv,
                             tp_error, tp_transform)
from tpsmc.design.hulls import hull_transform

from reference_plants import paper27_lpv


# ---------------------------------------------------------------------------
# reference models
# ---------------------------------------------------------------------------
TORA_EPS = 0.2


def tora_lpv(p):
    """TORA in LPV form (derived from Bupp et al. 1998, dimensionless, eps = 0.2).

    With x = (xi, xi', theta, theta') and d = 1 - eps^2 cos^2 x3, solving
    xi'' + xi = eps (theta'^2 sin theta - theta'' cos theta), theta'' = -eps xi''
    cos theta + u gives x2' = (-x1 + eps x4^2 sin x3 - eps cos x3 u) / d and
    x4' = (eps cos x3 (x1 - eps x4^2 sin x3) + u) / d; one of the two x4 factors goes
    into A, so A depends on x3 through {1, 1/d, sin/d, cos/d, cos sin/d} (rank 5)
    and on x4 through {1, x4} (rank 2).  ``p`` (2,) -> (4, 5); (K, 2) -> (K, 4, 5).
    """
    p = np.asarray(p, dtype=float)
    single = p.ndim == 1
    P = p.reshape(-1, 2)
    x3, x4 = P[:, 0], P[:, 1]
    c, s = np.cos(x3), np.sin(x3)
    d = 1.0 - TORA_EPS ** 2 * c ** 2
    S = np.zeros((P.shape[0], 4, 5))
    S[:, 0, 1] = 1.0
    S[:, 2, 3] = 1.0
    S[:, 1, 0] = -1.0 / d
    S[:, 1, 3] = TORA_EPS * x4 * s / d
    S[:, 1, 4] = -TORA_EPS * c / d
    S[:, 3, 0] = TORA_EPS * c / d
    S[:, 3, 3] = -TORA_EPS ** 2 * x4 * c * s / d
    S[:, 3, 4] = 1.0 / d
    return S[0] if single else S


TORA_DOMAIN = [(-math.pi / 4, math.pi / 4), (-0.5, 0.5)]
TORA_DEP = np.zeros((4, 5, 2), dtype=bool)
for _i, _j in ((1, 0), (1, 4), (3, 0), (3, 4)):
    TORA_DEP[_i, _j, 0] = True
for _i, _j in ((1, 3), (3, 3)):
    TORA_DEP[_i, _j, :] = True

# wing section: Ko, Kurdila, Strganac (1997) data as used by Baranyi (2004)
_W = dict(b=0.135, a=-0.6, m=12.387, Ia=0.065, ch=27.43, ca=0.036, kh=2844.4, rho=1.225,
          cla=6.28, clb=3.358, cmb=-0.635)
_W["xa"] = (0.0873 - (_W["b"] + _W["a"] * _W["b"])) / _W["b"]
_W["cma"] = (0.5 + _W["a"]) * _W["cla"]


def wing_k_alpha(alpha):
    """Torsional stiffness k_alpha(alpha), a quartic (Ko et al. 1997)."""
    return 2.82 * (1 - 22.1 * alpha + 1315.5 * alpha ** 2 - 8580 * alpha ** 3
                   + 17289.7 * alpha ** 4)


def wing_lpv(p):
    """Prototypical wing section in LPV form, x = (h, alpha, h', alpha'), u = beta.

    M [h''; alpha''] + C [h'; alpha'] + K [h; alpha] = [-L; M_a] with quasi-steady
    lift L = rho U^2 b (c_la (alpha + h'/U + (1/2 - a) b alpha'/U) + c_lb beta) and
    moment M_a = rho U^2 b^2 (c_ma (...) + c_mb beta); the nonlinear spring
    k_alpha(alpha) alpha is written k_alpha(alpha) * alpha.  A depends on U through
    {1, U, U^2} (rank 3) and on alpha through {1, k_alpha(alpha)} (rank 2).
    """
    w = _W
    p = np.asarray(p, dtype=float)
    single = p.ndim == 1
    P = p.reshape(-1, 2)
    U, al = P[:, 0], P[:, 1]
    K = P.shape[0]
    b, a, rho = w["b"], w["a"], w["rho"]
    Mi = np.linalg.inv(np.array([[w["m"], w["m"] * w["xa"] * b],
                                 [w["m"] * w["xa"] * b, w["Ia"]]]))
    Kt = np.zeros((K, 2, 2))
    Kt[:, 0, 0] = w["kh"]
    Kt[:, 0, 1] = rho * U ** 2 * b * w["cla"]
    Kt[:, 1, 1] = wing_k_alpha(al) - rho * U ** 2 * b ** 2 * w["cma"]
    Ct = np.zeros((K, 2, 2))
    Ct[:, 0, 0] = w["ch"] + rho * U * b * w["cla"]
    Ct[:, 0, 1] = rho * U * b ** 2 * w["cla"] * (0.5 - a)
    Ct[:, 1, 0] = -rho * U * b ** 2 * w["cma"]
    Ct[:, 1, 1] = w["ca"] - rho * U * b ** 3 * w["cma"] * (0.5 - a)
    g = np.stack([-rho * U ** 2 * b * w["clb"], rho * U ** 2 * b ** 2 * w["cmb"]], axis=-1)
    S = np.zeros((K, 4, 5))
    S[:, 0, 2] = 1.0
    S[:, 1, 3] = 1.0
    S[:, 2:, 0:2] = -Mi @ Kt
    S[:, 2:, 2:4] = -Mi @ Ct
    S[:, 2:, 4] = g @ Mi.T
    return S[0] if single else S


WING_DOMAIN = [(15.0, 45.0), (-0.1, 0.1)]


def three_param_lpv(p):
    """A small 3-parameter model: ranks 3 ({1, p1, p1^2}), 2, 2."""
    p1, p2, p3 = (float(v) for v in p)
    return np.array([[0.0, 1.0, 0.0], [-(1.0 + p1 * p2), -p3, 1.0 + p1 ** 2]])


CASES = {
    "paper27": dict(lpv=paper27_lpv, domain=[(-3.0, 3.0)], grid=25, ranks=(2,)),
    "tora": dict(lpv=tora_lpv, domain=TORA_DOMAIN, grid=23, ranks=(5, 2)),
    "wing": dict(lpv=wing_lpv, domain=WING_DOMAIN, grid=31, ranks=(3, 2)),
    "three": dict(lpv=three_param_lpv, domain=[(-1.0, 2.0), (0.0, 1.0), (-1.0, 1.0)],
                  grid=(7, 5, 5), ranks=(3, 2, 2)),
}

_MODELS = {}


def model_of(name, hull="cno", **kw):
    """Cached transforms (deterministic, so sharing them between tests is safe)."""
    key = (name, hull, tuple(sorted(kw.items())))
    if key not in _MODELS:
        c = CASES[name]
        _MODELS[key] = tp_transform(c["lpv"], c["domain"], c["grid"], hull=hull, **kw)
    return _MODELS[key]


def grid_rows(model):
    mesh = np.meshgrid(*model.grid_points, indexing="ij")
    return np.column_stack([m.reshape(-1) for m in mesh])


def random_points(domain, n, seed=1):
    lo = np.array([d[0] for d in domain])
    hi = np.array([d[1] for d in domain])
    return lo + (hi - lo) * np.random.default_rng(seed).random((n, len(domain)))


def assert_sn_nn(U):
    assert np.all(U >= 0.0)
    np.testing.assert_allclose(U.sum(axis=1), 1.0, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------
# the paper's model (28)
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("hull", ["cno", "ino", "irno", "close", "box"])
def test_paper27_two_vertices_and_affine_weights(hull):
    m = model_of("paper27", hull)
    assert m.n_vertices == 2 and m.U[0].shape == (25, 2)
    assert (m.n_states, m.n_inputs, m.n_params) == (3, 1, 1)
    (A1, B1), (A2, B2) = m.vertices()
    # documented order: the vertex whose weight is 1 at the low end (p = -3) first
    np.testing.assert_allclose(np.r_[A1[2], B1[2]], [3, -1.5, -1, 3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.r_[A2[2], B2[2]], [-3, -1.5, -1, 3], rtol=0, atol=1e-12)
    for A in (A1, A2):
        np.testing.assert_allclose(A[:2], [[0, 1, 0], [0, 0, 1]], rtol=0, atol=1e-12)
    for p in np.r_[-3.0, np.linspace(-2.9, 2.9, 13), 3.0]:
        np.testing.assert_allclose(m.vertex_weights([p]), [(3 - p) / 6, (3 + p) / 6],
                                   rtol=0, atol=1e-12)
    assert_sn_nn(m.U[0])
    np.testing.assert_array_equal(m.vertex_weights(0.5), m.vertex_weights(np.array([0.5])))
    err_max, err_mean = tp_error(m.lpv, m, n_points=200)
    assert err_max <= 1e-10 and err_mean <= err_max


def test_paper27_snnn_is_a_valid_exact_representation():
    m = model_of("paper27", "snnn")
    assert m.n_vertices == 2
    assert_sn_nn(m.U[0])
    assert tp_error(m.lpv, m, n_points=200)[0] <= 1e-10


def test_vertex_order_on_an_asymmetric_domain():
    m = tp_transform(paper27_lpv, [(-1.0, 5.0)], 13)
    np.testing.assert_allclose(m.weights([-1.0])[0], [1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(m.vertices()[0][0][2, 0], 1.0, atol=1e-12)   # -p at p = -1
    np.testing.assert_allclose(m.vertices()[1][0][2, 0], -5.0, atol=1e-12)


def test_rank_one_without_constant_gets_the_constant_added():
    """S(p) = p S1: HOSVD rank 1, SN needs a second function; vertices S1 and 2 S1."""
    S1 = np.array([[1.0, -2.0, 0.5]])
    m = tp_transform(lambda p: p[0] * S1, [(1.0, 2.0)], 5)
    assert m.singular_values[0][0] == 1.0 and m.U[0].shape == (5, 2)
    A, B = m.vertex_matrices()
    np.testing.assert_allclose(np.concatenate([A, B], axis=2), [S1, 2 * S1], atol=1e-13)
    np.testing.assert_allclose(m.vertex_weights([1.25]), [0.75, 0.25], atol=1e-14)


def test_constant_model_has_one_vertex():
    S0 = np.array([[0.0, 1.0, 0.0], [-2.0, -3.0, 1.0]])
    m = tp_transform(lambda p: S0, [(0.0, 1.0), (-1.0, 1.0)], 4)
    assert m.n_vertices == 1
    np.testing.assert_allclose(m.evaluate([0.3, 0.2]), S0, atol=1e-14)
    np.testing.assert_array_equal(m.vertex_weights([0.3, 0.2]), [1.0])


# ---------------------------------------------------------------------------
# exact ranks of the benchmark models
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["tora", "wing", "three"])
def test_known_ranks_and_round_off_on_the_grid(name):
    c = CASES[name]
    samples = sample_lpv(c["lpv"], c["domain"], c["grid"])
    h = hosvd_lpv(samples)
    assert h.ranks == c["ranks"]
    for k, (s, raw) in enumerate(zip(h.singular_values, h.raw_singular_values)):
        assert s[0] == 1.0 and s.size == samples.shape[k]
        assert s[c["ranks"][k] - 1] > 1e-6 and np.all(s[c["ranks"][k]:] < 1e-12)
        # HOSVD identity: every mode's squared singular values sum to ||X||_F^2
        np.testing.assert_allclose(np.sum(raw ** 2), np.sum(samples ** 2), rtol=1e-12)
        np.testing.assert_allclose(h.U[k].T @ h.U[k], np.eye(h.ranks[k]), atol=1e-12)
    m = model_of(name)
    assert m.n_vertices == math.prod(c["ranks"])
    scale = float(np.max(np.abs(samples)))
    grid_max, _ = tp_error(c["lpv"], m, points=grid_rows(m), include_grid=False)
    assert grid_max <= 1e-13 * max(1.0, scale)
    for U in m.U:
        assert_sn_nn(U)


def test_tora_between_grid_error_is_the_interpolation_error():
    """Linear interpolation of non-polynomial weights limits accuracy between grid
    points (TPtool reports about 2e-4 for TORA at 23 x 23); it is O(step^2)."""
    m23 = model_of("tora")
    e23 = tp_error(tora_lpv, m23, 400, include_grid=False)[0]
    assert 1e-5 < e23 < 1e-3
    m45 = tp_transform(tora_lpv, TORA_DOMAIN, 45)
    e45 = tp_error(tora_lpv, m45, 400, include_grid=False)[0]
    assert 2.5 < e23 / e45 < 6.0       # step halves: error / ~4
    emax, emean = tp_error(m23.lpv, m23, n_points=400)
    assert emax >= e23 * (1 - 1e-12) and 0 < emean <= emax


def test_keep_below_rank_error_bounded_by_discarded_singular_values():
    c = CASES["tora"]
    samples = sample_lpv(tora_lpv, TORA_DOMAIN, 23)
    h = hosvd_lpv(samples)
    m = tp_transform(tora_lpv, TORA_DOMAIN, 23, keep=(3, 1))
    assert m.U[0].shape[1] >= 3 and m.U[1].shape[1] >= 1   # +1 if SN needs the constant
    assert_sn_nn(m.U[0])
    assert_sn_nn(m.U[1])
    discarded = math.sqrt(np.sum(h.raw_singular_values[0][3:] ** 2)
                          + np.sum(h.raw_singular_values[1][1:] ** 2))
    E = samples.reshape(-1, 4, 5) - m.evaluate_many(grid_rows(m))
    frob = math.sqrt(np.sum(E ** 2))
    assert 0.0 < frob <= discarded * (1 + 1e-9)
    # the reported error is nonzero and consistent with that bound
    grid_max, _ = tp_error(c["lpv"], m, points=grid_rows(m), include_grid=False)
    assert 1e-6 * discarded < grid_max <= discarded
    assert tp_error(m.lpv, m, n_points=100)[0] >= grid_max * (1 - 1e-12)


# ---------------------------------------------------------------------------
# hulls: tightness, determinism, equivalence
# ---------------------------------------------------------------------------
# ---------------------------------------------------------------------------
# hulls judged by the design they allow: the largest decay rate design_pdc accepts
# (decay-rate LMIs, overlapping pairs, Clarabel, bisection to 1e-3), as measured for
# TPtool's hulls in shared/reference/tptool_tora_cno/
# ---------------------------------------------------------------------------
TPTOOL_TORA = Path(__file__).resolve().parents[1].parent / "shared" / "reference" / "tptool_tora_cno"
TPTOOL_TORA_BEST = 0.279    # seed 1, the best of TPtool's five CNO hulls (its README)

_RATES = {}


def decay_rate(key, model_or_vertices, tol=1e-3, **kw):
    """Cached :func:`tpsmc.design.decay.max_decay_rate` (deterministic; Clarabel, as the
    reference figures were measured)."""
    decay = pytest.importorskip("tpsmc.design.decay")
    if key not in _RATES:
        _RATES[key] = decay.max_decay_rate(model_or_vertices, tol=tol, start=0.5, **kw)
    return _RATES[key]


def load_tptool_tora(seed):
    """TPtool's TORA CNO hull of one seed: (A (10, 4, 4), B (10, 4, 1), [U1, U2])."""
    d = TPTOOL_TORA / f"seed{seed}"
    U = [np.loadtxt(d / f"U{k}.csv", delimiter=",") for k in (1, 2)]
    rows = np.loadtxt(d / "core.csv", delimiter=",", comments="#")
    I2 = U[1].shape[1]
    S = np.zeros((U[0].shape[1] * I2, 4, 5))
    for r in rows:
        S[(int(r[0]) - 1) * I2 + int(r[1]) - 1] = r[2:].reshape(4, 5)
    return S[:, :, :4], S[:, :, 4:], U


def test_cno_decay_rate_at_least_tptools_best_hull():
    """TPtool's five CNO hulls of TORA (Octave, seeds 0-4, 79-121 s each), their decay
    rate by the same bisection; ours must reach the best of them."""
    if not TPTOOL_TORA.is_dir():
        pytest.skip(f"TPtool's reference hulls are not here ({TPTOOL_TORA}: shared/ absent)")
    theirs = []
    for seed in range(5):
        A, B, U = load_tptool_tora(seed)
        assert U[0].shape == (23, 5) and U[1].shape == (23, 2)
        for u in U:                          # SN and NN to Octave's round-off
            assert u.min() > -1e-12 and np.abs(u.sum(axis=1) - 1).max() < 1e-12
        # the same LPV model: their vertices reproduce the samples through their weights
        X = sample_lpv(tora_lpv, TORA_DOMAIN, 23).reshape(-1, 4, 5)
        W = np.einsum("ia,jb->ijab", U[0], U[1]).reshape(23 * 23, -1)
        np.testing.assert_allclose(W @ np.concatenate([A, B], 2).reshape(10, -1),
                                   X.reshape(len(X), -1), atol=1e-9)
        theirs.append(decay_rate(("tptool", seed), (A, B), pairs=pdc_pairs(U)).rate)
    assert max(theirs) == pytest.approx(TPTOOL_TORA_BEST, abs=1e-3)     # their README
    ours = decay_rate(("tora", "cno"), model_of("tora"))
    assert ours.rate >= max(theirs) and ours.limit == "decay"


def pdc_pairs(U):
    from tpsmc.design.pdc import overlapping_pairs
    return overlapping_pairs(U)


def test_cno_design_figure_beats_the_sum_of_peaks_hull():
    """TORA: at least TPtool's best figure (0.279); TORA and the wing: above the
    sum-of-peaks CNO (the search's start), whose weakest vertex is farther out.
    The wing's entries (up to ~2e3 next to 1) defeat Clarabel in its own coordinates
    with every hull, so its figure is taken in balanced coordinates."""
    ours = decay_rate(("tora", "cno"), model_of("tora"))
    assert ours.rate >= TPTOOL_TORA_BEST
    for name, tol in (("tora", 1e-3), ("wing", 1e-2)):
        c = CASES[name]
        samples = sample_lpv(c["lpv"], c["domain"], c["grid"])
        h = hosvd_lpv(samples)
        Ws = [hull_transform(U, "cno")[0] if U.shape[1] == 2 else sum_of_peaks_hull(U)
              for U in h.U]
        old = TPModel(c["domain"], c["grid"], Ws, core_tensor(samples, Ws),
                      h.singular_values, "cno")
        new = model_of(name)
        kw = dict(balance=True) if name == "wing" else {}
        r_old = decay_rate((name, "sum-of-peaks"), old, tol=tol, **kw)
        r_new = decay_rate((name, "cno"), new, tol=tol, **kw)
        assert r_new.rate > r_old.rate
        np.testing.assert_allclose(new.weight_maxima()[1], [1.0, 1.0], atol=1e-12)
        np.testing.assert_allclose(new.weight_maxima()[0][[0, -1]], [1.0, 1.0], atol=1e-9)


def sum_of_peaks_hull(U):
    """The sum-of-peaks CNO alone (tp's search, without the end-pinned candidate)."""
    Y = hulls._affine_coords(U)
    Z = np.column_stack([np.ones(len(Y)), Y])
    W = hulls._cno_search(Z, Z.shape[1], hulls._cno_starts(Z, Z.shape[1]))[0]
    W = np.where(W < 0.0, 0.0, W)
    return np.ascontiguousarray(W[:, hulls._column_order(W)])


@pytest.mark.parametrize("hull", HULLS)
def test_deterministic_bit_for_bit(hull):
    a = tp_transform(tora_lpv, TORA_DOMAIN, 23, hull=hull)
    b = tp_transform(tora_lpv, TORA_DOMAIN, 23, hull=hull)
    for ua, ub in zip(a.U, b.U):
        np.testing.assert_array_equal(ua, ub)
    np.testing.assert_array_equal(a.core, b.core)
    assert json.dumps(a.to_dict()) == json.dumps(b.to_dict())


@pytest.mark.parametrize("name", ["tora", "wing"])
def test_every_hull_is_sn_nn_and_the_same_model(name):
    c = CASES[name]
    ref = model_of(name, "cno")
    G = grid_rows(ref)
    P = random_points(c["domain"], 200)
    S_grid = ref.evaluate_many(G)
    S_between = ref.evaluate_many(P)
    scale = float(np.max(np.abs(S_grid)))
    for hull in HULLS:
        m = model_of(name, hull)
        assert m.hull == hull
        for U in m.U:
            assert_sn_nn(U)
        np.testing.assert_allclose(m.evaluate_many(G), S_grid, rtol=0, atol=1e-12 * scale)
        if hull != "box":   # box weights are multilinear: other interpolation between rows
            np.testing.assert_allclose(m.evaluate_many(P), S_between, rtol=0,
                                       atol=1e-12 * scale)


def test_hull_properties():
    tora_U = hosvd_lpv(sample_lpv(tora_lpv, TORA_DOMAIN, 23)).U[0]
    for hull in HULLS:
        W, T = hull_transform(tora_U, hull)
        np.testing.assert_allclose(W @ T, tora_U, atol=1e-12)      # back transform
        assert_sn_nn(W)
        peaks = np.argmax(W, axis=0)
        assert np.all(np.diff(peaks) >= 0)                          # documented order
    ino, _ = hull_transform(tora_U, "ino")
    np.testing.assert_allclose(ino.min(axis=0), 0.0, atol=1e-14)
    irno, _ = hull_transform(tora_U, "irno")
    np.testing.assert_allclose(irno.max(axis=0), irno.max(), rtol=1e-7)
    close, _ = hull_transform(tora_U, "close")
    cno, _ = hull_transform(tora_U, "cno")
    assert close.max(axis=0).min() > 0.541          # TPtool CNO's weakest vertex
    assert cno.max(axis=0).sum() >= close.max(axis=0).sum() - 1e-9
    box, _ = hull_transform(tora_U, "box")
    assert box.shape[1] == 2 ** 4


def test_hulls_ignore_the_signs_of_the_singular_vectors():
    """HOSVD fixes signs by a rule; flipping columns of U must not change any hull."""
    U = hosvd_lpv(sample_lpv(tora_lpv, TORA_DOMAIN, 23)).U[0]
    for hull in HULLS:
        np.testing.assert_array_equal(hull_transform(U, hull)[0],
                                      hull_transform(U * [-1, 1, -1, 1, 1], hull)[0])


def test_keep_above_rank_is_still_an_exact_representation():
    m = tp_transform(tora_lpv, TORA_DOMAIN, 23, keep=(7, 3))
    assert m.U[0].shape[1] == 7 and m.U[1].shape[1] == 3
    for U in m.U:
        assert_sn_nn(U)
        assert np.linalg.svd(U, compute_uv=False)[-1] > 1e-6     # independent columns
    assert tp_error(tora_lpv, m, points=grid_rows(m), include_grid=False)[0] < 1e-13
    with pytest.raises(DomainError, match=r"hull = 'box' on 23 weighting functions would "
                                          r"need 2\*\*22 vertices; allowed up to 2\*\*10"):
        tp_transform(tora_lpv, TORA_DOMAIN, 23, keep=(23, 2), hull="box")


def test_cno_on_a_dense_grid():
    """Over 128 grid points the search runs coarse first, then refines on all rows."""
    def tora_x3(p):
        p = np.asarray(p, dtype=float)
        P = np.column_stack([p.reshape(-1, 1)[:, 0], np.full(p.reshape(-1, 1).shape[0], 0.3)])
        S = tora_lpv(P)
        return S[0] if p.ndim == 1 else S

    m = tp_transform(tora_x3, TORA_DOMAIN[:1], 400)
    assert m.U[0].shape == (400, 5)
    assert_sn_nn(m.U[0])
    h = hosvd_lpv(sample_lpv(tora_x3, TORA_DOMAIN[:1], 400))
    assert sum_of_peaks_hull(h.U[0]).max(axis=0).mean() >= 0.75    # the coarse-first search
    W = m.U[0]                                   # the default: both domain ends are vertices
    assert W[0, 0] == pytest.approx(1.0, abs=1e-9) and W[-1, -1] == pytest.approx(1.0, abs=1e-9)
    assert tp_error(tora_x3, m, points=grid_rows(m), include_grid=False)[0] < 1e-13


@pytest.mark.parametrize("name", ["tora", "wing"])
def test_hull_lps_match_the_full_lp(name):
    """tpsmc.design.lp's LPs (one persistent HiGHS model, NN rows generated lazily, peak rows
    and bounds changed between solves) reach the optimum of the same LP stated in full
    and solved from scratch by scipy.optimize.linprog, for every objective and for
    targets in the order a search visits them."""
    from scipy.optimize import linprog

    c = CASES[name]
    U = hosvd_lpv(sample_lpv(c["lpv"], c["domain"], c["grid"])).U[0]
    Z = np.column_stack([np.ones(U.shape[0]), hulls._affine_coords(U)])
    g, q = Z.shape
    nth = q * q
    # full LP in x = [theta_1 .. theta_q, tau]: NN on every row, SN
    A_nn = np.hstack([np.kron(np.eye(q), -Z), np.zeros((g * q, 1))])
    A_eq = np.hstack([np.kron(np.ones((1, q)), np.eye(q)), np.zeros((q, 1))])
    b_eq = np.eye(q)[0]

    def full(cost, rows=(), rhs=(), tau=(None, None)):
        A = np.vstack([A_nn] + list(rows))
        b = np.concatenate([np.zeros(g * q)] + list(rhs))
        res = linprog(cost, A_ub=A, b_ub=b, A_eq=A_eq, b_eq=b_eq,
                      bounds=[(None, None)] * nth + [tau], method="highs")
        assert res.status == 0
        return res.fun

    def peak_rows(targets, tau_coef):
        P = np.zeros((q, nth + 1))
        for j, t in enumerate(targets):
            P[j, j * q:(j + 1) * q] = Z[t]
        P[:, -1] = tau_coef
        return P

    lp_ = lp.HullLP(Z, q)
    start = hulls._cno_starts(Z, q)[0][0]
    ends = (0,) + tuple(start[1:-1]) + (g - 1,)
    for targets in (start, ends):
        P = peak_rows(targets, 0.0)
        W = lp_.sum_of_peaks(targets)
        peaks = W[list(targets), np.arange(q)]
        assert peaks.sum() == pytest.approx(-full(-P.sum(axis=0)), abs=1e-9)
        W = lp_.max_min_peaks(targets)                     # max t: W[t_j, j] >= t
        t_ref = -full(np.r_[np.zeros(nth), -1.0], [-peak_rows(targets, -1.0)], [np.zeros(q)])
        assert W[list(targets), np.arange(q)].min() == pytest.approx(t_ref, abs=1e-9)
        coef = np.linspace(0.0, 1.0, q)                     # min rho: W[t_j, j] + c_j rho >= 1
        W = lp_.balanced_peaks(tuple(targets), coef)
        rho_ref = full(np.r_[np.zeros(nth), 1.0], [-peak_rows(targets, coef)], [-np.ones(q)],
                       tau=(0.0, None))
        rho = np.max((1.0 - W[list(targets), np.arange(q)])[1:] / coef[1:])
        assert rho == pytest.approx(rho_ref, abs=1e-8)
        np.testing.assert_allclose(W[targets[0], 0], 1.0, atol=1e-9)   # coef 0: pinned
        W = lp_.equal_peaks(targets)                        # max mu: W <= mu, W[t_j, j] == mu
        up = np.hstack([np.kron(np.eye(q), Z), -np.ones((g * q, 1))])
        mu_ref = -full(np.r_[np.zeros(nth), -1.0], [up, peak_rows(targets, -1.0),
                                                    -peak_rows(targets, -1.0)],
                       [np.zeros(g * q), np.zeros(q), np.zeros(q)])
        np.testing.assert_allclose(W.max(axis=0), mu_ref, atol=1e-8)
        assert W.min() > -1e-12 and np.abs(W.sum(axis=1) - 1.0).max() < 1e-12


def test_two_functions_closed_form_extremes():
    U = np.linalg.qr(np.column_stack([np.ones(9), np.sin(np.linspace(0, 3, 9))]))[0]
    W, _ = hull_transform(U, "cno")
    y = np.sin(np.linspace(0, 3, 9))
    np.testing.assert_allclose(W[:, 1], (y - y.min()) / (y.max() - y.min()), atol=1e-13)
    np.testing.assert_allclose(W.max(axis=0), [1.0, 1.0], atol=1e-15)


# ---------------------------------------------------------------------------
# pipeline functions on their own
# ---------------------------------------------------------------------------
def test_make_grid_and_sample_layout():
    pts = make_grid([(0.0, 1.0), (-2.0, 2.0)], (3, 5))
    np.testing.assert_array_equal(pts[0], [0.0, 0.5, 1.0])
    np.testing.assert_array_equal(pts[1], [-2.0, -1.0, 0.0, 1.0, 2.0])
    X = sample_lpv(lambda p: np.array([[p[0], p[1]]]), [(0.0, 1.0), (-2.0, 2.0)], (3, 5))
    assert X.shape == (3, 5, 1, 2)
    assert X[2, 1, 0, 0] == 1.0 and X[2, 1, 0, 1] == -1.0


def test_vectorized_and_per_point_sampling_agree():
    calls = []

    def counted(p):
        calls.append(np.shape(p))
        return tora_lpv(p)

    def per_point_only(p):
        p = np.asarray(p)
        if p.ndim != 1:
            raise TypeError("one point at a time")
        return tora_lpv(p)

    def lying_vectorized(p):   # right shape for (K, 2) input, wrong values
        p = np.asarray(p)
        if p.ndim == 1:
            return tora_lpv(p)
        return np.broadcast_to(tora_lpv(p[0]), (p.shape[0], 4, 5))

    X = sample_lpv(counted, TORA_DOMAIN, (6, 4))
    assert len(calls) == 4 and calls[1] == (24, 2)   # first point, all, last and middle
    np.testing.assert_allclose(sample_lpv(per_point_only, TORA_DOMAIN, (6, 4)), X,
                               rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(sample_lpv(lying_vectorized, TORA_DOMAIN, (6, 4)), X,
                               rtol=1e-14, atol=1e-15)


def test_dep_mask_gives_the_same_hosvd():
    X = sample_lpv(tora_lpv, TORA_DOMAIN, 23, dep=TORA_DEP)
    a = hosvd_lpv(X, dep=TORA_DEP)
    b = hosvd_lpv(X)
    full = [np.linalg.svd(np.moveaxis(X, k, 0).reshape(23, -1), compute_uv=False)
            for k in range(2)]
    assert a.ranks == b.ranks == (5, 2)
    for k, r in enumerate(a.ranks):
        for h in (a, b):
            np.testing.assert_allclose(h.raw_singular_values[k][:r], full[k][:r], rtol=1e-12)
            assert np.all(h.raw_singular_values[k][r:] < 1e-13 * full[k][0])
        np.testing.assert_allclose(np.abs(a.U[k].T @ b.U[k]), np.eye(r), atol=1e-9)
    m = tp_transform(tora_lpv, TORA_DOMAIN, 23, dep=TORA_DEP)
    P = random_points(TORA_DOMAIN, 50)
    np.testing.assert_allclose(m.evaluate_many(P), model_of("tora").evaluate_many(P),
                               atol=1e-12)


def test_core_tensor_reconstructs_the_samples():
    X = sample_lpv(wing_lpv, WING_DOMAIN, 31)
    Ws = [hull_transform(U, "cno")[0] for U in hosvd_lpv(X).U]
    C = core_tensor(X, Ws)
    assert C.shape == (3, 2, 4, 5)
    R = np.einsum("ia,jb,abxy->ijxy", Ws[0], Ws[1], C)
    np.testing.assert_allclose(R, X, rtol=0, atol=1e-12 * np.abs(X).max())


def test_module_doctests():
    assert doctest.testmod(tp).failed == 0


# ---------------------------------------------------------------------------
# weights at a point
# ---------------------------------------------------------------------------
def test_weights_interpolate_linearly_in_vertex_order():
    m = model_of("tora")
    g0, g1 = m.grid_points
    for i, j in ((0, 0), (5, 7), (22, 22)):
        w = m.weights([g0[i], g1[j]])
        np.testing.assert_allclose(w[0], m.U[0][i], rtol=0, atol=1e-15)
        np.testing.assert_allclose(w[1], m.U[1][j], rtol=0, atol=1e-15)
    p = [0.5 * (g0[3] + g0[4]), g1[10]]
    np.testing.assert_allclose(m.weights(p)[0], 0.5 * (m.U[0][3] + m.U[0][4]), atol=1e-15)
    P = random_points(TORA_DOMAIN, 30)
    V = m.vertex_weights_many(P)
    for q in range(30):
        w1, w2 = m.weights(P[q])
        v = m.vertex_weights(P[q])
        np.testing.assert_allclose(v, np.kron(w1, w2), rtol=0, atol=1e-16)   # C order
        np.testing.assert_allclose(V[q], v, rtol=0, atol=1e-16)
        assert np.all(v >= 0) and abs(v.sum() - 1) < 1e-14
        A, B = m.vertex_matrices()
        S = np.concatenate([np.einsum("r,rij->ij", v, A), np.einsum("r,rij->ij", v, B)], 1)
        np.testing.assert_allclose(m.evaluate(P[q]), S, atol=1e-14)


def test_outside_the_domain():
    m = model_of("paper27")
    with pytest.raises(DomainError, match=r"p\[0\] = 3\.5 is outside the domain of "
                                          r"parameter 0, \[-3\.0, 3\.0\]"):
        m.vertex_weights([3.5])
    with pytest.raises(DomainError, match=r"p\[0\] = -4\.0 is outside"):
        m.evaluate(np.array([-4.0]))
    np.testing.assert_array_equal(m.vertex_weights([3.5], outside="clamp"), [0.0, 1.0])
    np.testing.assert_array_equal(m.vertex_weights([-9.0], outside="clamp"), [1.0, 0.0])
    edge = np.nextafter(np.nextafter(3.0, 4.0), 4.0)           # 2 ulps beyond the end
    np.testing.assert_array_equal(m.vertex_weights([edge]), [0.0, 1.0])
    with pytest.raises(DomainError, match=r"p\[0\] = nan is not finite"):
        m.vertex_weights([float("nan")], outside="clamp")
    with pytest.raises(DimensionError, match=r"p must have N = 1 entries, got 2"):
        m.vertex_weights([0.0, 1.0])
    with pytest.raises(DomainError, match=r"outside = 'wrap' is unknown; allowed: 'error', "
                                          r"'clamp'"):
        m.weights([0.0], outside="wrap")
    m2 = model_of("tora")
    with pytest.raises(DomainError, match=r"p\[1\] = 0\.7 is outside the domain of parameter 1"):
        m2.vertex_weights(np.array([0.1, 0.7]))
    with pytest.raises(DomainError, match=r"P\[1, 1\] = 0\.7 is outside the domain"):
        m2.vertex_weights_many([[0.0, 0.0], [0.1, 0.7]])


# ---------------------------------------------------------------------------
# serialization
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["paper27", "tora"])
def test_to_dict_round_trip_is_exact(name):
    m = model_of(name)
    d = json.loads(json.dumps(m.to_dict()))
    r = TPModel.from_dict(d)
    assert (r.domain, r.grid, r.hull, r.n_vertices) == (m.domain, m.grid, m.hull, m.n_vertices)
    for a, b in zip(m.U + m.singular_values + m.grid_points + (m.core,),
                    r.U + r.singular_values + r.grid_points + (r.core,)):
        np.testing.assert_array_equal(a, b)
    P = random_points(m.domain, 20)
    for p in P:
        np.testing.assert_array_equal(m.vertex_weights(p), r.vertex_weights(p))
    assert r.lpv is None
    assert tp_error(CASES[name]["lpv"], r, 50) == tp_error(m.lpv, m, 50)


def test_runtime_module_runs_with_numpy_alone():
    """tpsmc.runtime.tp_model (bundled in the controller FMU, unlike tpsmc.design.tp) needs
    no scipy and does not import the transformation: a model read from its dict gives the
    same weights in a process where scipy cannot be imported."""
    import subprocess
    import sys

    m = model_of("tora")
    p = [0.1, -0.2]
    code = (
        "import sys, json\n"
        "sys.modules['scipy'] = None\n"            # any scipy import fails
        "from tpsmc.runtime.tp_model import TPModel\n"
        "m = TPModel.from_dict(json.loads(sys.stdin.read()))\n"
        f"print(json.dumps(m.vertex_weights({p!r}).tolist()))\n"
        "assert 'tpsmc.design.tp' not in sys.modules and 'tpsmc.design.lp' not in sys.modules\n")
    out = subprocess.run([sys.executable, "-c", code], input=json.dumps(m.to_dict()),
                         capture_output=True, text=True, check=True).stdout
    assert json.loads(out) == m.vertex_weights(p).tolist()
    assert TPModel is __import__("tpsmc.runtime.tp_model", fromlist=["TPModel"]).TPModel


def test_from_dict_rejects_bad_input():
    d = model_of("paper27").to_dict()
    with pytest.raises(DomainError, match=r"not a TPModel dict"):
        TPModel.from_dict({**d, "format": "other"})
    with pytest.raises(DimensionError, match=r"core has 23 values, core_shape \(2, 3, 4\) "
                                             r"needs 24"):
        TPModel.from_dict({**d, "core": d["core"][:-1]})
    with pytest.raises(TypeError, match=r"expects a dict"):
        TPModel.from_dict([1, 2])


# ---------------------------------------------------------------------------
# errors name the argument, its value and what is allowed
# ---------------------------------------------------------------------------
def test_argument_errors():
    lpv, dom = paper27_lpv, [(-3.0, 3.0)]
    with pytest.raises(DomainError, match=r"domain\[0\] = \(3\.0, -3\.0\) is empty or "
                                          r"inverted; low < high"):
        tp_transform(lpv, [(3.0, -3.0)], 5)
    with pytest.raises(DomainError, match=r"domain\[0\] = \(1\.0, 1\.0\) is empty"):
        tp_transform(lpv, [(1.0, 1.0)], 5)
    with pytest.raises(DomainError, match=r"domain\[0\] = \(-inf, 1\.0\) is not finite"):
        tp_transform(lpv, [(-np.inf, 1.0)], 5)
    with pytest.raises(DimensionError, match=r"for one parameter write \[\(-3\.0, 3\.0\)\]"):
        tp_transform(lpv, (-3.0, 3.0), 5)
    with pytest.raises(DomainError, match=r"grid\[0\] = 1 is too small; grid must be >= 2"):
        tp_transform(lpv, dom, 1)
    with pytest.raises(DimensionError, match=r"grid must be an int or a sequence of N = 1 "
                                             r"ints, got 2"):
        tp_transform(lpv, dom, (5, 5))
    with pytest.raises(DomainError, match=r"hull = 'tight' is unknown; allowed: snnn, cno, "
                                          r"ino, irno, close, box"):
        tp_transform(lpv, dom, 5, hull="tight")
    with pytest.raises(DomainError, match=r"keep\[0\] = 0 is too small; keep must be >= 1"):
        tp_transform(lpv, dom, 5, keep=0)
    with pytest.raises(DomainError, match=r"keep\[0\] = 6 is out of range; allowed 1\.\.5"):
        tp_transform(lpv, dom, 5, keep=6)
    with pytest.raises(DomainError, match=r"keep\[1\] = 4 is out of range; allowed 1\.\.3"):
        hosvd_lpv(sample_lpv(three_param_lpv, CASES["three"]["domain"], (4, 3, 3)),
                  keep=(1, 4, 1))
    with pytest.raises(DomainError, match=r"sv_tol = 1\.5 is out of range; allowed \[0, 1\)"):
        tp_transform(lpv, dom, 5, sv_tol=1.5)
    with pytest.raises(DimensionError, match=r"samples must have shape \(grid_1, \.\.\., "
                                             r"grid_N, n, n\+m\)"):
        hosvd_lpv(np.zeros((3, 4)))
    with pytest.raises(DimensionError, match=r"U_list\[0\] must have shape \(grid_0 = 25, "
                                             r"I_0\), got \(24, 2\)"):
        core_tensor(sample_lpv(lpv, dom, 25), [np.ones((24, 2))])
    with pytest.raises(DimensionError, match=r"U must be a 2D array"):
        hull_transform(np.ones(5), "cno")


def test_lpv_output_errors():
    dom = [(-1.0, 1.0)]
    with pytest.raises(DimensionError, match=r"lpv\(p\) must return a 2D array \[A\(p\) "
                                             r"B\(p\)\] of shape \(n, n\+m\).*shape \(3,\)"):
        sample_lpv(lambda p: np.zeros(3), dom, 3)
    with pytest.raises(DimensionError, match=r"returned shape \(3, 2\)"):
        sample_lpv(lambda p: np.zeros((3, 2)), dom, 3)

    def changing(p):
        p = np.asarray(p)
        if p.ndim != 1:
            raise TypeError
        return np.zeros((2, 3)) if p[0] < 0.5 else np.zeros((2, 4))

    with pytest.raises(DimensionError, match=r"returned shape \(2, 4\) at p = \[1\.0\], "
                                             r"expected \(2, 3\)"):
        sample_lpv(changing, dom, 3)

    def singular(p):
        return np.array([[0.0, 1.0 / p[0]]])

    with pytest.raises(ModelError, match=r"non-finite value inf for entry \(0, 1\) at "
                                         r"p = \[0\.0\]"):
        with np.errstate(divide="ignore"):
            sample_lpv(singular, dom, 3)
    with pytest.raises(ModelError, match=r"complex"):
        sample_lpv(lambda p: np.array([[1j, 0.0]]), dom, 3)


def test_dep_errors():
    with pytest.raises(DimensionError, match=r"dep must have shape \(n, n\+m, N\) = "
                                             r"\(4, 5, 2\), got \(4, 5\)"):
        sample_lpv(tora_lpv, TORA_DOMAIN, 5, dep=TORA_DEP[:, :, 0])
    bad = TORA_DEP.copy()
    bad[1, 3, 1] = False        # entry (1, 3) = eps x4 sin x3 / d does depend on x4
    with pytest.raises(ModelError, match=r"dep\[1, 3, 1\] is False but entry \(1, 3\) of S "
                                         r"varies with parameter 1"):
        sample_lpv(tora_lpv, TORA_DOMAIN, 5, dep=bad)
