"""Plots of a study's results (matplotlib, Agg; no pyplot state).

* a 2-D grid: a heat map of the objective over the two parameters (cells of
  runs that failed or diverged are grey and marked F / D);
* one parameter: the objective against it;
* otherwise: the objective against each parameter (scatter, coloured by
  status) and a histogram of the objective over the ok runs.

The computation modules never import this one.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = ["plot_study", "heatmap_figure", "scatter_figure", "histogram_figure"]

_STATUS_COLORS = {"ok": "tab:blue", "failed": "tab:red", "diverged": "tab:orange"}


def _figure(**kw):
    from matplotlib.figure import Figure

    return Figure(**kw)


def _values(result, name):
    """``name`` of every run (nan where the run is not ok), read once as an array."""
    z = result.array(name).copy()
    z[result.array("status") != "ok"] = math.nan
    return z


def _fmt(v) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def heatmap_figure(result, metric: str | None = None):
    """Heat map of ``metric`` (default the objective) over a 2-D grid study."""
    study = result.study
    if not study.is_2d_grid():
        raise ValueError("a heat map needs a 2-D grid study (method 'grid', two parameters)")
    metric = metric or study.objective
    py, px = study.parameters  # grid order: the last parameter varies fastest -> columns
    ys, xs = py.axis(), px.axis()
    z = _values(result, metric).reshape(len(ys), len(xs))
    status = result.array("status").reshape(len(ys), len(xs))
    fig = _figure(figsize=(1.2 + 0.75 * max(len(xs), 4), 1.0 + 0.55 * max(len(ys), 4)),
                  layout="constrained")
    ax = fig.add_subplot()
    masked = np.ma.masked_invalid(z)
    import matplotlib

    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="0.85")
    im = ax.imshow(masked, origin="lower", aspect="auto", cmap=cmap)
    fig.colorbar(im, ax=ax, label=metric)
    ax.set_xticks(range(len(xs)), [_fmt(v) for v in xs], rotation=45, ha="right")
    ax.set_yticks(range(len(ys)), [_fmt(v) for v in ys])
    ax.set_xlabel(px.name)
    ax.set_ylabel(py.name)
    finite = z[np.isfinite(z)]
    mid = 0.5 * (finite.min() + finite.max()) if finite.size else 0.0
    for (i, j), s in np.ndenumerate(status):
        if s != "ok":
            ax.text(j, i, "F" if s == "failed" else "D", ha="center", va="center", color="k")
        elif len(xs) * len(ys) <= 100:
            ax.text(j, i, f"{z[i, j]:.3g}", ha="center", va="center", fontsize=7,
                    color="w" if z[i, j] < mid else "k")
    ax.set_title(f"{study.name}: {metric}")
    return fig


def scatter_figure(result, metric: str | None = None):
    """``metric`` against each varied parameter, coloured by status.

    Runs that failed or diverged have no metric value; they are drawn at the
    bottom of each panel.
    """
    study = result.study
    metric = metric or study.objective
    names = study.parameter_names
    ncols = min(3, len(names))
    nrows = math.ceil(len(names) / ncols)
    fig = _figure(figsize=(4.0 * ncols, 3.2 * nrows), layout="constrained")
    z = _values(result, metric)
    finite = z[np.isfinite(z)]
    floor = finite.min() if finite.size else 0.0
    status = result.array("status")
    for k, name in enumerate(names):
        ax = fig.add_subplot(nrows, ncols, k + 1)
        x = result.array(name)
        for s, color in _STATUS_COLORS.items():
            sel = status == s
            if not sel.any():
                continue
            y = z[sel] if s == "ok" else np.full(sel.sum(), floor)
            ax.scatter(x[sel], y, s=12, color=color, label=f"{s} ({sel.sum()})",
                       marker="o" if s == "ok" else "x")
        ax.set_xlabel(name)
        ax.set_ylabel(metric)
        if k == 0:
            ax.legend(fontsize=7)
    fig.suptitle(f"{study.name}: {metric} per run")
    return fig


def histogram_figure(result, metric: str | None = None):
    """Histogram of ``metric`` over the ok runs."""
    metric = metric or result.study.objective
    z = _values(result, metric)
    z = z[np.isfinite(z)]
    fig = _figure(figsize=(5.0, 3.5), layout="constrained")
    ax = fig.add_subplot()
    if z.size:
        ax.hist(z, bins=max(5, min(40, int(math.sqrt(z.size)) * 2)), color="tab:blue")
    c = result.counts()
    ax.set_xlabel(metric)
    ax.set_ylabel("runs")
    ax.set_title(f"{result.study.name}: {c['ok']} ok, {c['failed']} failed, "
                 f"{c['diverged']} diverged")
    return fig


def plot_study(result, out_dir, metrics=None) -> list[Path]:
    """Write the plots of ``result`` (see the module docstring) as PNG files.

    Parameters
    ----------
    result : tpsmc.sweep.StudyResult
    out_dir : path or tpsmc.output.OutputFolder
        Created if needed; written by the rules of :mod:`tpsmc.output` (no link inside
        it followed).
    metrics : list of str, optional
        Metrics to plot (default: the study's objective, and
        ``sliding_fraction`` if it is not the objective).

    Returns
    -------
    list of Path
    """
    from ..output import OutputFolder, png_bytes

    if not isinstance(out_dir, OutputFolder):
        with OutputFolder(out_dir) as folder:
            return plot_study(result, folder, metrics)
    study = result.study
    if metrics is None:
        metrics = [study.objective] + (["sliding_fraction"]
                                       if study.objective != "sliding_fraction" else [])
    paths = []
    for metric in metrics:
        if study.is_2d_grid():
            figs = [("heatmap", heatmap_figure(result, metric))]
        elif len(study.parameters) == 1:
            figs = [("scatter", scatter_figure(result, metric))]
        else:
            figs = [("scatter", scatter_figure(result, metric)),
                    ("hist", histogram_figure(result, metric))]
        for kind, fig in figs:
            paths.append(out_dir.write_bytes(f"{kind}_{metric}.png", png_bytes(fig, dpi=110)))
    return paths
