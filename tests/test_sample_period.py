"""The controller's own sample period and computation delay (docs/method.md, section 6).

References: an exactly integrated LTI plant (the integral-surface identity of (11) with
the applied control), a closed loop written here that samples the controller by hand
every ``N`` plant steps with the ``sample_period = 0`` law, the identity ``T_s = h`` ==
``sample_period = 0``, and the library simulation for the FMUs of every build kind
(PythonFMU, native FMI 2.0, native FMI 3.0), bit for bit.
"""

import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from fmu_cases import ERROR, FATAL
from tpsmc.cosim.master import simulate_fmus
from tpsmc.runtime.control import AdaptiveSMC, ControllerState, SMCParams
from tpsmc.runtime.errors import ControllerError
from tpsmc.runtime.integrate import step_plant
from tpsmc.scenario import load_scenario
from tpsmc.simulate import simulate

T = 0.2  # horizon of the loops (s)

# an LTI plant x' = AL x + BL u (two identical vertices)
AL = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-2.0, -3.0, -1.5]])
BL = np.array([[0.0], [0.0], [1.0]])
KL = np.array([[1.0, 0.5, 0.2]])


def _lti(**smc):
    prm = SMCParams(C=(1.0, 2.0, 1.0), k0=0.8, kbar=0.5, psi=0.01, surface="integral",
                    adaptation="linear", internal_step=1e-4, **smc)
    return AdaptiveSMC(np.stack([AL, AL]), np.stack([BL, BL]), np.stack([KL, KL]),
                       lambda p: np.array([0.5, 0.5]), lambda x: (0.0,), prm)


def _exact_step(x, u, h):
    """x(h) of x' = AL x + BL u with u held (matrix exponential)."""
    M = np.zeros((4, 4))
    M[:3, :3] = AL
    M[:3, 3] = BL[:, 0] * u
    return (scipy.linalg.expm(M * h) @ np.append(x, 1.0))[:3]


def _scenario_controller(scenario_design, **smc):
    sc = load_scenario("fig34")
    return sc, sc.controller(scenario_design("fig34")).with_params(sc.smc.replace(**smc))


def _library(scenario_design, h, stop_time=T, **smc):
    sc, ctrl = _scenario_controller(scenario_design, **smc)
    return simulate(sc.plant, sc.plant_params, ctrl, stop_time=stop_time, h=h)


# -- the library --------------------------------------------------------------


@pytest.mark.parametrize("delay", [0, 1])
def test_integral_surface_identity_holds_with_the_applied_control(delay):
    """Exact LTI plant, h = Ts / 4, a memory with sigma(x_start) != 0: at every sample
    sigma = C (x_start - x(t0)) + C B Ts sum_j u_as,j over the controls applied so far
    (by (11): the integral follows the plant exactly with the applied control) -- also
    with the computation delay, where the applied control is the one computed a sample
    earlier (0 before)."""
    ts, h = 0.02, 0.005
    ctrl = _lti(sample_period=ts, computation_delay=delay)
    x_t0 = np.array([0.05, 0.0, 0.0])
    state = ControllerState(0.0, 0.8, np.zeros(3), x_t0.copy())
    x = x_start = np.array([0.3, -0.2, 0.1])
    C = np.array([1.0, 2.0, 1.0])
    applied_uas, sigmas = [], []
    for k in range(200):
        ev = ctrl.evaluate(state, x)
        if ev.sampled:
            sigmas.append((ev.output.sigma, float(C @ (x_start - x_t0))
                           + float(C @ BL[:, 0]) * ts * sum(applied_uas)))
            applied_uas.append(ev.output.u_as)
        else:
            assert ev.output == state.held
        out, state = ctrl.step(state, x, None, h, evaluated=ev)
        x = _exact_step(x, out.u, h)
    assert len(sigmas) == 50
    assert (applied_uas[0] == 0.0) == (delay == 1)
    got, want = np.array(sigmas).T
    assert np.abs(want - want[0]).max() > 1e-3  # the identity is not 0 = 0
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-10)


