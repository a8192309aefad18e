"""Expressions of a plant file: parsed safely, printed as Python and C, evaluated with numpy.

A plant file writes its equations as text (``"-(1 + d1*sin(t))*x1*x1 + u + w"``).
:func:`parse` reads such a text with Python's :mod:`ast` module and accepts only

* numbers (integers and decimals; no booleans, complex numbers or strings),
* declared names (states, the input, the disturbance, the time, parameters,
  scheduling variables),
* ``+ - * / **``, unary ``-`` and ``+``, parentheses,
* calls of the functions of :data:`FUNCTIONS` with the right number of arguments;

anything else is an :class:`ExpressionError` naming the file, the key and the
offending token.  Nothing is evaluated while parsing (no ``eval``, no SymPy
``sympify``).

The result is a small immutable tree (:class:`Num`, :class:`Name`,
:class:`Neg`, :class:`Bin`, :class:`Call`) that keeps the operation order as
written.  The printers emit it fully parenthesized in that order, so the
generated Python (:func:`to_python`) and C (:func:`to_c`) compute the same
floating-point operations and give the same bits, and a user's expression is
computed as the user wrote it:

* ``a**n`` with a literal integer ``n`` in 2..4 is printed as repeated
  multiplication ``((a*a)*a)``; other powers call ``pow``;
* constants are printed as the exact double (``repr``), integers as ``2.0``;
* ``sinc(x) = sin(x)/x`` with ``sinc(0) = 1``; ``sign(x)`` is -1, 0 or 1;
  ``min``/``max`` are C's ``fmin``/``fmax`` (a NaN argument is ignored).

:func:`evaluate` computes a tree on numpy arrays (for sampling the LPV form and
checking it against the equations); it need not match the printers to the last
bit.

For the LPV forms tpsmc derives (:mod:`plant_models.embedding`): :func:`to_text` prints
a tree in the plant-file syntax (``parse(to_text(t))`` gives ``t`` back),
:func:`derivative` differentiates one (:func:`simplified` folds the zeros and ones
of the result), and :func:`from_sympy` turns a SymPy expression into a tree of the
closed set of nodes above, refusing what the printers cannot write (SymPy's own
printers never write generated code).
"""

from __future__ import annotations

import ast
import math
import operator
import sys
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from tpsmc.runtime.errors import TPSMCError, shown as _shown

__all__ = [
    "ExpressionError", "FUNCTIONS", "Num", "Name", "Neg", "Bin", "Call", "parse", "names",
    "substitute", "to_python", "to_c", "evaluate", "PYTHON_HELPERS", "C_HELPERS", "c_helpers",
    "MAX_LENGTH", "MAX_DEPTH", "SHOWN_LENGTH", "shown", "expansion_size", "to_sympy",
    "from_sympy", "to_text", "depth", "simplified", "derivative",
]

#: The functions a plant file may call: name -> number of arguments.
FUNCTIONS = {
    "sin": 1, "cos": 1, "tan": 1, "exp": 1, "log": 1, "sqrt": 1, "abs": 1, "sign": 1,
    "tanh": 1, "atan": 1, "atan2": 2, "sinh": 1, "cosh": 1, "min": 2, "max": 2, "sinc": 1,
}
_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}
#: The operators as functions (of numbers, arrays or SymPy expressions).
_ARITHMETIC = {"+": operator.add, "-": operator.sub, "*": operator.mul, "/": operator.truediv,
               "**": operator.pow}
#: Longest expression text (characters): a bound on the work of parsing one.
MAX_LENGTH = 10_000
#: Deepest nesting of operations and calls in one expression.  The printers write every
#: operation in parentheses, and Python's parser refuses more than 200 nested
#: parentheses in the generated module (clang's default bracket depth is 256).
MAX_DEPTH = 50
#: Longest echo of a user's value in the messages about plant files (characters,
#: :func:`tpsmc.runtime.errors.shown`).
SHOWN_LENGTH = 80
_ALLOWED = "numbers, the declared names, + - * / ** ( ) and the functions " + \
    ", ".join(FUNCTIONS)


class ExpressionError(TPSMCError, ValueError):
    """An expression of a plant file is not allowed (the message says where and why)."""


def _number(where: str, v, text) -> float:
    """``v`` (an int or float literal) as a finite double, or an ExpressionError."""
    try:
        f = float(v)
    except OverflowError:
        f = math.inf
    if not math.isfinite(f):
        raise ExpressionError(f"{where}: the number {shown(text)} is not a finite double "
                              f"(at most {sys.float_info.max!r} in magnitude)")
    return f


