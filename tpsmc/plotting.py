"""Plots of closed-loop runs in the paper's figure layout (matplotlib, Agg).

Computation modules never import this module.  Each scenario is drawn as one
PNG of four panels, in the order of the paper's two figures per controller:

* ``fig12``, ``fig34``: Fig N (a) states with the reference, (b) sigma;
  Fig N+1 (a) u, (b) k;
* ``fig56``: Fig 5 (a) states, (b) u; Fig 6 (a) sigma, (b) k.

Command line (regenerates ``docs/figures``)::

    python -m tpsmc.plotting docs/figures            # the paper's scenarios
    python -m tpsmc.plotting docs/figures fig34      # one
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_result", "scenario_png", "save_scenario_figure", "PANELS", "main"]

#: Panel order and captions per bundled scenario (the paper's figure layout).
PANELS = {
    "fig12": (("states", "Fig. 1(a) states, TPASMC"), ("sigma", "Fig. 1(b) sliding surface"),
              ("u", "Fig. 2(a) control input"), ("k", "Fig. 2(b) adaptive gain")),
    "fig34": (("states", "Fig. 3(a) states, TPAISMC"), ("sigma", "Fig. 3(b) sliding surface"),
              ("u", "Fig. 4(a) control input"), ("k", "Fig. 4(b) adaptive gain")),
    "fig56": (("states", "Fig. 5(a) states, sigma-adaptation"), ("u", "Fig. 5(b) control input"),
              ("sigma", "Fig. 6(a) sliding surface"), ("k", "Fig. 6(b) adaptive gain")),
}
_DEFAULT_PANELS = (("states", "states"), ("sigma", "sliding surface"),
                   ("u", "control input"), ("k", "adaptive gain"))
_COLORS = ("tab:blue", "tab:green", "tab:red", "tab:purple", "tab:orange", "tab:brown")


def _state_names(table) -> list[str]:
    return [c for c in table.dtype.names if re.fullmatch(r"x[0-9]+", c)]


def _state_label(name: str, unit: str, reference: bool = False) -> str:
    """The legend entry of a state: ``x1(t)`` / ``xd1(t)`` for the paper's names,
    ``angle(t) [rad]`` / ``angle_d(t) [rad]`` for a plant's own."""
    if re.fullmatch(r"x[0-9]+", name):
        text = f"xd{name[1:]}(t)" if reference else f"{name}(t)"
    else:
        text = f"{name}_d(t)" if reference else f"{name}(t)"
    return text if unit in ("", "1") else f"{text} [{unit}]"


def plot_result(result, *, name: str | None = None, title: str | None = None,
                reference: bool = True, states=None, units=None):
    """Draw one run in the paper's four-panel layout.

    Parameters
    ----------
    result : tpsmc.result.SimulationResult
    name : str, optional
        Scenario name choosing the panel order (:data:`PANELS`); default
        ``result.meta["scenario"]``.
    title : str, optional
        Figure title.
    reference : bool
        Draw ``xd`` (dashed) in the states panel when it is not identically 0.
    states, units : sequence of str, optional
        The plant's state names and units for the legend (default ``x1``, ``x2``, ...
        without units): ``angle(t) [rad]``.

    Returns
    -------
    matplotlib.figure.Figure
    """
    tab = result.table
    name = result.meta.get("scenario") if name is None else name
    panels = PANELS.get(name, _DEFAULT_PANELS)
    t = tab["time"]
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.4), sharex=True)
    for ax, (kind, caption) in zip(axes.ravel(), panels):
        if kind == "states":
            columns = _state_names(tab)
            names = list(states) if states is not None else columns
            unit_list = list(units) if units is not None else ["1"] * len(columns)
            for i, c in enumerate(columns):
                color = _COLORS[i % len(_COLORS)]
                ax.plot(t, tab[c], color=color, lw=1.2,
                        label=_state_label(names[i], unit_list[i]))
                xd = tab[f"xd{c[1:]}"]
                if reference and np.any(xd != 0.0):
                    ax.plot(t, xd, color=color, lw=1.0, ls="--",
                            label=_state_label(names[i], unit_list[i], reference=True))
            ax.legend(fontsize=7, ncol=2, loc="best")
            ax.set_ylabel("x(t)")
        elif kind in tab.dtype.names:
            ax.plot(t, tab[kind], color="tab:blue", lw=0.9)
            ax.set_ylabel({"sigma": "sigma(t)", "u": "u(t)", "k": "k(t)"}[kind])
        else:  # m > 1 inputs: one curve per input channel
            channels = [c for c in tab.dtype.names if re.fullmatch(rf"{kind}[0-9]+", c)]
            for j, c in enumerate(channels):
                ax.plot(t, tab[c], color=_COLORS[j % len(_COLORS)], lw=0.9,
                        label=f"{kind}_{c[len(kind):]}(t)")
            ax.legend(fontsize=7, ncol=2, loc="best")
            ax.set_ylabel({"sigma": "sigma(t)", "u": "u(t)", "k": "k(t)"}[kind])
            if kind == "k":
                ax.ticklabel_format(axis="y", useOffset=False)
        ax.set_title(caption, fontsize=9)
        ax.grid(True, lw=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("Time (s)")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def scenario_png(scenario, result, *, dpi: int = 80) -> bytes:
    """The figure of ``result`` (a run of ``scenario``) as PNG bytes."""
    from .output import png_bytes

    plant = scenario.plant
    what = scenario.title or plant.description
    fig = plot_result(result, name=scenario.name,
                      title=f"{scenario.name}: {what}" if what else scenario.name,
                      states=plant.state_names, units=plant.state_units)
    try:
        return png_bytes(fig, dpi=dpi)
    finally:
        plt.close(fig)


def save_scenario_figure(scenario, path, *, result=None, dpi: int = 80) -> Path:
    """Simulate ``scenario`` (unless ``result`` is given) and write its PNG to ``path``
    (by the rules of :mod:`tpsmc.output`: atomically, no link followed)."""
    from .output import write_file

    result = scenario.simulate() if result is None else result
    return write_file(Path(path), scenario_png(scenario, result, dpi=dpi))


def main(argv=None) -> int:
    """``python -m tpsmc.plotting OUTDIR [NAME ...]``: write ``OUTDIR/<name>.png``."""
    from .scenario import PAPER_SCENARIOS, load_scenario

    ap = argparse.ArgumentParser(prog="python -m tpsmc.plotting", description=main.__doc__)
    ap.add_argument("outdir")
    ap.add_argument("names", nargs="*", help="scenarios (default: the paper's, fig12 fig34 fig56)")
    ap.add_argument("--dpi", type=int, default=80)
    args = ap.parse_args(argv)
    for name in args.names or PAPER_SCENARIOS:
        path = save_scenario_figure(load_scenario(name), Path(args.outdir) / f"{name}.png",
                                    dpi=args.dpi)
        print(path)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