def test_a_sample_period_equal_to_the_step_is_sampling_every_point(scenario_design):
    a = _library(scenario_design, 1e-3)
    b = _library(scenario_design, 1e-3, sample_period=1e-3)
    assert a.success and b.success
    assert all(np.array_equal(a.table[c], b.table[c]) for c in a.table.dtype.names)


def test_the_loop_at_1khz_with_a_100hz_controller_is_the_hand_sampled_loop(scenario_design):
    """sample_period = 0.01 at h = 1e-3 == a loop written here: the plant stepped every
    1e-3 s, the controller (sample_period = 0) stepped over 0.01 s every 10th step, u
    held in between; and the loop at h = 0.01 takes the same values at its points."""
    sc, ctrl0 = _scenario_controller(scenario_design)
    prm = sc.plant_params
    dist = prm.disturbance()
    state = ctrl0.initial_state(0.0)
    x = np.array(prm.x0, dtype=float)
    rows = []
    n = round(T / 1e-3)
    for k in range(n + 1):
        t = k * 1e-3
        if k % 10 == 0:
            out = ctrl0.output(state, x)
            if k < n:
                state = ctrl0.step(state, x, None, 0.01)[1]
        rows.append([*x, out.u, out.sigma, out.k])
        if k < n:
            x = step_plant(sc.plant.rhs, prm, dist, t, x, out.u, 1e-3, prm.internal_step)
    want = np.array(rows)
    got = _library(scenario_design, 1e-3, sample_period=0.01)
    cols = ["x1", "x2", "x3", "u", "sigma", "k"]
    table = np.column_stack([got.table[c] for c in cols])
    np.testing.assert_array_equal(table, want)
    # u is held: it changes at the sample instants only
    changes = np.flatnonzero(np.diff(got.table["u"]) != 0.0) + 1
    assert set(changes) <= set(range(0, n + 1, 10)) and len(changes) > 5
    coarse = _library(scenario_design, 0.01, sample_period=0.01)
    np.testing.assert_array_equal(np.column_stack([coarse.table[c] for c in cols]),
                                  want[::10])


def test_the_computation_delay_applies_each_control_one_sample_later(scenario_design):
    ts = 0.005
    got = _library(scenario_design, 1e-3, sample_period=ts, computation_delay=1)
    assert got.success
    sc, ctrl = _scenario_controller(scenario_design, sample_period=ts, computation_delay=1)
    u, sigma = got.table["u"], got.table["sigma"]
    assert np.all(u[:5] == 0.0)  # nothing computed has arrived yet
    # replay: the control computed at each sample is the u applied from the next one on
    state = ctrl.initial_state(0.0)
    x = np.column_stack([got.table[c] for c in ("x1", "x2", "x3")])
    computed = []
    for k in range(len(u) - 1):
        ev = ctrl.evaluate(state, x[k])
        if ev.sampled:
            computed.append(ev.computed.u)
            assert ev.output.sigma == sigma[k]
        state = ctrl.step(state, x[k], None, 1e-3, evaluated=ev)[1]
    np.testing.assert_array_equal(u[5::5][:len(computed) - 1], computed[:-1])


def test_a_step_that_passes_a_sample_instant_is_refused(scenario_design):
    res = _library(scenario_design, 0.003, stop_time=0.03, sample_period=0.01)
    assert not res.success
    assert "passes the sample instant 0.01 s" in res.message
    assert "choose h dividing sample_period" in res.message
    assert len(res.table) == 3  # t = 0, 0.003, 0.006 recorded; the step from 0.009 refused


def test_a_step_longer_than_the_sample_period_samples_every_point_and_says_so_once(
        scenario_design):
    with pytest.warns(UserWarning, match=r"longer than sample_period = 0\.001 s") as rec:
        res = _library(scenario_design, 0.01, sample_period=1e-3)
    assert len([w for w in rec if "sample_period" in str(w.message)]) == 1
    ref = _library(scenario_design, 0.01)
    assert all(np.array_equal(res.table[c], ref.table[c]) for c in ref.table.dtype.names)