@dataclass(frozen=True)
class Num:
    value: float


@dataclass(frozen=True)
class Name:
    id: str


@dataclass(frozen=True)
class Neg:
    operand: object


@dataclass(frozen=True)
class Bin:
    op: str
    left: object
    right: object


@dataclass(frozen=True)
class Call:
    fn: str
    args: tuple


def _segment(text: str, node) -> str:
    seg = ast.get_source_segment(text, node)
    return seg if seg else type(node).__name__


def parse(text, where: str, allowed_names) -> object:
    """The tree of the expression ``text``.

    Parameters
    ----------
    text : str or int or float
        The expression (a TOML number is taken as a constant).
    where : str
        Where it comes from, for messages: ``"duffing.toml [equations] x2"``.
    allowed_names : collection of str
        The names it may use.

    Raises
    ------
    ExpressionError
        Naming ``where``, the offending token and what is allowed.
    """
    if isinstance(text, bool):
        raise ExpressionError(f"{where}: {text} is not an expression (a boolean); "
                              f"write a number or a string")
    if isinstance(text, (int, float)):
        return Num(_number(where, text, text))
    if not isinstance(text, str):
        raise ExpressionError(f"{where}: expected an expression (a string), got "
                              f"{type(text).__name__} {shown(text)}")
    if not text.strip():
        raise ExpressionError(f"{where}: the expression is empty")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"{where}: the expression has {len(text)} characters, more than "
                              f"the {MAX_LENGTH} allowed (plant_models.expressions.MAX_LENGTH)")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except (RecursionError, MemoryError):
        raise ExpressionError(f"{where}: the expression nests operations too deeply to be "
                              f"parsed; at most {MAX_DEPTH} levels are allowed") from None
    except SyntaxError as exc:
        col = (exc.offset or 1) - 1
        token = text.strip()[max(0, col):max(0, col) + 10] or text.strip()
        if "integer string conversion" in str(exc.msg):  # a literal of > 4300 digits
            raise ExpressionError(f"{where}: {shown(text)} holds a number of thousands of "
                                  f"digits, not a finite double") from None
        raise ExpressionError(f"{where}: {shown(text)} is not a valid expression near "
                              f"{shown(token)} ({exc.msg}); allowed: {_ALLOWED}") from None
    except ValueError:  # a lone surrogate (from Python data; TOML has none)
        raise ExpressionError(f"{where}: {shown(text)} is not a valid expression (a character "
                              f"that is no Unicode scalar value)") from None
    src = text.strip()
    allowed = set(allowed_names)

    def walk(node, depth=0):
        if isinstance(node, ast.Expression):
            return walk(node.body)
        if depth > MAX_DEPTH:
            raise ExpressionError(
                f"{where}: the expression nests operations more than {MAX_DEPTH} levels deep "
                f"(plant_models.expressions.MAX_DEPTH: the generated Python and C write every "
                f"operation in parentheses); split it, e.g. with a parameter or a sum of "
                f"shorter terms in another state")
        depth += 1
        if isinstance(node, ast.Constant):
            v = node.value
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ExpressionError(f"{where}: {shown(_segment(src, node))} is not allowed "
                                      f"(only numbers are constants); allowed: {_ALLOWED}")
            return Num(_number(where, v, _segment(src, node)))
        if isinstance(node, ast.Name):
            if node.id not in allowed:
                if node.id in FUNCTIONS:
                    raise ExpressionError(f"{where}: {node.id!r} is a function: call it, "
                                          f"e.g. {node.id}(x)")
                raise ExpressionError(
                    f"{where}: unknown name {shown(node.id)} in {shown(src)}; allowed names: "
                    f"{', '.join(sorted(allowed))}")
            return Name(node.id)
        if isinstance(node, ast.UnaryOp):
            if isinstance(node.op, ast.USub):
                return Neg(walk(node.operand, depth))
            if isinstance(node.op, ast.UAdd):
                return walk(node.operand, depth)
            raise ExpressionError(f"{where}: the operator in {shown(_segment(src, node))} is "
                                  f"not allowed; allowed: {_ALLOWED}")
        if isinstance(node, ast.BinOp):
            op = _BINOPS.get(type(node.op))
            if op is None:
                sym = {ast.MatMult: "@", ast.Mod: "%", ast.FloorDiv: "//", ast.BitAnd: "&",
                       ast.BitOr: "|", ast.BitXor: "^", ast.LShift: "<<",
                       ast.RShift: ">>"}.get(type(node.op), type(node.op).__name__)
                raise ExpressionError(f"{where}: operator {sym!r} in "
                                      f"{shown(_segment(src, node))} is not allowed; allowed: "
                                      f"{_ALLOWED}")
            return Bin(op, walk(node.left, depth), walk(node.right, depth))
        if isinstance(node, ast.Call):
            fn = node.func.id if isinstance(node.func, ast.Name) else None
            if fn not in FUNCTIONS:
                raise ExpressionError(
                    f"{where}: {shown(_segment(src, node.func))} is not an allowed function; "
                    f"allowed: {', '.join(FUNCTIONS)}")
            if node.keywords or any(isinstance(a, ast.Starred) for a in node.args):
                raise ExpressionError(f"{where}: {shown(_segment(src, node))}: functions take "
                                      f"plain arguments only")
            if len(node.args) != FUNCTIONS[fn]:
                raise ExpressionError(
                    f"{where}: {fn}() takes {FUNCTIONS[fn]} argument(s), got {len(node.args)} "
                    f"in {shown(_segment(src, node))}")
            return Call(fn, tuple(walk(a, depth) for a in node.args))
        raise ExpressionError(f"{where}: {shown(_segment(src, node))} is not allowed; "
                              f"allowed: {_ALLOWED}")

    return walk(tree)


