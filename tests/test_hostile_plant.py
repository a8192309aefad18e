"""Hostile plant files: what a plant file writes never runs, never crashes, never hangs.

Each class of attack has its payloads of our own and its reference:

1. paths, names and texts that would run code if they reached the generated Python or C
   (a payload creates a marker file): both FMU kinds are built, loaded, simulated and
   validated, and no marker appears; the generated module holds literals only;
2. LPV forms that are wrong only away from the origin, near a face or in a corner of the
   scheduling domain, or for large values of a state that schedules nothing: refused,
   the worst point reported (its position is known analytically);
3. SymPy proofs that would not finish: skipped by the size estimate before SymPy expands
   anything (checked against SymPy's own term counts), or stopped by the time limit;
4. numbers, names and keys that used to crash (exit 1): exit 2, one line, file and key;
5. characters XML cannot hold: refused at load, and by the model-description writer;
6. parameters named like FMU variables, units that are no unit names: refused at load;
   unit names users bring ("N/m3", "rad", "µm") reach the model description;
7. files too large, FIFOs, folders: refused without being read whole;
8. every message is one line, long values cut.
"""

import ast
import ctypes
import json
import math
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from plant_models import expressions as ex
from plant_models import ParamInfo, make_params_type
from plant_models import plant_file as pfm
from plant_models.plant_file import PlantFileError, parse_plant_text
from tpsmc.export import model_description as fmi_md
from tpsmc.runtime import variables as fv
from tpsmc.export.native import _c_string, native_available
from tpsmc.cli import main
from tpsmc.scenario import ScenarioError, load_scenario

HERE = Path(__file__).parent
SCALAR = (HERE / "plants" / "scalar.toml").read_text()
SCALAR_SCENARIO = (HERE / "plants" / "scalar_scenario.toml").read_text()
DUFFING = (Path(pfm.__file__).parent / "plants" / "duffing.toml").read_text()

#: Python that creates a marker file in the current folder if it ever runs, written to
#: end a triple-quoted string of either kind first.
PY_PAYLOAD = '"""; open("MARKER_PY", "w"); """ \'\'\'; open("MARKER_PY", "w"); \'\'\''
#: C that ends a comment and creates a marker file when the binary is loaded (a
#: constructor); no '/', so that it can be a folder's name.
C_PAYLOAD = (" int open(const char *, int, ...); static const char mc[] = {77, 65, 82, 75, "
             "69, 82, 95, 67, 0}; __attribute__((constructor)) static void pwn(void) "
             "{ open(mc, 0101, 0644); } ")
MARKERS = ("MARKER_PY", "MARKER_C")


def toml_str(text: str) -> str:
    """``text`` as a TOML basic string (JSON's escapes are TOML's)."""
    return json.dumps(text)


def run_cli(argv, capsys):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    assert "Traceback" not in out.err and "internal error" not in out.err, out.err
    return code, out.out, out.err


def one_line_error(err: str, origin) -> str:
    """The one line of a refusal that names the file."""
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert f"plant file {origin}: " in err, err
    return err


def sub(old: str, new: str, text: str = DUFFING) -> str:
    """``text`` with its one ``old`` replaced."""
    assert text.count(old) == 1, old
    return text.replace(old, new)


def duffing(**replace) -> str:
    """duffing.toml with lines ``key = ...`` replaced (``{"x1": '"x2 + 1"'}``) or lines
    added after a section header (``{"[parameters]": "z = 1"}``)."""
    text = DUFFING
    for key, value in replace.items():
        if key.startswith("["):
            text, n = re.subn(rf"(?m)^{re.escape(key)}$", lambda m: f"{key}\n{value}", text)
        else:
            text, n = re.subn(rf"(?m)^{re.escape(key)} = .*$", lambda m: f"{key} = {value}",
                              text)
        assert n == 1, key
    return text


def refusal(text: str, name="p.toml") -> str:
    with pytest.raises(PlantFileError) as info:
        parse_plant_text(text, name)
    msg = str(info.value)
    assert msg.startswith(f"plant file {name}: ") and "\n" not in msg, msg
    return msg