@pytest.mark.parametrize("field, value, text", [
    ("sample_period", -0.01, "sample_period must be finite and >= 0 s"),
    ("sample_period", float("inf"), "sample_period must be finite and >= 0 s"),
    ("computation_delay", 2, "computation_delay = 2 is not allowed; allowed: 0"),
    ("computation_delay", True, "computation_delay = True is not allowed"),
])
def test_bad_sample_settings_are_refused_with_their_name(field, value, text):
    with pytest.raises(ControllerError, match=text):
        SMCParams(C=(1.0, 2.0, 1.0), k0=1.0, **{field: value})


def test_the_state_between_samples_round_trips(scenario_design):
    sc, ctrl = _scenario_controller(scenario_design, sample_period=0.01, computation_delay=1)
    state = ctrl.initial_state(0.0)
    x = np.array([0.1, 0.0, -0.3])
    for _ in range(13):
        state = ctrl.step(state, x, None, 1e-3)[1]
    again = ControllerState.from_dict(state.to_dict())
    assert again == state and again.held == state.held and again.pending is not None
    assert not ctrl.is_sample(state) and ctrl.next_sample(state) == pytest.approx(0.02)


# -- the FMUs -----------------------------------------------------------------

_RECORD = {"x1": "plant.x[1]", "x2": "plant.x[2]", "x3": "plant.x[3]", "u": "controller.u",
           "u_eq": "controller.u_eq", "u_as": "controller.u_as", "sigma": "controller.sigma",
           "k": "controller.k"}


def _fmu_loop(res, h, stop_time=T, on_error="raise", **start):
    return simulate_fmus(
        {"plant": res.plant_fmu, "controller": res.controller_fmu},
        [(f"plant.x[{j}]", f"controller.x[{j}]") for j in (1, 2, 3)] + [("controller.u",
                                                                         "plant.u")],
        stop_time=stop_time, step=h, record=_RECORD, on_error=on_error,
        start_values={f"controller.{k}": v for k, v in start.items()})


@pytest.mark.parametrize("ts, h, delay", [(0.01, 1e-3, 0), (0.01, 0.01, 0), (0.005, 1e-3, 1),
                                          (1e-3, 0.01, 0)])
def test_the_fmus_sample_as_the_library(fmu_build, scenario_design, ts, h, delay):
    """Every build kind, in the master: the library's loop bit for bit (also the case
    h > sample_period, where both sample at every communication point)."""
    res = fmu_build.fmus("fig34")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        want = _library(scenario_design, h, sample_period=ts, computation_delay=delay)
    got = _fmu_loop(res, h, sample_period=ts, computation_delay=delay)
    for c in _RECORD:
        np.testing.assert_array_equal(got[c], want.table[c], err_msg=c)


def test_the_fmus_refuse_a_step_past_a_sample_instant(fmu_build):
    res = fmu_build.fmus("fig34")
    got = _fmu_loop(res, 0.003, stop_time=0.03, on_error="return", sample_period=0.01)
    assert not got.success and got.meta["failed_at"] == pytest.approx(0.009)
    assert "passes the sample instant 0.01 s" in got.message


def test_the_fmus_say_once_that_they_sample_every_point(fmu_build):
    """h > sample_period: one warning in the controller's log, then the run goes on."""
    from tpsmc.cosim.master import CoSimulation
    res = fmu_build.fmus("fig34")
    with CoSimulation({"plant": res.plant_fmu, "controller": res.controller_fmu},
                      [(f"plant.x[{j}]", f"controller.x[{j}]") for j in (1, 2, 3)]
                      + [("controller.u", "plant.u")], step=0.01, stop_time=0.1,
                      record=["plant.x[3]"]) as cs:
        out = cs.run(start_values={"controller.sample_period": 1e-3})
        msgs = [m for m in cs.messages("controller") if "longer than sample_period" in m]
    assert out.success and len(msgs) == 1, msgs
    assert "samples at every communication point (every 0.01 s), not every 0.001 s" in msgs[0]