def names(tree) -> set[str]:
    """The names a tree uses."""
    if isinstance(tree, Name):
        return {tree.id}
    if isinstance(tree, Num):
        return set()
    if isinstance(tree, Neg):
        return names(tree.operand)
    if isinstance(tree, Bin):
        return names(tree.left) | names(tree.right)
    return set().union(*(names(a) for a in tree.args)) if tree.args else set()


def substitute(tree, values: dict):
    """The tree with the names of ``values`` replaced by numbers (``{name: float}``) or
    trees."""
    if isinstance(tree, Name):
        v = values.get(tree.id)
        if v is None:
            return tree
        return v if not isinstance(v, (int, float)) else Num(float(v))
    if isinstance(tree, Num):
        return tree
    if isinstance(tree, Neg):
        return Neg(substitute(tree.operand, values))
    if isinstance(tree, Bin):
        return Bin(tree.op, substitute(tree.left, values), substitute(tree.right, values))
    return Call(tree.fn, tuple(substitute(a, values) for a in tree.args))


def _small_power(tree):
    """``(base, n)`` for ``base**n`` with a literal integer n in 2..4, else None."""
    if isinstance(tree, Bin) and tree.op == "**" and isinstance(tree.right, Num):
        n = tree.right.value
        if n in (2.0, 3.0, 4.0):
            return tree.left, int(n)
    return None


def _num(v: float) -> str:
    return repr(float(v))  # the exact double; valid Python and C


#: Python helpers the generated code calls (C's semantics where the math module differs).
PYTHON_HELPERS = '''\
def _sign(a):
    return float(a > 0.0) - float(a < 0.0)


def _sinc(a):
    return _math.sin(a) / a if a != 0.0 else 1.0


def _fmin(a, b):
    if a != a:
        return b
    if b != b:
        return a
    return a if a <= b else b


def _fmax(a, b):
    if a != a:
        return b
    if b != b:
        return a
    return a if a >= b else b
'''

_PY_FUNCS = {"sin": "_math.sin", "cos": "_math.cos", "tan": "_math.tan", "exp": "_math.exp",
             "log": "_math.log", "sqrt": "_math.sqrt", "abs": "abs", "sign": "_sign",
             "tanh": "_math.tanh", "atan": "_math.atan", "atan2": "_math.atan2",
             "sinh": "_math.sinh", "cosh": "_math.cosh", "min": "_fmin", "max": "_fmax",
             "sinc": "_sinc"}

#: C helpers the generated code calls (name -> definition; :func:`c_helpers` picks the used).
C_HELPERS = {
    "tpsmc_sign": "static double tpsmc_sign(double a) { return (double)((a > 0.0) - (a < 0.0)); }",
    "tpsmc_sinc": "static double tpsmc_sinc(double a) { return a != 0.0 ? sin(a) / a : 1.0; }",
}


def c_helpers(code: str) -> str:
    """The definitions of the :data:`C_HELPERS` that ``code`` calls (none unused: the
    build compiles with -Wall -Werror)."""
    return "".join(d + "\n" for name, d in C_HELPERS.items() if name + "(" in code)


