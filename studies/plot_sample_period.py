"""The figure of studies/sample_period.toml: fig34's TPAISMC sampled at 1, 2, 5, 10 ms.

    tpsmc sweep studies/sample_period.toml --out sweeps/sample_period
    python studies/plot_sample_period.py sweeps/sample_period docs/figures/sample_period.png

Reads the study's ``results.csv`` and ``records/run_*.csv`` (its ``[record]`` table) and
draws sigma and u over a window of 0.2 s in the sliding phase (u as the held steps it is)
and x3 over the whole run, one line per sample period (the slowest drawn first), with
each run's ``max_abs_sigma`` and ``sliding_fraction`` in the legend.
"""

import csv
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def main(study_dir: str, out: str) -> None:
    study = Path(study_dir)
    with open(study / "results.csv", newline="", encoding="utf-8") as f:
        runs = [r for r in csv.DictReader(f) if r["status"] == "ok"]
    runs.sort(key=lambda r: -float(r["controller.sample_period"]))
    fig, axes = plt.subplots(3, 1, figsize=(8, 8.5))
    lo, hi = 5.0, 5.2
    for run in runs:
        rec = np.genfromtxt(study / "records" / f"run_{int(run['index']):07d}.csv",
                            delimiter=",", names=True)
        ts = float(run["controller.sample_period"])
        label = (f"Ts = {ts * 1e3:g} ms: max|sigma| = {float(run['max_abs_sigma']):.2g}, "
                 f"sliding {float(run['sliding_fraction']):.0%}")
        win = (rec["time"] >= lo) & (rec["time"] <= hi)
        axes[0].plot(rec["time"][win], rec["sigma"][win], lw=0.9, label=label)
        axes[1].step(rec["time"][win], rec["u"][win], where="post", lw=0.9)
        axes[2].plot(rec["time"], rec["x3"], lw=0.8)
    for ax, col in zip(axes, ("sigma", "u (held)", "x3")):
        ax.set_ylabel(col)
        ax.grid(alpha=0.3)
    for band in (0.005, -0.005):
        axes[0].axhline(band, color="k", lw=0.5, ls="--")
    axes[0].legend(fontsize=8, loc="upper right", ncol=1)
    axes[0].set_title(f"TPAISMC (fig34), its own sample period Ts, h = 1 ms: "
                      f"t in [{lo:g}, {hi:g}] s (sigma, u), whole run (x3)", fontsize=10)
    axes[2].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: python studies/plot_sample_period.py STUDY_DIR OUT.png")
    main(sys.argv[1], sys.argv[2])