@pytest.mark.parametrize("name, value, text", [
    ("sample_period", -1.0, "sample_period must be finite and >= 0 s"),
    ("computation_delay", 3, "computation_delay = 3 is not allowed"),
])
def test_the_fmus_refuse_bad_sample_settings(fmu_build, name, value, text):
    inst = fmu_build.uninitialized("fig34", "controller", "bad_ts")
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    vr = inst.vars[name].valueReference
    (inst.fmu.setReal if isinstance(value, float) else inst.fmu.setInteger)([vr], [value])
    status = None
    try:
        inst.fmu.exitInitializationMode()
    except Exception as exc:  # fmpy raises on Error/Fatal
        status = getattr(exc, "status", None)
    assert status in (ERROR, FATAL)
    assert any(text in m for _, _, m in inst.log), inst.log


def test_the_default_step_of_the_model_descriptions_is_the_sample_period(tmp_path):
    from fmpy import read_model_description

    import tpsmc
    from tpsmc.export import build_fmus
    fig34 = Path(tpsmc.__file__).parent / "scenarios" / "fig34.toml"
    src = (fig34.read_text(encoding="utf-8")
           .replace('internal_step = 1e-3\n\n[tp]', 'internal_step = 1e-3\nsample_period = 0.005'
                                                     '\n\n[tp]'))
    assert "sample_period = 0.005" in src
    path = tmp_path / "sampled.toml"
    path.write_text(src.replace('name = "fig34"', 'name = "sampled"'), encoding="utf-8")
    res = build_fmus(path, tmp_path / "out")
    for fmu in (res.controller_fmu, res.plant_fmu):
        assert read_model_description(fmu).defaultExperiment.stepSize == "0.005"
    md = read_model_description(res.controller_fmu)
    start = {v.name: v.start for v in md.modelVariables}
    assert start["sample_period"] == "0.005" and start["computation_delay"] == "0"


# -- studies ------------------------------------------------------------------


def test_a_study_varies_the_sample_period_as_the_library(tmp_path):
    """studies/sample_period.toml on a 2 s horizon through ``tpsmc sweep`` (the FMU
    engine): each run's metrics and recorded trajectory are those of the library loop
    with that sample period."""
    import csv
    import subprocess
    import sys

    from tpsmc.runtime import metrics as M
    from tpsmc.sweep.study import Study

    root = Path(__file__).resolve().parent.parent / "studies"
    study = Study.from_toml(root / "sample_period.toml")
    assert study.engine == "fmu" and study.scenario == "fig34" and len(study) == 4
    assert set(study.parameter_names) <= set(load_scenario("fig34").override_names())
    text = (root / "sample_period.toml").read_text(encoding="utf-8")
    short = tmp_path / "short.toml"
    short.write_text(text.replace("stop_time = 10.0", "stop_time = 2.0"), encoding="utf-8")
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "tpsmc", "sweep", str(short), "--out",
                           str(out), "--workers", "0", "--no-progress", "--no-plots"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(out / "results.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    settings = M.MetricSettings(start_time=1.0, sigma_band=0.005, settle_band=0.02)
    sc = load_scenario("fig34")
    for row in rows:
        ts = float(row["controller.sample_period"])
        ref = sc.with_overrides({"controller.sample_period": ts}).simulate(h=1e-3,
                                                                        stop_time=2.0)
        want = M.run_metrics(ref.table, settings)
        for key in ("max_abs_sigma", "tv_u", "ise_x", "k_final"):
            assert float(row[key]) == pytest.approx(want[key], rel=1e-12, abs=1e-15), key
        rec = np.genfromtxt(out / "records" / f"run_{int(row['index']):07d}.csv",
                            delimiter=",", names=True)
        for col in ("x3", "u", "sigma"):
            np.testing.assert_allclose(rec[col], ref.table[col], rtol=0, atol=1e-12)