# ---------------------------------------------------------------------------
# 1. nothing a plant file writes runs: paths, names, texts, into Python and C


def _hostile_plant(root: Path) -> tuple[Path, Path, str]:
    """A plant file whose path and texts carry the payloads, and a scenario with a
    payload in its title; ``(plant file, scenario file, plant description)``."""
    folder = root / "a*" / C_PAYLOAD / "*b"  # "a*/ <C> /*b": ends a C comment
    folder.mkdir(parents=True)
    plant = folder / f"x{PY_PAYLOAD.replace('/', '')}.toml"
    description = f"scalar {PY_PAYLOAD}*/{C_PAYLOAD}/* \\ \n\t & < > \" ]]> ü"
    text = SCALAR.replace('description = "a scalar test plant with sin(x) = sinc(x) x"',
                          f"description = {toml_str(description)}")
    text = text.replace("a = { value = 2.0, min = 0.0 }",
                        f"a = {{ value = 2.0, min = 0.0, unit = \"N/m3\", description = "
                        f"{toml_str(PY_PAYLOAD + '*/' + C_PAYLOAD)} }}")
    text = text.replace("b = { value = 0.1, nominal = 0.0 }",
                        'b = { value = 0.1, nominal = 0.0, unit = "rad" }')
    text = text.replace('domain = [-2.0, 2.0]',
                        f"domain = [-2.0, 2.0]\ndescription = {toml_str(PY_PAYLOAD)}")
    plant.write_text(text)
    scenario = root / "scen.toml"
    scenario.write_text(SCALAR_SCENARIO.replace(
        'plant_model = "scalar.toml"', f"plant_model = {toml_str(str(plant))}").replace(
        'title = "a scalar plant file (n = 1, N = 1)"', f"title = {toml_str(PY_PAYLOAD)}"))
    return plant, scenario, description


def _assert_literals_only(module_text: str) -> None:
    """The generated plant module runs nothing when imported: a docstring, imports of
    math and numpy, assignments of literals, and function definitions."""
    body = ast.parse(module_text).body
    assert isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
    for node in body[1:]:
        if isinstance(node, ast.Import):
            assert [a.name for a in node.names] in (["math"], ["numpy"])
        elif isinstance(node, ast.Assign):
            value = node.value
            if not (isinstance(value, ast.Call) and ast.unparse(value) == "float('nan')") \
                    and ast.unparse(value) != "_np.ndarray":
                ast.literal_eval(value)
        else:
            assert isinstance(node, ast.FunctionDef), ast.dump(node)[:200]


@pytest.mark.parametrize("kind", [
    "pythonfmu",
    pytest.param("native", marks=pytest.mark.skipif(not native_available(),
                                                    reason="no C compiler here")),
])
def test_payloads_in_paths_and_texts_run_nowhere(tmp_path, monkeypatch, capsys, kind):
    from fmpy import extract, read_model_description, simulate_fmu
    from fmpy.validation import validate_fmu

    plant, scenario, description = _hostile_plant(tmp_path / "in")
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)  # where a payload that ran would leave its marker

    def no_marker():
        assert sorted(p.name for p in cwd.iterdir() if p.name.startswith("MARKER")) == []

    code, out, _ = run_cli(["info", plant], capsys)
    assert code == 0 and "plant scalar: scalar" in out
    no_marker()
    out_dir = tmp_path / "out"
    code, _, err = run_cli(["build", "--config", scenario, f"--{kind}", "--out", out_dir],
                           capsys)
    assert code == 0, err
    no_marker()
    for fmu in (out_dir / "TPSMC_Plant.fmu", out_dir / "TPSMC_Controller.fmu"):
        assert validate_fmu(str(fmu)) == []
        md = read_model_description(str(fmu))
        unpacked = Path(extract(str(fmu), unzipdir=tmp_path / f"x_{fmu.stem}"))
        sources = [p for p in unpacked.rglob("*") if p.suffix in (".py", ".c", ".h")]
        for src in sources:
            text = src.read_text(encoding="utf-8")
            assert str(plant.parent) not in text, src  # no path in generated code
            if src.suffix in (".c", ".h"):  # the texts do not reach the C at all
                assert C_PAYLOAD not in text and PY_PAYLOAD not in text, src
            if src.name == "plant_model.py":
                _assert_literals_only(text)
                exec(compile(text, str(src), "exec"), {})  # importing it runs nothing
        if fmu.stem == "TPSMC_Plant":
            # the texts reach the model description escaped, whole
            assert md.description.startswith(description + ", ")
            assert md.description.endswith(", scenario scalar: " + PY_PAYLOAD)
            units = {u.name for u in md.unitDefinitions}
            assert {"N/m3", "rad"} <= units
            a = next(v for v in md.modelVariables if v.name == "a")
            assert a.unit == "N/m3" and a.description == PY_PAYLOAD + "*/" + C_PAYLOAD
        for binary in unpacked.glob("binaries/linux64/*.so"):
            if kind == "native":
                ctypes.CDLL(str(binary))  # a constructor compiled in would run here
    no_marker()
    res = simulate_fmu(str(out_dir / "TPSMC_Plant.fmu"), stop_time=0.01)
    assert len(res) == 11 and math.isfinite(res["x[1]"][-1])
    no_marker()


