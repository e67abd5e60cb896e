"""Capture against the training budget: one line per agent family over its budgets (log axis), with the lines a
learner must reach (`reports.budgets` computes the rows)."""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import pandas as pd

from reports.style import controller_palette


def budget_figure(budgets: pd.DataFrame, lines: dict[str, float]):
    """Capture IQM and CI against training steps (log axis) per family; ``lines`` (name → capture) across."""
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    palette = controller_palette([*budgets["family"].unique(), *lines])
    for family, group in budgets.groupby("family", sort=False):
        colour = palette[family]
        ax.plot(group["steps"], group["capture_iqm"], "o-", color=colour, label=family)
        ax.fill_between(group["steps"], group["capture_ci_low"], group["capture_ci_high"], color=colour, alpha=0.15)
    for name, value in lines.items():
        if not math.isnan(value):
            ax.axhline(value, color=palette[name], linestyle="--", label=f"{name} ({value:.1f} %)")
    ax.set_xscale("log")
    ax.set_xlabel("training steps")
    ax.set_ylabel("capture IQM across days [%]")
    ax.set_title("Capture against the training budget (band: 95 % CI)")
    ax.legend(fontsize="small")
    fig.tight_layout()
    return fig