_C_FUNCS = {"sin": "sin", "cos": "cos", "tan": "tan", "exp": "exp", "log": "log", "sqrt": "sqrt",
            "abs": "fabs", "sign": "tpsmc_sign", "tanh": "tanh", "atan": "atan",
            "atan2": "atan2", "sinh": "sinh", "cosh": "cosh", "min": "fmin", "max": "fmax",
            "sinc": "tpsmc_sinc"}


def _printer(funcs: dict, power: str):
    def emit(tree, rename) -> str:
        if isinstance(tree, Num):
            return _num(tree.value)
        if isinstance(tree, Name):
            return rename(tree.id)
        if isinstance(tree, Neg):
            return f"(-{emit(tree.operand, rename)})"
        small = _small_power(tree)
        if small is not None:
            base = emit(small[0], rename)
            text = base
            for _ in range(small[1] - 1):
                text = f"({text} * {base})"
            return text
        if isinstance(tree, Bin):
            if tree.op == "**":
                return f"{power}({emit(tree.left, rename)}, {emit(tree.right, rename)})"
            return f"({emit(tree.left, rename)} {tree.op} {emit(tree.right, rename)})"
        return f"{funcs[tree.fn]}({', '.join(emit(a, rename) for a in tree.args)})"
    return emit


_to_python = _printer(_PY_FUNCS, "_math.pow")
_to_c = _printer(_C_FUNCS, "pow")


def to_python(tree, rename=lambda s: s) -> str:
    """Python source of a tree (math-module functions, see :data:`PYTHON_HELPERS`);
    ``rename`` maps a name to the Python expression that holds its value.  A domain
    error (``log(-1)``, ``1/0``) raises ValueError/ZeroDivisionError/OverflowError,
    which the generated functions turn into NaN."""
    return _to_python(tree, rename)


def to_c(tree, rename=lambda s: s) -> str:
    """C source of a tree (``<math.h>``, see :data:`C_HELPERS`); the same operations in
    the same order as :func:`to_python`."""
    return _to_c(tree, rename)


def evaluate(tree, env: dict):
    """The tree on numpy arrays: ``env`` maps every name to a number or an array
    (broadcast together); domain errors give NaN or infinities, silently."""

    def ev(t):
        if isinstance(t, Num):
            return t.value
        if isinstance(t, Name):
            return env[t.id]
        if isinstance(t, Neg):
            return -ev(t.operand)
        small = _small_power(t)
        if small is not None:
            b = ev(small[0])
            out = b
            for _ in range(small[1] - 1):
                out = out * b
            return out
        if isinstance(t, Bin):
            a, b = ev(t.left), ev(t.right)
            if t.op == "**":
                return np.power(np.asarray(a, dtype=float), b)
            return np.divide(a, b) if t.op == "/" else _ARITHMETIC[t.op](a, b)
        args = [np.asarray(ev(a), dtype=float) for a in t.args]
        fn = t.fn
        if fn == "sinc":
            a = args[0]
            safe = np.where(a != 0.0, a, 1.0)
            return np.where(a != 0.0, np.sin(safe) / safe, 1.0)
        if fn == "min":
            return np.fmin(*args)
        if fn == "max":
            return np.fmax(*args)
        if fn == "atan2":
            return np.arctan2(*args)
        return {"sin": np.sin, "cos": np.cos, "tan": np.tan, "exp": np.exp, "log": np.log,
                "sqrt": np.sqrt, "abs": np.abs, "sign": np.sign, "tanh": np.tanh,
                "atan": np.arctan, "sinh": np.sinh, "cosh": np.cosh}[fn](args[0])

    with np.errstate(all="ignore"):
        return ev(tree)


#: Where :func:`expansion_size` stops counting (its figures saturate there).
_SATURATED = 10 ** 18


def _multinomial(k: int, n: int) -> int:
    """Terms of ``(a_1 + ... + a_k)**n`` expanded: C(n + k - 1, k - 1), saturated."""
    if k <= 1 or n == 0:
        return 1
    if n == 1:
        return k
    log_terms = math.lgamma(n + k) - math.lgamma(n + 1) - math.lgamma(k)
    if log_terms > math.log(_SATURATED) + 1.0:
        return _SATURATED
    return min(_SATURATED, math.comb(n + k - 1, k - 1))


def _bits(v: float) -> int:
    """Bits of the rational number a float literal stands for (numerator and denominator
    of its shortest decimal form, as SymPy's ``nsimplify(v, rational=True)`` makes it)."""
    q = Fraction(repr(v))
    return q.numerator.bit_length() + q.denominator.bit_length()


