"""Draw docs/images/particles.png, the picture of SAP's action particles on the docs' front page.

Usage: ``python docs/images/particles.py`` (needs matplotlib, which the ``benchmarks`` extra installs). It is an
illustration of the method on a made-up Q, not a measurement.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle, FancyArrowPatch

OUT = Path(__file__).with_suffix(".png")
PEAK = np.array([0.45, 0.5])


def q_value(a0: np.ndarray, a1: np.ndarray) -> np.ndarray:
    """A made-up Q(s, .) for one state s over a 2-D action box: one smooth hill."""
    return -((a0 - PEAK[0]) ** 2) / 0.5 - (a1 - PEAK[1]) ** 2 / 0.3


def main() -> None:
    """Draw the figure and write it next to this script."""
    grid = np.linspace(-1, 1, 200)
    a0, a1 = np.meshgrid(grid, grid)
    means = np.array([[-0.05, 0.1], [0.75, -0.15], [-0.55, 0.55], [-0.6, -0.6], [-0.5, -0.68], [0.5, -0.75]])
    stds = np.array([0.13, 0.1, 0.11, 0.09, 0.09, 0.08])
    alpha = 0.3
    q = q_value(means[:, 0], means[:, 1])
    pi = np.exp((q - q.max()) / alpha)
    pi /= pi.sum()

    fig, ax = plt.subplots(figsize=(8.4, 4.2))
    ax.contour(a0, a1, q_value(a0, a1), levels=8, colors="#8fb3d9", linewidths=0.8, linestyles="solid")
    ax.text(*PEAK, "high Q(s, a)", color="#4a78a8", ha="center", va="center", fontsize=9)
    for i, (mean, std) in enumerate(zip(means, stds, strict=True)):
        ax.add_patch(Circle(mean, std, fill=False, ls="--", color="#c0392b", lw=0.9))
        ax.plot(*mean, "o", color="#c0392b", markersize=3 + 12 * np.sqrt(pi[i]))
    # The particle step: the means climb Q, each by its weight pi(a_i | s) (eq. 7); three are drawn.
    for i in (0, 1, 2):
        step = PEAK - means[i]
        end = means[i] + 0.35 * step / np.linalg.norm(step)
        ax.add_patch(FancyArrowPatch(means[i], end, arrowstyle="-|>", mutation_scale=10, color="#333"))
    # A crowded pair: one of the two means is redrawn uniformly in the box (eq. 9).
    ax.plot(*means[4], "x", color="#333", markersize=9, mew=1.5)
    redrawn = np.array([0.85, 0.75])
    ax.add_patch(
        FancyArrowPatch(
            means[4], redrawn, arrowstyle="-|>", mutation_scale=10, color="#333", ls="--", connectionstyle="arc3,rad=-0.3"
        )
    )
    ax.plot(*redrawn, "o", mfc="none", color="#c0392b", markersize=6)
    ax.text(-0.48, -0.9, "closer than d_min: redrawn (eq. 9)", fontsize=8)
    ax.set(xlim=(-1, 1), ylim=(-1, 1), aspect="equal", xticks=[-1, 0, 1], yticks=[-1, 0, 1])
    ax.set_xlabel("action dimension 1 (the box is [-1, 1]^D)")
    ax.set_ylabel("action dimension 2")
    fig.text(
        0.53,
        0.5,
        "N particles $a_i = \\mu_i + \\sigma_i \\epsilon_i$, shared by every state.\n\n"
        "Dot size: the policy $\\pi(a_i | s) = \\mathrm{softmax}_i(Q(s, a_i) / \\alpha)$.\n"
        "Dashed circle: the std $\\sigma_i$ (at most sigma_max).\n\n"
        "Arrows: every c gradient steps the means climb\n"
        "$E_s[\\pi(a_i | s) \\nabla_a Q(s, a_i)]$ (eq. 7, 8)\n"
        "and are projected back into the box.\n\n"
        "Critic: $y = r + \\gamma \\alpha \\log \\sum_i \\exp(Q'(s', a_i) / \\alpha)$.",
        fontsize=8.5,
        va="center",
    )
    fig.subplots_adjust(left=0.08, right=0.5, bottom=0.12, top=0.97)
    fig.savefig(OUT, dpi=110, bbox_inches="tight")
    print(OUT)


if __name__ == "__main__":
    main()
