"""The reproduction report: the paper's visible ranges (docs/method.md, section 5) beside our runs.

``python -m tpsmc.report`` runs every bundled scenario and prints the tables of
``docs/reproduction.md``; ``--update PATH`` rewrites the measured block of that
file in place.  The figures are :func:`tpsmc.runtime.metrics.figure_metrics`.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from .runtime.metrics import figure_metrics
from .scenario import PAPER_SCENARIOS, ScenarioError, load_scenario

__all__ = ["PAPER_RANGES", "report_markdown", "update_report", "main"]


#: What docs/method.md, section 5 says each figure shows (the reproduction target).
PAPER_RANGES = {
    "fig12": {
        "sigma0": "-7.35 exactly", "max_abs_sigma": "7.35 (reaching phase), then about 0",
        "u": "about [-6, 3]", "k0": "5", "k_end": "about 15",
        "settling_time": "a few s (sigma about 0, then tracking)",
        "final_error": "about 0 (tracks xd)", "x": "-",
    },
    "fig34": {
        "sigma0": "0", "max_abs_sigma": "< 0.1", "u": "abs(u) about 0.5 or less",
        "k0": "2", "k_end": "about 2.016, still growing",
        "settling_time": "about 4 s (x3 from -0.35 to 0)", "final_error": "about 0",
        "x": "[-0.35, 0.1]",
    },
    "fig56": {
        "sigma0": "0", "max_abs_sigma": "about 0.2 or less", "u": "abs(u) about 0.5 or less",
        "k0": "0.5", "k_end": "bounded in [0.5, about 0.64]",
        "settling_time": "about 4 s (as Figs 3-4)", "final_error": "about 0",
        "x": "[-0.35, 0.1]",
    },
}


def _fmt(v, digits=4) -> str:
    if isinstance(v, float) and math.isnan(v):
        return "never"
    return f"{v:.{digits}g}"


def report_markdown(names=None, results: dict | None = None) -> str:
    """Markdown table: the paper's ranges beside the measured values, one block per scenario.

    Parameters
    ----------
    names : list of str, optional
        Bundled scenario names (default: the paper's, :data:`tpsmc.scenario.PAPER_SCENARIOS`).
    results : dict of name -> SimulationResult, optional
        Precomputed runs (default: fresh runs).
    """
    names = list(PAPER_SCENARIOS) if names is None else list(names)
    out = []
    for name in names:
        sc = load_scenario(name)
        res = (results or {}).get(name) or sc.simulate()
        m = figure_metrics(res)
        paper = PAPER_RANGES.get(name, {})
        rows = [
            ("sigma(0)", paper.get("sigma0", "-"), _fmt(m["sigma0"], 6)),
            ("max abs(sigma)", paper.get("max_abs_sigma", "-"),
             f"{_fmt(m['max_abs_sigma'])} (after settling: {_fmt(m['max_abs_sigma_after'])})"),
            ("u range", paper.get("u", "-"), f"[{_fmt(m['u_min'])}, {_fmt(m['u_max'])}]"),
            ("x range", paper.get("x", "-"), f"[{_fmt(m['x_min'])}, {_fmt(m['x_max'])}]"),
            ("k(0)", paper.get("k0", "-"), _fmt(m["k0"], 6)),
            (f"k({_fmt(m['t_end'])})", paper.get("k_end", "-"),
             f"{_fmt(m['k_end'], 6)} (max {_fmt(m['k_max'], 6)})"),
            ("settling time (s)", paper.get("settling_time", "-"), _fmt(m["settling_time"])),
            ("final abs(x - xd)", paper.get("final_error", "-"), _fmt(m["final_error"], 3)),
        ]
        out.append(f"### {name}: {sc.title}\n")
        out.append(f"kbar = {sc.smc.kbar:g}, h = {sc.step:g} s, seed = "
                   f"{getattr(sc.plant_params, 'w_seed', '-')}, "
                   f"PDC gains K = {np.round(sc.design().pdc.K.reshape(-1, sc.plant.n_states), 4).tolist()}\n")
        out.append("| quantity | paper (docs/method.md, section 5) | measured |")
        out.append("|---|---|---|")
        out += [f"| {a} | {b} | {c} |" for a, b, c in rows]
        out.append("")
    return "\n".join(out)


_BEGIN = "<!-- BEGIN measured (python -m tpsmc.report --update docs/reproduction.md) -->"
_END = "<!-- END measured -->"


def update_report(path, text: str) -> None:
    """Replace the measured block of the markdown file ``path`` with ``text``.

    The block lies between the marker lines ``<!-- BEGIN measured ... -->``
    and ``<!-- END measured -->``; everything else is kept.
    """
    path = Path(path)
    doc = path.read_text(encoding="utf-8")
    if _BEGIN not in doc or _END not in doc:
        raise ScenarioError(f"{path} has no block between {_BEGIN!r} and {_END!r}")
    head, rest = doc.split(_BEGIN, 1)
    _, tail = rest.split(_END, 1)
    path.write_text(f"{head}{_BEGIN}\n\n{text.rstrip()}\n\n{_END}{tail}", encoding="utf-8")


def main(argv=None) -> int:
    """``python -m tpsmc.report [--update PATH]``: run every bundled scenario and print
    the reproduction tables, or replace the measured block of PATH with them."""
    ap = argparse.ArgumentParser(prog="python -m tpsmc.report", description=main.__doc__)
    ap.add_argument("--update", metavar="PATH",
                    help="replace the measured block of PATH (docs/reproduction.md) in place")
    args = ap.parse_args(argv)
    text = report_markdown()
    if args.update:
        try:
            update_report(args.update, text)
        except ScenarioError as exc:
            print(f"python -m tpsmc.report: error: {exc}", file=sys.stderr)
            return 2
    else:
        print(text)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
