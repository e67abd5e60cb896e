"""The compute figure: the wall time of every controller's decisions and the training wall time of the RL
agents."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import seaborn as sns
from matplotlib.figure import Figure

from benchmark.controller import trained_controller_names
from reports.style import controller_palette, ordered_controllers

MIN_TIME_S = 1e-7  # floor for log-scale time plots: a trivial controller's act() can measure as 0


def _time_unit(seconds: float) -> tuple[float, str]:
    """A readable unit for a duration: s below 2 min, min below 2 h, else h."""
    if seconds < 120.0:
        return 1.0, "s"
    return (60.0, "min") if seconds < 7200.0 else (3600.0, "h")


def compute_figure(trajectories: pd.DataFrame, training: pd.DataFrame | None = None) -> Figure | None:
    """Left: per-decision time of every controller (box + points, log scale). Right: RL training wall time."""
    if trajectories.empty:
        return None
    controllers = ordered_controllers(trajectories["controller"])
    palette = controller_palette(controllers)
    has_training = training is not None and not training.empty and "wall_time_s" in training
    ncols = 2 if has_training else 1
    height = max(3.2, 0.55 * len(controllers) + 1.6)
    fig, axes = plt.subplots(
        1,
        ncols,
        figsize=(12.5 if has_training else 9, height),
        layout="constrained",
        squeeze=False,
        gridspec_kw={"width_ratios": [2.2, 1] if has_training else [1]},
    )
    ax = axes[0, 0]
    data = trajectories[["controller", "solve_time_s"]].copy()
    data["decision time [s]"] = data["solve_time_s"].clip(lower=MIN_TIME_S)
    layout = {"y": "controller", "x": "decision time [s]", "hue": "controller", "order": controllers,
              "hue_order": controllers, "palette": palette, "ax": ax, "legend": False}
    sns.boxplot(data=data, showfliers=False, width=0.6, boxprops={"alpha": 0.55}, **layout)
    # A readable cloud: at most 600 points a controller (the box shows the full distribution). Seaborn draws the
    # jitter from NumPy's global generator: seeded, the same run gives the same figure.
    sample = pd.concat([g.sample(min(len(g), 600), random_state=0) for _, g in data.groupby("controller")])
    np.random.seed(0)  # noqa: NPY002 (seaborn reads the legacy global generator)
    sns.stripplot(data=sample, size=2.2, alpha=0.45, jitter=0.25, **layout)
    ax.set_xscale("log")
    ax.set_xlabel("wall time of one decision, act() [s] (log scale)")
    ax.set_ylabel("")
    rl = [c for c in controllers if c in trained_controller_names()]
    ax.set_title("decision time per 15-min step" + ("\n(RL agents: policy inference)" if rl else ""))
    if has_training:
        ax_t = axes[0, 1]
        t = training.dropna(subset=["wall_time_s"])
        agents = ordered_controllers(t["controller"])
        t_palette = controller_palette(set(controllers) | set(agents))
        means = t.groupby("controller")["wall_time_s"].mean().reindex(agents)
        divisor, unit = _time_unit(float(t["wall_time_s"].max()))
        ax_t.barh(
            agents, means.to_numpy() / divisor, color=[t_palette[a] for a in agents], alpha=0.6, height=0.6
        )
        for i, a in enumerate(agents):
            points = t.loc[t["controller"] == a, "wall_time_s"].to_numpy() / divisor
            ax_t.plot(points, np.full(points.size, i), "o", color="black", ms=4)
        ax_t.set_xlabel(f"training wall time [{unit}]\n(bar: mean, dots: seeds)")
        ax_t.set_title("training cost of the RL agents")
        ax_t.invert_yaxis()
    return fig