def test_the_generated_plant_module_names_no_file():
    pf = parse_plant_text(SCALAR, f"/tmp/{PY_PAYLOAD}*/{C_PAYLOAD}/*.toml")
    for text in (pf.python_module(), pf.c_rhs(), pf.c_scheduling()):
        assert PY_PAYLOAD not in text and C_PAYLOAD not in text and "/tmp/" not in text
    _assert_literals_only(pf.python_module())


@pytest.mark.parametrize("value", [
    PY_PAYLOAD, "a\nb\\c\x00\u2028", (1.5, -0.0, "x"), {"k": [None, True, 3]}, (), ("one",)])
def test_python_literal_is_the_value_it_prints(value):
    from plant_models.codegen import python_literal
    assert ast.literal_eval(python_literal(value)) == value


@pytest.mark.parametrize("value", [float("inf"), float("nan"), object(), {1: 2}, b"x"])
def test_python_literal_refuses_what_it_cannot_print_inertly(value):
    from plant_models.codegen import python_literal
    with pytest.raises(ValueError, match="cannot be printed as a Python literal"):
        python_literal(value)


def _c_decode(literal: str) -> bytes:
    """The bytes a C string literal made of plain characters and octal escapes means."""
    assert literal[0] == literal[-1] == '"'
    body, out, i = literal[1:-1], bytearray(), 0
    while i < len(body):
        if body[i] == "\\":
            assert re.fullmatch(r"[0-7]{3}", body[i + 1:i + 4]), body[i:i + 4]
            out.append(int(body[i + 1:i + 4], 8))
            i += 4
        else:
            assert body[i] not in '"?' and 0x20 <= ord(body[i]) < 0x7f
            out.append(ord(body[i]))
            i += 1
    return bytes(out)


@pytest.mark.parametrize("text", ['a"b\\c', "??=??/", "*/ x /*", "\x00\n\té€", "1\0012"])
def test_c_strings_mean_their_bytes(text):
    lit = _c_string(text)
    assert _c_decode(lit) == text.encode("utf-8") and "??" not in lit and "\n" not in lit


# ---------------------------------------------------------------------------
# 2. the LPV check covers the whole domain and reports the worst point


def _two_state(x2_eq: str, sched_expr: str, domain: str, a21: str) -> str:
    return f"""
[plant]
name = "wrong"
states = ["x1", "x2"]
[equations]
x1 = "x2"
x2 = "{x2_eq}"
[[scheduling]]
name = "p1"
expr = "{sched_expr}"
domain = {domain}
[lpv]
A = [["0", "1"], ["{a21}", "0"]]
B = ["0", "1"]
"""


def _reported_x(msg: str) -> list:
    return [float(v) for v in msg.split("at x = [")[1].split("]")[0].split(", ")]


def _one_state(eq: str, sched_expr: str, domain: str) -> str:
    """x1' = eq with the LPV form A = -1, B = 0 (no input: the tolerance is the terms')."""
    return f"""
[plant]
name = "wrong"
states = ["x1"]
[equations]
x1 = "{eq}"
[[scheduling]]
name = "p1"
expr = "{sched_expr}"
domain = {domain}
[lpv]
A = [["-1"]]
B = ["0"]
"""