def _constant(tree):
    """The value of a tree without names, as a float (inf on overflow, nan on a domain
    error), or None when it has names."""
    return None if names(tree) else float(evaluate(tree, {}))


def expansion_size(tree) -> tuple[int, int]:
    """An estimate, before anything is expanded, of the work of SymPy's ``expand`` on a
    tree: ``(terms, bits)``.

    ``terms`` sums, over every subexpression, the number of terms it expands to: a
    sum adds its operands' terms, a product multiplies them, ``a / b`` has the terms
    of ``a`` (``b`` is expanded on its own), ``a**n`` with a constant ``n`` (``3``,
    ``9**9``) has the C(|n| + k - 1, k - 1) terms of a k-term ``a`` to the n-th (in the
    denominator when ``n < 0``), other powers and function calls are one term over their
    expanded arguments.  ``bits`` bounds the size of the exact rational numbers on the
    way (SymPy computes ``9**9**9`` exactly): numbers as written (a name: 0), sums one
    bit more than their largest operand, products the sum, ``a**n`` |n| times ``a``'s
    plus the multinomial coefficients'.  Both saturate at 10**18.
    """
    def size(t):  # -> (terms of the expansion, work so far, bits)
        if isinstance(t, Num):
            return 1, 1, _bits(t.value)
        if isinstance(t, Name):
            return 1, 1, 0
        if isinstance(t, Neg):
            return size(t.operand)
        if isinstance(t, Call):
            parts = [size(a) for a in t.args]
            return 1, min(_SATURATED, 1 + sum(w for _, w, _ in parts)), max(b for _, _, b in parts)
        (ka, wa, ba), (kb, wb, bb) = size(t.left), size(t.right)
        work = wa + wb
        if t.op in "+-":
            terms, bits = ka + kb, max(ba, bb) + 1
        elif t.op == "*":
            terms, bits = ka * kb, ba + bb
        elif t.op == "/":
            terms, bits = ka, ba + bb
        else:
            n = _constant(t.right)
            if n is None:
                terms, bits = 1, ba + bb
            else:
                m = abs(n) if math.isfinite(n) else float(_SATURATED)
                m = _SATURATED if m >= _SATURATED else math.ceil(m)
                expanded = _multinomial(ka, m) if float(n).is_integer() else 1
                terms = expanded if n >= 0 else 1
                work += expanded
                bits = m * ba + math.ceil(m * math.log2(max(ka, 1))) + bb
        terms = min(terms, _SATURATED)
        return terms, min(_SATURATED, work + terms), min(bits, _SATURATED)

    _, work, bits = size(tree)
    return work, bits


def to_sympy(tree, symbols: dict, *, sinc_function: bool = False):
    """The tree as a SymPy expression (``symbols``: name -> SymPy symbol); SymPy must
    be installed.  Used for the optional symbolic check of a plant file, which bounds
    the tree's :func:`expansion_size` first (SymPy computes powers of numbers exactly
    while it builds the expression), and for the derived forms.  ``sinc(a)`` is
    ``sin(a)/a`` (what ``expand`` can cancel), or with ``sinc_function`` SymPy's
    ``sinc`` (finite at 0, as the printers compute it)."""
    import sympy as sp
    funcs = {"sin": sp.sin, "cos": sp.cos, "tan": sp.tan, "exp": sp.exp, "log": sp.log,
             "sqrt": sp.sqrt, "abs": sp.Abs, "sign": sp.sign, "tanh": sp.tanh,
             "atan": sp.atan, "atan2": sp.atan2, "sinh": sp.sinh, "cosh": sp.cosh,
             "min": sp.Min, "max": sp.Max,
             "sinc": sp.sinc if sinc_function else (lambda a: sp.sin(a) / a)}

    def cv(t):
        if isinstance(t, Num):
            v = t.value
            return sp.Integer(int(v)) if v.is_integer() else sp.nsimplify(v, rational=True)
        if isinstance(t, Name):
            return symbols[t.id]
        if isinstance(t, Neg):
            return -cv(t.operand)
        if isinstance(t, Bin):
            return _ARITHMETIC[t.op](cv(t.left), cv(t.right))
        return funcs[t.fn](*(cv(a) for a in t.args))

    return cv(tree)


def shown(value, limit: int = SHOWN_LENGTH) -> str:
    """:func:`tpsmc.runtime.errors.shown` at the length of plant-file messages."""
    return _shown(value, limit)


# ---------------------------------------------------------------------------
# trees made by tpsmc: printed as plant-file text, differentiated, from SymPy


