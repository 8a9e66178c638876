"""Learning-curve plots: success against env steps with its 95 % band, one line per method."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

#: Characters per title line at the figure's width (titles wrap rather than run off the figure).
TITLE_WIDTH = 70


def set_wrapped_title(ax, title: str, width: int = TITLE_WIDTH) -> None:
    """The axes' title, wrapped onto as many lines as it needs to fit the figure."""
    ax.set_title("\n".join(textwrap.wrap(title, width)), fontsize=10)


def plot_curves(per_seed: dict[int, dict], labels: dict[str, str], title: str, path: Path) -> Path:
    """Success rate against env steps for each method in ``labels`` present in ``per_seed``
    (``{seed: {method: {"curve": [...]}}}``). Over several seeds: the IQM over seeds with its
    stratified-bootstrap 95 % band (rliable); one seed: its rate with the Wilson 95 % band of the
    evaluation episodes. BC alone is a dashed line at its level."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bc2rl.experiments.stats import iqm_curve, iqm_interval

    fig, ax = plt.subplots(figsize=(7, 4.4))
    seeds = sorted(per_seed)
    for method, label in labels.items():
        if not all(method in per_seed[s] for s in seeds):
            continue
        curves = [per_seed[s][method]["curve"] for s in seeds]
        if method == "bc":
            levels = [c[0]["success_rate"] for c in curves]
            level = iqm_interval(levels)["iqm"] if len(levels) > 1 else levels[0]
            ax.axhline(level, ls="--", color="grey", label=f"{label} ({level:.0%})")
            continue
        n = min(len(c) for c in curves)
        steps = np.array([r["env_steps"] for r in curves[0][:n]])
        vals = np.array([[r["success_rate"] for r in c[:n]] for c in curves])
        if len(seeds) == 1:
            mid = vals[0]
            low = np.array([r.get("success_low", r["success_rate"]) for r in curves[0][:n]])
            high = np.array([r.get("success_high", r["success_rate"]) for r in curves[0][:n]])
        else:
            mid, low, high = iqm_curve(vals)
        ax.plot(steps, mid, label=label)
        ax.fill_between(steps, low, high, alpha=0.2)
    ax.set_xlabel("env steps")
    ax.set_ylabel("success rate" + (" (IQM over seeds, 95 % band)" if len(seeds) > 1 else " (95 % band)"))
    ax.set_ylim(-0.02, 1.02)
    set_wrapped_title(ax, title)
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