def test_a_form_wrong_away_from_the_origin_is_refused_at_its_worst_point():
    # wrong wherever |x1| > 0.2, 90 % of the domain [-2, 2]: f - g = -(|x1| - 0.2) x1, and
    # relative to the tolerance 1e-9 (|x1| + |f|) that grows with |x1|: worst at |x1| = 2
    msg = refusal(_one_state("-x1 - max(abs(x1) - 0.2, 0)*x1", "x1", "[-2.0, 2.0]"))
    assert "does not equal [equations]" in msg and "equation x1" in msg
    assert abs(_reported_x(msg)[0]) > 1.999  # the face of the domain
    n_bad, n = map(int, re.search(r"at one of the (\d+) of (\d+) points", msg).groups())
    assert n == pfm.CHECK_POINTS and 0.85 * n < n_bad < 0.95 * n  # the points cover it


def test_a_nonlinear_scheduling_variable_is_covered_up_to_its_upper_face():
    # p1 = x1**2 on [0, 4]: wrong only where p1 > 3.9, |x1| in (1.975, 2]; worst at 2
    msg = refusal(_one_state("-x1 - max(x1**2 - 3.9, 0)*x1", "x1**2", "[0.0, 4.0]"))
    assert abs(_reported_x(msg)[0]) > 1.999


def test_a_corner_of_the_domain_is_checked():
    # tora-like: p1 = x3, p2 = x4; wrong only where p1 > 0.7 and p2 > 0.45 (0.3 % of it)
    text = (Path(pfm.__file__).parent / "plants" / "tora.toml").read_text().replace(
        'x3 = "x4"', 'x3 = "x4 + max(x3 - 0.7, 0)*max(x4 - 0.45, 0)*x1"')
    msg = refusal(text, "tora.toml")
    x = _reported_x(msg)
    assert "equation x3" in msg and x[2] > 0.7 and x[3] > 0.45


def test_a_state_that_schedules_nothing_is_checked_at_every_magnitude():
    # x2 enters no scheduling variable: the form must hold for any x2; wrong for |x2| > 50
    msg = refusal(_two_state("-x1 - max(abs(x2) - 50, 0)*x2 + u", "x1", "[-1.0, 1.0]", "-1"))
    assert abs(_reported_x(msg)[1]) > 50


def test_a_steep_scheduling_variable_is_found_at_a_small_scale():
    # p1 = 100 x1 on [-1, 1]: |x1| <= 0.01; wrong where |p1| > 0.9
    msg = refusal(_two_state("-x1 - max(abs(100*x1) - 0.9, 0)*x1 + u", "100*x1",
                             "[-1.0, 1.0]", "-1"))
    assert 0.009 < abs(_reported_x(msg)[0]) <= 0.01


@pytest.mark.parametrize("name", ["duffing", "tora", "paper27"])
def test_the_check_points_span_every_scheduling_domain(name):
    import numpy as np
    pf = parse_plant_text((Path(pfm.__file__).parent / "plants" / f"{name}.toml").read_text(),
                          name)
    X, P = pfm._state_points(pf, np.random.default_rng(1))
    assert len(X) == pfm.CHECK_POINTS
    for k, s in enumerate(pf.scheduling):
        lo, hi = s.domain
        width = hi - lo
        assert P[:, k].min() - lo < 1e-3 * width and hi - P[:, k].max() < 1e-3 * width
        strata = np.floor((P[:, k] - lo) / width * pfm.CHECK_STRATA).clip(0, pfm.CHECK_STRATA - 1)
        assert len(np.unique(strata)) == pfm.CHECK_STRATA
    used = set().union(*(ex.names(s.nominal_expr) for s in pf.scheduling))
    for j, st in enumerate(pf.states):
        if st not in used:  # values of every magnitude, both signs
            mags = np.abs(X[:, j])
            assert mags.min() < 0.1 * mags.max() / 100 and (X[:, j] < 0).any() and (X[:, j] > 0).any()