def depth(tree) -> int:
    """The nesting depth of a tree (a name or a number: 0), as :func:`parse` counts it."""
    if isinstance(tree, (Num, Name)):
        return 0
    if isinstance(tree, Neg):
        return 1 + depth(tree.operand)
    if isinstance(tree, Bin):
        return 1 + max(depth(tree.left), depth(tree.right))
    return 1 + max((depth(a) for a in tree.args), default=0)


#: Binding strength of each node in the plant-file syntax (Python's): sums, products,
#: the unary minus, powers, atoms.
_PREC = {"+": 1, "-": 1, "*": 2, "/": 2, "**": 4}


def _prec(tree) -> int:
    if isinstance(tree, Bin):
        return _PREC[tree.op]
    if isinstance(tree, Neg):
        return 3
    return 5


def _number_text(v: float) -> str:
    if v.is_integer() and abs(v) < 1e15:
        return str(int(v))
    return repr(v)


def to_text(tree) -> str:
    """The tree as a plant-file expression, with the fewest parentheses that keep its
    operation order: :func:`parse` of the text gives the same tree (a number below 0
    is written ``-2``, which parses as ``Neg(Num(2.0))``: the same value)."""
    if isinstance(tree, Num):
        text = _number_text(abs(tree.value))
        return f"-{text}" if tree.value < 0 or (tree.value == 0 and math.copysign(1, tree.value) < 0) \
            else text
    if isinstance(tree, Name):
        return tree.id
    if isinstance(tree, Call):
        return f"{tree.fn}({', '.join(to_text(a) for a in tree.args)})"
    if isinstance(tree, Neg):
        inner = to_text(tree.operand)
        if _prec(tree.operand) < 4 or (isinstance(tree.operand, Num) and tree.operand.value < 0):
            inner = f"({inner})"
        return f"-{inner}"
    p = _PREC[tree.op]
    left, right = to_text(tree.left), to_text(tree.right)
    lp, rp = _prec(tree.left), _prec(tree.right)
    if isinstance(tree.left, Num) and tree.left.value < 0:
        lp = 3
    if isinstance(tree.right, Num) and tree.right.value < 0:
        rp = 3
    if lp < p or (tree.op == "**" and lp <= p):
        left = f"({left})"
    if rp < p or (rp == p and tree.op != "**"):
        right = f"({right})"
    space = " " if tree.op in "+-" else ""
    return f"{left}{space}{tree.op}{space}{right}"


def _is_num(t, v=None) -> bool:
    return isinstance(t, Num) and (v is None or t.value == v)


def _fold(op: str, a, b):
    """``a op b`` with numbers computed, zeros and ones dropped (``0*x`` is 0: the trees
    here are mathematics, of finite values)."""
    if _is_num(a) and _is_num(b):
        with np.errstate(all="ignore"):
            v = float(evaluate(Bin(op, a, b), {}))
        if math.isfinite(v):
            return Num(v) if v >= 0 else Neg(Num(-v))
    if op == "+":
        if _is_num(a, 0.0):
            return b
        if _is_num(b, 0.0):
            return a
        if isinstance(b, Neg):
            return _fold("-", a, b.operand)
    elif op == "-":
        if _is_num(b, 0.0):
            return a
        if _is_num(a, 0.0):
            return _negate(b)
        if isinstance(b, Neg):
            return _fold("+", a, b.operand)
    elif op == "*":
        if _is_num(a, 0.0) or _is_num(b, 0.0):
            return Num(0.0)
        if _is_num(a, 1.0):
            return b
        if _is_num(b, 1.0):
            return a
        if isinstance(a, Neg) or isinstance(b, Neg):
            a2 = a.operand if isinstance(a, Neg) else a
            b2 = b.operand if isinstance(b, Neg) else b
            prod = _fold("*", a2, b2)
            return prod if isinstance(a, Neg) == isinstance(b, Neg) else _negate(prod)
    elif op == "/":
        if _is_num(a, 0.0):
            return Num(0.0)
        if _is_num(b, 1.0):
            return a
        if isinstance(a, Neg):
            return _negate(_fold("/", a.operand, b))
    elif op == "**":
        if _is_num(b, 0.0):
            return Num(1.0)
        if _is_num(b, 1.0):
            return a
    return Bin(op, a, b)


def _negate(t):
    """``-t``, the minus on the first factor of a product (``-a*b``, the same value)."""
    if isinstance(t, Neg):
        return t.operand
    if _is_num(t, 0.0):
        return Num(0.0)
    if isinstance(t, Bin) and t.op in "*/":
        return Bin(t.op, _negate(t.left), t.right)
    return Neg(t)


