"""Plant files with several inputs: ``inputs = [...]``, B as n x m, a disturbance per input
channel, and the errors of a wrong shape or more inputs than states."""

import math
from pathlib import Path

import numpy as np
import pytest

from plant_models import get_plant
from plant_models.disturbance import ChannelDisturbances, Disturbance
from plant_models.plant_file import PlantFileError, parse_plant_text

HERE = Path(__file__).resolve().parent
THREE = HERE / "plants" / "three_inputs.toml"

BASE = """
[plant]
name = "two"
states = ["x1", "x2"]
{plant}

[equations]
x1 = "x2 + u1 + w1"
x2 = "-x1 + (1 + 0.1*x1**2)*(u2 + w2)"

[[scheduling]]
name = "p"
expr = "x1"
domain = [-1.0, 1.0]

[lpv]
A = [["0", "1"], ["-1", "0"]]
B = {B}
"""
PLANT = 'inputs = ["u1", "u2"]'
B_OK = '[["1", "0"], ["0", "1 + 0.1*p**2"]]'


def parse(plant=PLANT, B=B_OK, text=None):
    return parse_plant_text(text or BASE.format(plant=plant, B=B), "two.toml")


def test_three_inputs_plant_is_the_lpv_form_with_its_inputs_and_disturbances():
    plant = get_plant(str(THREE))
    assert (plant.n_states, plant.n_inputs) == (3, 3)
    assert plant.input_names == ("u1", "u2", "u3")
    pf = plant.source
    assert pf.disturbance_names == ("w1", "w2", "w3")
    assert plant.lpv([0.3]).shape == (3, 6) and plant.lpv([[0.3], [0.1]]).shape == (2, 3, 6)
    assert np.asarray(plant.lpv_dep).shape == (3, 6, 1)
    # the right-hand side of the nominal plant is A(p) x + B(p) (u + w), p = x1: the LPV
    # form written out by hand
    prm = plant.nominal_params()
    x, u, w = np.array([0.4, -0.2, 0.7]), [0.3, -1.1, 0.5], [0.01, 0.02, -0.03]
    p = x[0]
    A = np.array([[-1.0, 1.0, 0.0], [math.sin(p) / p, 0.0, 1.0], [-1.0, -1.0, -0.5]])
    B = np.array([[2.0 + math.cos(p), 0.0, 0.0], [0.5, 1.0, 0.0], [0.0, 0.2 * p, 1.0]])
    np.testing.assert_allclose(plant.rhs(0.0, x, u, w, prm), A @ x + B @ (np.add(u, w)),
                               rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(plant.lpv([p]), np.hstack([A, B]), rtol=1e-15, atol=1e-16)


def test_the_disturbance_of_each_channel_is_its_own_generator():
    plant = get_plant(str(THREE))
    prm = plant.default_params()
    assert prm.w_seed == (1, 2, 3) and prm.w_hold == (0.01, 0.01, 0.02)
    dist = prm.disturbance()
    assert isinstance(dist, ChannelDisturbances) and len(dist) == 3
    for t in (0.0, 0.0137, 0.5, 0.99):
        want = tuple(Disturbance(o, a, h, s)(t) for o, a, h, s in
                     zip(prm.w_offset, prm.w_amplitude, prm.w_hold, prm.w_seed))
        assert dist(t) == want
    # different seeds, different sequences
    samples = np.array([dist(0.01 * k + 0.005) for k in range(50)])
    assert len({tuple(col) for col in samples.T}) == 3
    # the nominal plant has no disturbance
    assert plant.nominal_params().disturbance()(0.3) == (0.0, 0.0, 0.0)


def one_input(B='["1", "0"]'):
    return BASE.replace("u1 + w1", "u + w").replace("(u2 + w2)", "0").format(
        plant='input = "u"', B=B)


def test_one_input_named_in_a_list_is_the_single_input_plant():
    one = one_input()
    listed = one.replace('input = "u"', 'inputs = ["u"]\ndisturbances = ["w"]')
    a, b = parse_plant_text(one, "a.toml"), parse_plant_text(listed, "b.toml")
    assert a.digest == b.digest and a.n_inputs == b.n_inputs == 1
    assert a.python_module() == b.python_module() and a.c_rhs() == b.c_rhs()


def test_generated_code_reads_the_channels_of_u_and_w():
    pf = parse()
    src = pf.python_module()
    assert "INPUTS = ('u1', 'u2')" in src
    c = pf.c_rhs()
    assert "const double *u, const double *w" in c
    assert "const double u_u2 = u[1];" in c and "const double w_w1 = w[0];" in c
    plant = pf.plant_model()
    prm = plant.default_params()
    np.testing.assert_array_equal(plant.rhs(0.0, np.array([0.5, 1.0]), [0.2, 0.3], (0.0, 0.0), prm),
                                  [1.0 + 0.2, -0.5 + (1 + 0.1 * 0.25) * 0.3])


def test_the_channel_settings_default_and_are_checked():
    pf = parse()
    assert pf.disturbance_defaults["w_seed"] == [0, 1]
    assert pf.disturbance_defaults["w_hold"] == [1e-3, 1e-3]
    with pytest.raises(PlantFileError, match=r"\[plant\] w_seed must be a list of m = 2 integers "
                                             r"\(one seed per input channel\), got 3"):
        parse(PLANT + "\nw_seed = 3")
    with pytest.raises(PlantFileError, match=r"\[plant\] w_hold\[2\] = -1.0 is not allowed: it "
                                             r"must be > 0"):
        parse(PLANT + "\nw_hold = [0.01, -1.0]")
    with pytest.raises(PlantFileError, match=r"w_amplitude must be a list of m = 2 numbers"):
        parse(PLANT + "\nw_amplitude = [0.1]")
    plant = parse(PLANT + "\nw_amplitude = [0.1, 0.2]").plant_model()
    with pytest.raises(ValueError, match=r"w_amplitude\[2\] must be >= 0, got -0.2"):
        plant.default_params(w_amplitude=(0.1, -0.2))
    with pytest.raises(ValueError, match=r"w_seed must have one entry per input channel, m = 2"):
        plant.default_params(w_seed=(1, 2, 3))


@pytest.mark.parametrize("plant, B, message", [
    (PLANT, '["1", "1 + 0.1*p**2"]',
     r"\[lpv\] B must be n x m = 2 x 2 expressions \(a list of n rows of m entries, one column "
     r"per input u1, u2\)"),
    (PLANT, '[["1", "0"], ["0"]]', r"\[lpv\] B must be n x m = 2 x 2 expressions"),
    ('inputs = ["u1", "u2", "u3"]', B_OK,
     r"\[plant\] inputs: m = 3 inputs for n = 2 states is not allowed: the m x m matrix C B\(p\) "
     r"of the sliding surface \(C m x n, B\(p\) n x m\) has rank <= n < m"),
    (PLANT + '\ninput = "u"', B_OK, r"\[plant\] input and inputs are both given"),
    (PLANT + '\ndisturbance = "w"', B_OK,
     r"\[plant\] disturbance: a plant with m = 2 inputs has one disturbance per input channel: "
     r"name them with disturbances = \[...\] \(m names; default w1, w2\)"),
    (PLANT + '\ndisturbances = ["w1"]', B_OK,
     r"\[plant\] disturbances must be a list of m = 2 names"),
    ('inputs = []', B_OK, r"\[plant\] inputs must be a non-empty list of names"),
    ('inputs = ["u1", "x1"]', B_OK, r"the name 'x1' is used twice \(as state and as input\)"),
])
def test_a_wrong_shape_or_count_of_inputs_is_a_clear_error(plant, B, message):
    with pytest.raises(PlantFileError, match=message):
        parse(plant, B)


def test_a_matrix_b_for_one_input_is_a_clear_error():
    with pytest.raises(PlantFileError, match=r"\[lpv\] B must be n = 2 expressions \(single "
                                             r"input: one per state"):
        parse_plant_text(one_input(B_OK), "one.toml")


def test_an_lpv_form_with_the_wrong_input_matrix_is_refused():
    with pytest.raises(PlantFileError, match=r"\[lpv\] does not equal \[equations\].*equation x2 "
                                             r"at x = .*\(u1, u2\) = \["):
        parse(B='[["1", "0"], ["0", "1"]]')


def test_a_region_with_several_inputs_is_a_clear_error():
    """Derived forms ([region]) are for one input: with m = 2 the file is refused, with the
    way out, whether or not it also writes [lpv]."""
    region = '\n[region]\nx1 = [-1.0, 1.0]\nx2 = [-1.0, 1.0]\n'
    derived = BASE.format(plant=PLANT, B=B_OK).split("\n[[scheduling]]")[0] + region
    for text in (derived, BASE.format(plant=PLANT, B=B_OK) + region):
        with pytest.raises(PlantFileError, match=r"two.toml: \[region\]: the LPV form is derived "
                                                 r"for plants of one input; plant two has m = 2 "
                                                 r"inputs \(u1, u2\): write its form by hand"):
            parse(text=text)