# ---------------------------------------------------------------------------
# 3. the SymPy proof is bounded in size and in time


POW64 = """
[plant]
name = "pow64"
states = ["x1", "x2", "x3", "x4"]
[equations]
x1 = "x2"
x2 = "x3"
x3 = "x4"
x4 = "-(2*x1 + 2*x2 + 2*x3 + 2*x4 + 2)**64*x1 + u"
[[scheduling]]
name = "p1"
expr = "(x1 + x2 + x3 + x4 + 1)**64"
domain = [0.0, 1e300]
[lpv]
A = [["0", "1", "0", "0"], ["0", "0", "1", "0"], ["0", "0", "0", "1"], ["-2**64*p1", "0", "0", "0"]]
B = ["0", "0", "0", "1"]
"""


def test_a_proof_too_large_to_expand_is_skipped_before_sympy_expands(monkeypatch, capsys,
                                                                   tmp_path):
    import sympy

    def refuse(*a, **k):
        raise AssertionError("sympy.expand called")

    monkeypatch.setattr(sympy, "expand", refuse)
    pf = parse_plant_text(POW64, "pow64.toml")
    assert pf.symbolic.startswith("numerically at ")
    assert "the symbolic proof was skipped: equation x4 expands to about 9e+06 terms, more " \
           "than the 2000 it attempts (plant_models.plant_file.SYMPY_MAX_TERMS)" in pf.symbolic
    monkeypatch.undo()
    (tmp_path / "pow64.toml").write_text(POW64)
    code, out, _ = run_cli(["info", tmp_path / "pow64.toml"], capsys)
    assert code == 0 and "the symbolic proof was skipped: equation x4 expands to" in out


def test_numbers_too_large_for_the_proof_are_skipped():
    # 1.0000001**1000000 = 2.718... as a double, an exact rational of 48 million bits
    text = _two_state("-1.0000001**1000000*x1 + u", "x1", "[-1.0, 1.0]", "-1.0000001**1000000")
    pf = parse_plant_text(text, "p.toml")
    assert "computes numbers of about" in pf.symbolic and "SYMPY_MAX_BITS" in pf.symbolic


@pytest.mark.parametrize("k, n", [(2, 7), (3, 5), (4, 6), (5, 3)])
def test_the_size_estimate_counts_sympys_terms(k, n):
    import sympy as sp
    xs = sp.symbols(f"y1:{k + 1}")
    assert pfm.ex._multinomial(k, n) == len(sp.expand(sum(xs) ** n).args) == math.comb(n + k - 1, k - 1)


def test_a_slow_proof_gives_up_at_the_time_limit(monkeypatch):
    # 120 terms on each side: under the size bound, far longer than 0.005 s to expand
    monkeypatch.setattr(pfm, "SYMPY_TIME_LIMIT", 0.005)
    text = _two_state("-(2*x1 + 2*x2 + 2*x1*x2 + 2)**7/128*x1 + u",
                      "(x1 + x2 + x1*x2 + 1)**7", "[-1e6, 1e6]", "-p1")
    pf = parse_plant_text(text, "p.toml")
    assert pf.symbolic.endswith("the symbolic proof gave up after 0.005 s "
                                "(plant_models.plant_file.SYMPY_TIME_LIMIT)"), pf.symbolic
    monkeypatch.undo()
    # nothing is left behind: the next proof runs and proves
    assert parse_plant_text(DUFFING, "duffing.toml").symbolic == "proved equal (sympy)"