def simplified(tree):
    """The tree with the operations on numbers computed and the zeros and ones dropped
    (``0*sin(t) + x1`` -> ``x1``, ``--x`` -> ``x``); the result has the same value
    wherever the tree is finite."""
    if isinstance(tree, (Num, Name)):
        return tree
    if isinstance(tree, Neg):
        inner = simplified(tree.operand)
        if _is_num(inner):
            return Num(0.0) if inner.value == 0 else Neg(inner)
        return _negate(inner)
    if isinstance(tree, Bin):
        return _fold(tree.op, simplified(tree.left), simplified(tree.right))
    args = tuple(simplified(a) for a in tree.args)
    if all(_is_num(a) for a in args):
        v = float(evaluate(Call(tree.fn, args), {}))
        if math.isfinite(v):
            return Num(v) if v >= 0 else Neg(Num(-v))
    return Call(tree.fn, args)


def derivative(tree, name: str):
    """d tree / d name, as a simplified tree (:func:`simplified`).

    ``abs`` has the derivative ``sign``, ``sign`` 0 (both almost everywhere); ``min``
    and ``max`` are written ``(a + b)/2 -+ |a - b|/2`` first; ``sinc'(a) = (cos(a) -
    sinc(a))/a`` (not finite at ``a = 0``).
    """
    def d(t):
        if isinstance(t, Num):
            return Num(0.0)
        if isinstance(t, Name):
            return Num(1.0 if t.id == name else 0.0)
        if name not in names(t):
            return Num(0.0)
        if isinstance(t, Neg):
            return _negate(d(t.operand))
        if isinstance(t, Bin):
            a, b = t.left, t.right
            if t.op in "+-":
                return _fold(t.op, d(a), d(b))
            if t.op == "*":
                return _fold("+", _fold("*", d(a), b), _fold("*", a, d(b)))
            if t.op == "/":
                return _fold("-", _fold("/", d(a), b),
                             _fold("/", _fold("*", a, d(b)), _fold("*", b, b)))
            if name not in names(b):  # a**c: c a**(c - 1) a'
                return _fold("*", _fold("*", b, _fold("**", a, _fold("-", b, Num(1.0)))), d(a))
            # a**b = exp(b log a)
            return _fold("*", t, _fold("+", _fold("*", d(b), Call("log", (a,))),
                                       _fold("/", _fold("*", b, d(a)), a)))
        fn, args = t.fn, t.args
        if fn in ("min", "max"):
            a, b = args
            half = Num(0.5)
            mean = _fold("*", half, _fold("+", a, b))
            spread = _fold("*", half, Call("abs", (_fold("-", a, b),)))
            return d(_fold("-" if fn == "min" else "+", mean, spread))
        if fn == "atan2":
            y, x = args
            return _fold("/", _fold("-", _fold("*", x, d(y)), _fold("*", y, d(x))),
                         _fold("+", _fold("*", x, x), _fold("*", y, y)))
        a = args[0]
        da = d(a)
        outer = {
            "sin": lambda: Call("cos", (a,)),
            "cos": lambda: _negate(Call("sin", (a,))),
            "tan": lambda: _fold("/", Num(1.0), _fold("**", Call("cos", (a,)), Num(2.0))),
            "exp": lambda: t,
            "log": lambda: _fold("/", Num(1.0), a),
            "sqrt": lambda: _fold("/", Num(0.5), t),
            "abs": lambda: Call("sign", (a,)),
            "sign": lambda: Num(0.0),
            "tanh": lambda: _fold("-", Num(1.0), _fold("**", t, Num(2.0))),
            "atan": lambda: _fold("/", Num(1.0), _fold("+", Num(1.0), _fold("**", a, Num(2.0)))),
            "sinh": lambda: Call("cosh", (a,)),
            "cosh": lambda: Call("sinh", (a,)),
            "sinc": lambda: _fold("/", _fold("-", Call("cos", (a,)), t), a),
        }[fn]()
        return _fold("*", outer, da)

    return simplified(d(tree))


def _negated_first(tree):
    """``-tree`` with the minus on the first factor of a product or quotient (``-a*b/c``
    rather than ``-(a*b/c)``: the same value)."""
    if isinstance(tree, Bin) and tree.op in "*/":
        return Bin(tree.op, _negated_first(tree.left), tree.right)
    if isinstance(tree, Num):
        return Neg(tree)
    return Neg(tree)


