"""The figure of docs/mimo.md comparing the switching laws on the two-link arm (arm2).

    python studies/plot_mimo_laws.py docs/figures/arm2_laws.png

Runs the bundled scenario arm2 in the library three times: the TP-PDC alone (k0 = kbar = 0,
so u_as = 0), the componentwise law (29) with one adaptive gain per joint, and the
unit-vector law with the same constants; draws the joint angles, ||sigma|| and the torques.
"""

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tpsmc.scenario import load_scenario  # noqa: E402

VARIANTS = (
    ("TP-PDC alone (u_as = 0)", {"controller.k0": [0.0, 0.0], "controller.kbar": [0.0, 0.0]}),
    ("componentwise (29)", {}),
    ("unit vector", {"controller.switching": "unit_vector"}),
)


def main(out: str) -> None:
    base = load_scenario("arm2")
    design = base.design()
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.4), sharex=True)
    for label, overrides in VARIANTS:
        res = base.with_overrides(overrides).simulate(design=design)
        t = res["time"]
        sigma = np.linalg.norm(res.channel("sigma"), axis=1)
        axes[0, 0].plot(t, res["x1"], lw=1.0, label=label)
        axes[0, 1].plot(t, res["x2"], lw=1.0, label=label)
        axes[1, 0].semilogy(t, np.maximum(sigma, 1e-8), lw=0.8, label=label)
        axes[1, 1].plot(t, res["u1"], lw=0.8, label=f"tau1, {label}")
        print(f"{label}: |q(T)| = {np.hypot(res['x1'][-1], res['x2'][-1]):.3g} rad, "
              f"max||sigma|| after 1 s = {sigma[t >= 1.0].max():.3g}")
    for ax, title in zip(axes.ravel(), ("q1 (rad)", "q2 (rad)", "||sigma||",
                                        "tau1 (N m)")):
        ax.set_title(title, fontsize=9)
        ax.grid(True, lw=0.3)
    axes[0, 0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("Time (s)")
    fig.suptitle("arm2: payload and friction unknown, matched torque disturbances", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=80)


if __name__ == "__main__":
    main(sys.argv[1])
