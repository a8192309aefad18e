"""What every ``tpsmc`` command shares: the error type of bad input, the one way a
command prints an error (cut echoes), the argument parser, typed options, ``--set``
assignments and the option groups several commands take."""

from __future__ import annotations

import argparse
import json
import math
import re

from ..runtime.errors import TPSMCError, clipped, shown

__all__ = ["PROG", "CLIError", "error_message", "Parser", "int_option", "positive_float",
           "parse_assignment", "MAX_SET_DEPTH", "add_fmu_kind_options", "add_fmi_options",
           "add_limit_options", "settings_of"]

#: The name of the command line.
PROG = "tpsmc"


class CLIError(TPSMCError):
    """Bad command-line input (exit status 2)."""


#: A quoted echo (``repr`` of a string) of more than 200 characters in a message: a
#: message that echoes an input whole (tpsmc's own messages cut theirs to 60, paths to 120).
_LONG_QUOTED = re.compile(r"(?<![\w'])'(?:[^'\\\n]|\\.){201,}'(?!\w)")


def _cut_echoes(line: str) -> str:
    return _LONG_QUOTED.sub(lambda m: clipped(m.group(0), 120), line)


def error_message(prefix: str, exc: BaseException) -> str:
    """``prefix`` and the message of ``exc`` as the command lines print it: an OSError's
    file names cut (:func:`tpsmc.runtime.errors.shown`: the system's messages echo them whole),
    and, as a last bound where a message echoes an input whole, every quoted echo longer
    than 200 characters cut and every line cut beyond 1000 characters."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror and \
            type(exc).__str__ is OSError.__str__:
        text = f"{exc.strerror}: {shown(exc.filename, 120)}"
    else:
        text = str(exc)
    lines = f"{prefix}{text}".splitlines() or [""]
    return "\n".join(clipped(_cut_echoes(line), 1000) for line in lines)


class Parser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose messages cut the inputs they echo (argparse
    quotes the value it refuses whole)."""

    def error(self, message):
        super().error(clipped(_cut_echoes(message), 300))


def int_option(name: str, lo: int, hi: int):
    """An argparse ``type``: an integer ``lo <= v <= hi`` (the message names ``name``)."""
    def parse(text: str) -> int:
        try:
            v = int(text.strip()) if len(text) <= 30 else None
        except ValueError:
            v = None
        if v is None or not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{name} must be an integer >= {lo} and <= {hi}, "
                                             f"got {shown(text)}")
        return v
    return parse


def parse_assignment(text: str) -> tuple[str, object]:
    """``"name=value"`` -> ``(name, value)``; the value is a JSON literal or a plain string
    (a JSON value nested more than :data:`MAX_SET_DEPTH` deep is refused)."""
    if "=" not in text:
        raise CLIError(f"--set expects name=value, got {shown(text)}")
    name, raw = text.split("=", 1)
    name, raw = name.strip(), raw.strip()
    if not name:
        raise CLIError(f"--set expects name=value, got {shown(text)}")
    depth = _nesting(raw)
    if depth > MAX_SET_DEPTH:
        raise CLIError(f"--set {clipped(name)}: the value nests arrays or objects {depth} deep, "
                       f"more than the {MAX_SET_DEPTH} levels a value may have")
    try:
        value = json.loads(raw)
    except (ValueError, RecursionError):
        value = raw
    return name, value


#: Deepest nesting of a ``--set`` JSON value (a vector or matrix needs 2).
MAX_SET_DEPTH = 8


def _nesting(raw: str) -> int:
    """How deep the brackets of ``raw`` nest (outside strings; an upper bound of the
    JSON value's depth), counted without parsing."""
    depth = deepest = 0
    in_string = escaped = False
    for ch in raw:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def positive_float(text: str, name: str) -> float:
    """An argparse value: a finite number > 0 (the message names ``name``)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise argparse.ArgumentTypeError(f"{name} must be a finite number > 0, got {text!r}")
    return v


def add_fmu_kind_options(ap: argparse.ArgumentParser) -> None:
    """``--native`` / ``--pythonfmu`` (dest ``fmu_kind``: "native", "pythonfmu" or "auto")."""
    kind = ap.add_mutually_exclusive_group()
    kind.add_argument("--native", dest="fmu_kind", action="store_const", const="native",
                      default="auto",
                      help="native FMUs compiled from C (error if no C compiler); default: "
                           "native when a C compiler is available, else PythonFMU")
    kind.add_argument("--pythonfmu", dest="fmu_kind", action="store_const", const="pythonfmu",
                      help="PythonFMU units (need Python and numpy in the host)")


def add_fmi_options(ap: argparse.ArgumentParser) -> None:
    """``--fmi-version {2,3}`` (dest ``fmi_version``), ``--fmi3-arrays`` (dest
    ``fmi3_arrays``) and ``--platforms`` (dest ``platforms``)."""
    from ..export.toolchain import PLATFORMS
    ap.add_argument("--fmi-version", type=int, choices=(2, 3), default=2,
                    help="FMI version of the FMUs (default 2; 3 is native only)")
    ap.add_argument("--fmi3-arrays", action="store_true",
                    help="FMI 3.0: declare x, xd, C, K, ... as array variables (default: "
                         "every variable a scalar named as in FMI 2.0, x[1], K[2,3], which "
                         "every FMI 3.0 host reads)")
    ap.add_argument("--platforms", metavar="LIST", default=None,
                    help=f"native binaries for: host (default), all, or a comma-separated "
                         f"list of {', '.join(PLATFORMS)} (other than the host: needs "
                         f"pip install ziglang)")


def add_limit_options(ap) -> None:
    """``--max-steps N`` and ``--max-grid-points N`` of an argparse parser (dest
    ``max_steps``, ``max_grid_points``; default: the scenario's, else
    :data:`tpsmc.result.MAX_STEPS` and :data:`tpsmc.design.tp.MAX_GRID_POINTS`)."""
    from ..design.tp import MAX_GRID_POINTS as points
    from ..result import MAX_STEPS as steps

    def count(text):
        import argparse
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
        if v < 1:
            raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
        return v

    ap.add_argument("--max-steps", type=count, metavar="N",
                    help=f"most communication steps of a run (default: the scenario's "
                         f"max_steps, else {steps}); a bound on the work, checked first")
    ap.add_argument("--max-grid-points", type=count, metavar="N",
                    help=f"most grid points of the TP transformation (default: the scenario's "
                         f"[tp] max_grid_points, else {points}); checked before sampling")


def settings_of(args) -> dict:
    """The ``settings`` of :func:`tpsmc.scenario.load_scenario` from parsed options
    (``--stop-time``, ``--step`` where the command has them, and those of
    :func:`add_limit_options`)."""
    from ..scenario import SETTINGS
    return {k: getattr(args, k, None) for k in SETTINGS}