def from_sympy(expr, names_of: dict | None = None):
    """The SymPy expression ``expr`` as a tree of :class:`Num`, :class:`Name`,
    :class:`Neg`, :class:`Bin` and :class:`Call` nodes (the functions of
    :data:`FUNCTIONS`; ``sec``, ``csc``, ``cot`` as quotients, ``sqrt`` as itself,
    numbers and constants such as ``pi`` as doubles).

    Parameters
    ----------
    expr : sympy.Expr
    names_of : dict, optional
        SymPy symbol -> name in the tree (default: the symbol's name).

    Raises
    ------
    ExpressionError
        ``expr`` holds what the printers cannot write (a ``Piecewise``, an unevaluated
        integral, a function outside :data:`FUNCTIONS`, a complex or infinite number),
        or nests deeper than :data:`MAX_DEPTH`.
    """
    import sympy as sp
    names_of = names_of or {}
    funcs = {sp.sin: "sin", sp.cos: "cos", sp.tan: "tan", sp.exp: "exp", sp.log: "log",
             sp.Abs: "abs", sp.sign: "sign", sp.tanh: "tanh", sp.atan: "atan",
             sp.atan2: "atan2", sp.sinh: "sinh", sp.cosh: "cosh", sp.sinc: "sinc"}

    def number(v) -> object:
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise ExpressionError(f"{shown(str(v))} is not a real number") from None
        if not math.isfinite(f):
            raise ExpressionError(f"{shown(str(v))} is not a finite double")
        return Num(f) if f >= 0 else Neg(Num(-f))

    def product(factors):
        out = None
        for f in factors:
            out = f if out is None else Bin("*", out, f)
        return Num(1.0) if out is None else out

    def cv(e):
        if e.is_Number or e.is_NumberSymbol:
            return number(e)
        if e.is_Symbol:
            return Name(names_of.get(e, e.name))
        if e.is_Add:
            terms = e.as_ordered_terms()
            positive = [t for t in terms if not _negative(t)]
            if positive:  # a positive term first: 1 - x**2, not -x**2 + 1
                terms = [positive[0]] + [t for t in terms if t is not positive[0]]
            out = cv(terms[0])
            for term in terms[1:]:
                c, rest = term.as_coeff_Mul()
                if c.is_Number and c < 0:
                    out = Bin("-", out, cv(-term))
                else:
                    out = Bin("+", out, cv(term))
            return out
        if e.is_Mul:
            c, rest = e.as_coeff_Mul()
            if c.is_Number and c < 0:
                return _negated_first(cv(-e))
            num, den = [], []
            for f in sp.Mul.make_args(e):
                b, x = f.as_base_exp()
                if x.is_Number and x < 0:
                    den.append(cv(b if x == -1 else b ** (-x)))
                else:
                    num.append(cv(f))
            top = product(num)
            return top if not den else Bin("/", top, product(den))
        if e.is_Pow:
            b, x = e.as_base_exp()
            if x == sp.Rational(1, 2):
                return Call("sqrt", (cv(b),))
            if x.is_Number and x < 0:
                return Bin("/", Num(1.0), cv(b ** (-x)))
            if b == sp.E:
                return Call("exp", (cv(x),))
            return Bin("**", cv(b), cv(x))
        if isinstance(e, (sp.Min, sp.Max)):
            fn = "min" if isinstance(e, sp.Min) else "max"
            args = [cv(a) for a in e.args]
            out = args[0]
            for a in args[1:]:
                out = Call(fn, (out, a))
            return out
        if isinstance(e, sp.sec):
            return Bin("/", Num(1.0), Call("cos", (cv(e.args[0]),)))
        if isinstance(e, sp.csc):
            return Bin("/", Num(1.0), Call("sin", (cv(e.args[0]),)))
        if isinstance(e, sp.cot):
            a = cv(e.args[0])
            return Bin("/", Call("cos", (a,)), Call("sin", (a,)))
        fn = funcs.get(e.func)
        if fn is not None and len(e.args) == FUNCTIONS[fn]:
            return Call(fn, tuple(cv(a) for a in e.args))
        raise ExpressionError(f"{shown(str(e))} cannot be written as a plant-file expression "
                              f"(allowed: {_ALLOWED})")

    def _negative(term):
        c, _ = term.as_coeff_Mul()
        return bool(c.is_Number and c < 0)

    tree = cv(sp.sympify(expr))
    if depth(tree) > MAX_DEPTH:
        raise ExpressionError(f"{shown(str(expr))} nests operations more than {MAX_DEPTH} "
                              f"levels deep (plant_models.expressions.MAX_DEPTH)")
    return tree