def test_the_time_limit_interrupts_python_and_leaves_no_exception_behind():
    """An endless loop under the limit is interrupted (in a child process: a broken limit
    is a hang, caught by the subprocess timeout), and a call that ends in time leaves no
    pending interruption behind."""
    code = textwrap.dedent("""
        import threading, time
        from plant_models import time_limit

        def spin():
            while True:
                pass

        try:
            time_limit.within(0.05, spin)
            raise SystemExit("the loop was not interrupted")
        except time_limit.OutOfTime:
            pass
        assert time_limit.within(0.05, lambda: 42) == 42
        deadline = time.monotonic() + 0.3  # the watchdog of that call must not fire later
        while time.monotonic() < deadline:
            sum(range(1000))
        assert threading.active_count() < 50
        print("ok")
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr[-2000:]


# ---------------------------------------------------------------------------
# 4. what used to be an internal error (exit 1) is bad input (exit 2, file and key)


BIG = "1" * 400


@pytest.mark.parametrize("text, key", [
    (duffing(x1=f'"x2 + {BIG}*x1 - {BIG}*x1"'), "[equations] x1: the number '1111"),
    (duffing(x1=f'"x2 + {BIG}.0*x1"'), "[equations] x1: the number '1111"),
    (duffing(c=BIG), "invalid TOML: parameters.c holds the integer 1111"),
    (duffing(x0=f"[{BIG}, 0.0]"), "invalid TOML: plant.x0 holds the integer 1111"),
    (duffing(domain=f"[0.0, {BIG}]"), "invalid TOML: scheduling.domain holds the integer "
                                           "1111"),
    (duffing(x1='"x2 + ' + "1" * 5000 + '*x1"'), "[equations] x1: '"),
    (duffing(**{"[plant]": f"w_seed = {BIG}"}), "invalid TOML: plant.w_seed holds the integer "
                                                "1111"),
    (duffing(**{"[plant]": "w_seed = 4294967296"}), "[plant] w_seed = 4294967296 must be an "
                                                    "integer in the 32-bit range"),
    (DUFFING + "\nbig = " + "1" * 5000, "invalid TOML: a number of more than 4300 digits"),
    (DUFFING + "\ndeep = " + "[" * 20000 + "]" * 20000, "invalid TOML: arrays or tables nested"),
    (sub('name = "duffing"', 'name = "duffing\\n"'), "[plant] name = 'duffing\\n' is not "
                                                    "allowed: a name must match"),
    (duffing(states='["x1", "x2\\n"]'), "[plant] states[2] = 'x2\\n' is not allowed"),
    (duffing(input='"u\\n"'), "[plant] input = 'u\\n' is not allowed"),
    (duffing(**{"[parameters]": '"k\\n" = 1.0'}), "[parameters] 'k\\n': the name 'k\\n' is not "
                                                  "allowed: a name must match"),
    (duffing(**{"[parameters]": "class = 1.0"}), "[parameters] 'class': the name 'class' is not "
                                                "allowed: it is a Python keyword"),
    (duffing(**{"[parameters]": "None = 1.0"}), "it is a Python keyword"),
    (duffing(**{"[parameters]": "__init__ = 1.0"}), "names starting with '__' are Python's own"),
    (duffing(**{"[parameters]": "__class__ = 1.0"}), "names starting with '__' are Python's own"),
    (duffing(**{"[parameters]": "nominal = 1.0"}), "[parameters] nominal: the name 'nominal' is "
                                                  "not allowed: it is the name of a method of "
                                                  "every parameter object"),
    (duffing(**{"[parameters]": "disturbance = 1.0"}), "[parameters] disturbance: the name "
                                                      "'disturbance' is not allowed"),
    (duffing(states='["x1", "lambda"]'), "[plant] states[2] = 'lambda' is not allowed: it is a "
                                         "Python keyword"),
    (duffing(time='"__t"'), "[plant] time = '__t' is not allowed: names starting with '__'"),
])
def test_what_crashed_is_a_clear_refusal(tmp_path, capsys, text, key):
    path = tmp_path / "p.toml"
    path.write_text(text)
    code, _, err = run_cli(["info", "--plant", path], capsys)
    assert code == 2 and key in one_line_error(err, path), err
    # and in a scenario that uses the plant
    scen = tmp_path / "scen.toml"
    scen.write_text(load_scenario("duffing").to_toml().replace('plant_model = "duffing"',
                                                                'plant_model = "p.toml"'))
    code, _, err = run_cli(["info", scen, "--no-design"], capsys)
    assert code == 2 and key in err and err.count("\n") == 1, err


def test_the_library_refuses_the_same_names():
    with pytest.raises(ValueError, match="parameter name 'nominal' is not allowed"):
        make_params_type("P", 1, [0.0], [(ParamInfo("nominal", "1", ""), 1.0)])
    with pytest.raises(ValueError, match="'k\\\\n' is not allowed: a name must match"):
        make_params_type("P", 1, [0.0], [(ParamInfo("k\n", "1", ""), 1.0)])


@pytest.mark.parametrize("name", ["fig34\n", "a\n"])
def test_names_outside_plant_files_are_whole_matches(name, tmp_path):
    from tpsmc.cosim import ConfigurationError, CoSimulation
    from tpsmc.scenario import SCENARIO_NAME
    assert not SCENARIO_NAME.fullmatch(name) and not fmi_md._ELEMENT.fullmatch("x[1]\n")
    data = load_scenario("fig34").to_dict()
    data["name"] = name
    with pytest.raises(ScenarioError, match="is not allowed: the name is used as a file name"):
        from tpsmc.scenario import Scenario
        Scenario.from_dict(data)
    with pytest.raises(ConfigurationError, match="instance name .* is not allowed"):
        CoSimulation({name: tmp_path / "none.fmu"}, [])
    from tpsmc.sweep.study import _NAME
    assert not _NAME.fullmatch(name)


# ---------------------------------------------------------------------------
# 5. characters XML cannot hold


@pytest.mark.parametrize("char", ["\x00", "\x01", "\x1f", "\ufffe"])
@pytest.mark.parametrize("where, text", [
    ("[plant] description", lambda c: sub('description = "forced Duffing oscillator (cubic '
                                          'spring, stiffness uncertainty dk sin t)"',
                                          f"description = {toml_str(f'a{c}b')}")),
    ("[parameters] c description", lambda c: duffing(
        c=f"{{ value = 0.3, description = {toml_str(f'a{c}b')} }}")),
    ("[[scheduling]] p1 description", lambda c: sub('description = "the squared displacement"',
                                                    f"description = {toml_str(f'a{c}b')}")),
])
def test_a_text_xml_cannot_hold_is_refused_at_load(char, where, text):
    msg = refusal(text(char))
    assert f"{where} = 'a" in msg and f"character U+{ord(char):04X} at position 2 is not " \
                                      f"allowed in XML 1.0" in msg


def test_a_scenario_title_xml_cannot_hold_is_refused(tmp_path, capsys):
    path = tmp_path / "scen.toml"
    path.write_text(load_scenario("fig34").to_toml().replace(
        "title = ", 'title = "bad\\u0000" #', 1))
    code, _, err = run_cli(["build", "--config", path, "--pythonfmu", "--out", tmp_path / "o"],
                           capsys)
    assert code == 2 and "title = 'bad\\x00' is not allowed: character U+0000" in err
    assert not (tmp_path / "o").exists()


def test_the_model_description_writer_refuses_what_it_cannot_write():
    table = fv.plant_variables(load_scenario("fig34").plant, {})
    with pytest.raises(ValueError, match=r"cannot write the attribute description = 'a\\x00b'"):
        fmi_md.model_description(model_name="m", model_identifier="m", variables=table,
                                 guid="g", description="a\x00b")
    import dataclasses
    bad = (dataclasses.replace(table[0], description="u\x07"),) + table[1:]
    with pytest.raises(ValueError, match="character U\\+0007"):
        fv.check_table(bad)
    # what XML can hold is written escaped and reads back whole
    from xml.etree import ElementTree as ET
    text = 'tab\there, line\nthere, & < > " ]]> \u2028 ü'
    md = fmi_md.model_description(model_name="m", model_identifier="m", variables=table,
                                  guid="g", description=text)
    assert ET.fromstring(md).get("description") == text


# ---------------------------------------------------------------------------
# 6. FMU names and units, at load time


@pytest.mark.parametrize("name", ["u", "x", "w", "time"])
def test_a_parameter_named_like_an_fmu_variable_is_refused_at_load(name):
    text = duffing(input='"v"', disturbance='"d"', time='"tt"', **{
        "[parameters]": f"{name} = 1.0"}).replace("sin(t)", "sin(tt)").replace("u + w", "v + d")
    msg = refusal(text)
    assert f"[parameters] {name}: the name '{name}' is not allowed: it is the name of a " \
           f"variable of the plant FMU (u, x, w, time)" in msg


@pytest.mark.parametrize("unit, why", [
    ("N m", "the character ' ' is not allowed in a unit"),
    ('N"', "the character '\"' is not allowed"),
    ("m" * 65, "a unit has at most 64 characters, this one 65"),
    ("kg\x00", "the character '\\x00' is not allowed"),
])
def test_a_unit_that_is_no_unit_name_is_refused_at_load(unit, why):
    msg = refusal(duffing(c=f"{{ value = 0.3, unit = {toml_str(unit)} }}"))
    assert "[parameters] c unit = " in msg and why in msg


@pytest.mark.parametrize("unit", ["N/m3", "rad", "kg.m2", "m/s^2", "µm", "m²", "%", "°C"])
def test_unit_names_users_bring_are_accepted(unit):
    pf = parse_plant_text(duffing(c=f"{{ value = 0.3, unit = {toml_str(unit)} }}"), "p.toml")
    assert pf.parameters[0]["unit"] == unit and fv.unit_problem(unit) is None


# ---------------------------------------------------------------------------
# 7. bounded reads


def test_files_are_read_with_a_bound(tmp_path, capsys):
    big = tmp_path / "big.toml"
    big.write_text(DUFFING + "#" * pfm.MAX_FILE_BYTES)
    limit = f"larger than {pfm.MAX_FILE_BYTES} bytes, the most such a file may " \
            f"have (plant_models.plant_file.MAX_FILE_BYTES)"
    code, _, err = run_cli(["info", "--plant", big], capsys)
    assert code == 2 and f"plant file {big}: {limit}" in err
    code, _, err = run_cli(["info", big], capsys)
    assert code == 2 and f"scenario file '{big}' is {limit}" in err
    with pytest.raises(PlantFileError, match="larger than"):
        pfm.load_plant_file(big)
    exact = tmp_path / "exact.toml"
    exact.write_text(DUFFING + "#" * (pfm.MAX_FILE_BYTES - len(DUFFING.encode())))
    assert pfm.load_plant_file(exact).name == "duffing"  # the limit itself is allowed


def test_a_fifo_or_folder_is_refused_without_waiting(tmp_path, capsys):
    import os
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    for target in (fifo, tmp_path):
        code, _, err = run_cli(["info", "--plant", target], capsys)
        assert code == 2 and f"plant file {target}: not a regular file" in err
        code, _, err = run_cli(["info", target], capsys)
        assert code == 2 and f"scenario file '{target}' is not a regular file" in err


# ---------------------------------------------------------------------------
# 8. one line, long values cut


@pytest.mark.parametrize("edit", [
    {"x1": '"' + "x2 + " * 1800 + '$"'},
    {"x1": '"x2 + 0.' + "0" * 9000 + '1*unknown"'},
    {"[parameters]": "z = { value = 1.0, unit = " + toml_str("m" * 5000) + " }"},
    {"[parameters]": toml_str("k" * 5000) + " = 1.0"},
    {"[parameters]": "z = { value = 1.0, description = " + toml_str("d" * 5000 + "\x00") + " }"},
    {"x2": toml_str("(" + "x2 + " * 1800 + "x2) if x1 else x2")},
    {"domain": "[" + ", ".join(["0.0"] * 3000) + "]"},
    {"states": toml_str("x" * 5000)},
    {"[equations]": toml_str("q" * 5000) + ' = "1"'},
])
def test_messages_are_one_line_and_cut(edit):
    msg = refusal(duffing(**edit))
    assert len(msg) < 700, (len(msg), msg[:300])
    assert "..." in msg and "characters)" in msg


def test_shown_cuts_in_the_middle_and_names_the_length():
    assert ex.shown("short") == "'short'"
    long = "a" * 40 + "b" * 10000 + "c" * 40
    s = ex.shown(long)
    assert len(s) <= ex.SHOWN_LENGTH + 30 and s.startswith("'aaa") and s.endswith(
        "ccc' (10080 characters)") and "..." in s
    assert "\n" not in ex.shown("x\n" * 100)
