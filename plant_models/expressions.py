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


def to_sympy(tree, symbols: dict):
    """The tree as a SymPy expression (``symbols``: name -> SymPy symbol); SymPy must
    be installed.  Used only for the optional symbolic check of a plant file, which
    bounds the tree's :func:`expansion_size` first (SymPy computes powers of numbers
    exactly while it builds the expression)."""
    import sympy as sp
    funcs = {"sin": sp.sin, "cos": sp.cos, "tan": sp.tan, "exp": sp.exp, "log": sp.log,
             "sqrt": sp.sqrt, "abs": sp.Abs, "sign": sp.sign, "tanh": sp.tanh,
             "atan": sp.atan, "atan2": sp.atan2, "sinh": sp.sinh, "cosh": sp.cosh,
             "min": sp.Min, "max": sp.Max, "sinc": lambda a: sp.sin(a) / a}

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
