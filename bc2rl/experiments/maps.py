"""Success maps: where a policy succeeds, over a grid of the valve's parameters.

Each cell fixes one or two parameters (the valve's offsets, the handle's angle, the axle's
friction or damping, the valve's size) at the cell's values, and plays the same seeded episodes there (everything
else drawn as the variant draws it), so that cells differ only by their parameters. Cells run in
parallel processes; the CSV has one row per cell, and the PNG shows the success rate with the
variant's training ranges outlined.
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from bc2rl.envs import get_task, make_env
from bc2rl.envs.experts import make_expert
from bc2rl.envs.options import check_env_options
from bc2rl.envs.rollout import run_episodes, wilson_interval
from bc2rl.experiments.backends import run_jobs
from bc2rl.policy.evaluation import HELDOUT_SEED_BASE, predictor

#: Map parameters: name → (the env option the cell pins, unit, the env's default value). An option
#: ending in ``_range`` is pinned to (value, value); any other is set to the value.
PARAMETERS: dict[str, tuple[str, str, float]] = {
    "valve_x": ("valve_x_range", "m", 0.0),
    "valve_z": ("valve_z_range", "m", 0.0),
    "handle_angle": ("handle_angle_range", "rad", 0.0),
    "friction": ("valve_friction_range", "N·m", 0.002),
    "damping": ("valve_damping_range", "N·m·s/rad", 0.001),
    "size_scale": ("valve_scale", "×", 1.0),
    "handle_length": ("handle_length", "m", 0.04),
    "handle_radius": ("handle_radius", "m", 0.007),
    "axle_radius": ("axle_radius", "m", 0.012),
}
#: The MODEL argument that maps the task's scripted expert.
EXPERT = "expert"


class MapError(Exception):
    """A map that cannot be made as asked; the message says why and what to pass."""


@dataclass(frozen=True)
class Axis:
    """One map axis: a parameter swept over ``n`` values from ``lo`` to ``hi``."""

    param: str
    lo: float
    hi: float
    n: int

    @classmethod
    def parse(cls, text: str) -> "Axis":
        """``PARAM:LO:HI:N``, e.g. ``valve_x:-0.04:0.04:9``."""
        parts = text.split(":")
        if len(parts) != 4:
            raise MapError(f"axis {text!r} is not PARAM:LO:HI:N, e.g. valve_x:-0.04:0.04:9")
        param, lo, hi, n = parts
        if param not in PARAMETERS:
            raise MapError(f"unknown map parameter {param!r}: choose one of {', '.join(PARAMETERS)}")
        try:
            axis = cls(param, float(lo), float(hi), int(n))
        except ValueError:
            raise MapError(f"axis {text!r}: LO and HI must be numbers and N a whole number") from None
        if axis.n < 1 or (axis.n > 1 and axis.hi <= axis.lo):
            raise MapError(f"axis {text!r}: N must be at least 1, and HI above LO when N > 1")
        return axis

    def values(self) -> np.ndarray:
        return np.linspace(self.lo, self.hi, self.n) if self.n > 1 else np.array([self.lo])


def training_range(task: str, variant: str, param: str) -> tuple[float, float]:
    """The range the variant draws ``param`` from (a single value where it does not vary)."""
    key, _, default = PARAMETERS[param]
    r = get_task(task).env_kwargs(variant).get(key)
    if r is None:
        return default, default
    return (float(r[0]), float(r[1])) if key.endswith("_range") else (float(r), float(r))


def cell_kwargs(env_kwargs: dict, cell: dict[str, float]) -> dict:
    """The env options of one cell: the variant's, with each mapped parameter pinned to its value."""
    out = dict(env_kwargs)
    for param, value in cell.items():
        key = PARAMETERS[param][0]
        out[key] = (float(value), float(value)) if key.endswith("_range") else float(value)
    return out


_MODEL = None  # the model a worker process loaded (once per process)


def _load(model: str, task: str):
    """The :class:`~bc2rl.rl.models.LoadedModel` at ``model``, loaded once per process."""
    from bc2rl.rl.models import load_model

    global _MODEL
    if _MODEL is None:
        _MODEL = load_model(model, task)
    return _MODEL


def _run_cell(model: str, task: str, env_kwargs: dict, cell: dict[str, float], episodes: int, seed: int,
              deterministic: bool) -> dict:
    """One cell: ``episodes`` seeded episodes with the cell's parameters; its row of the CSV."""
    import torch as th

    env = make_env(task, **cell_kwargs(env_kwargs, cell))
    try:
        th.manual_seed(seed)
        if model == EXPERT:
            act: Callable = make_expert(env)
        else:
            loaded = _load(model, task)
            env = loaded.wrap(env)
            act = predictor(loaded.policy, deterministic)
        results = run_episodes(env, act, range(seed, seed + episodes))
    finally:
        env.close()
    k = sum(r.success for r in results)
    lo, hi = wilson_interval(k, episodes)
    return {**cell, "episodes": episodes, "successes": k, "success_rate": k / episodes, "ci_low": lo, "ci_high": hi}


def run_map(model: str, task: str, env_kwargs: dict, axes: list[Axis], episodes_per_cell: int,
            deterministic: bool = True, seed: int = HELDOUT_SEED_BASE, workers: int = 0,
            on_cell: Callable[[dict], None] | None = None, backend: str = "local",
            ray_address: str | None = None) -> list[dict]:
    """Every cell's row, in grid order (the first axis varies slowest); ``on_cell`` after each one.
    Each cell is one job (:mod:`bc2rl.experiments.backends`)."""
    if not 1 <= len(axes) <= 2 or len({a.param for a in axes}) != len(axes):
        raise MapError("pass one axis (--x) for a curve or two different ones (--x and --y) for a map")
    grid = np.meshgrid(*(a.values() for a in axes), indexing="ij")
    cells = [{a.param: float(g.flat[i]) for a, g in zip(axes, grid)} for i in range(grid[0].size)]
    for cell in cells:  # before any job: an axis past an option's limits (negative friction) fails them all
        try:
            check_env_options(task, cell_kwargs(env_kwargs, cell))
        except ValueError as e:
            raise MapError(f"the cell {cell} is beyond what the env accepts, narrow the axis ({e})") from None
    args = [(model, task, env_kwargs, cell, episodes_per_cell, seed, deterministic) for cell in cells]
    jobs = run_jobs(_run_cell, args, backend=backend, workers=workers or min(len(cells), os.cpu_count() or 1),
                    address=ray_address, on_done=(lambda job: on_cell(job.value)) if on_cell else None)
    return [job.value for job in jobs]


def write_csv(rows: list[dict], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def plot_map(rows: list[dict], axes: list[Axis], domain: list[tuple[float, float]], title: str, path: Path) -> None:
    """A heatmap (two axes) or a success curve with its 95 % band (one axis), training ranges outlined."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from bc2rl.experiments.plots import set_wrapped_title

    label = lambda a: f"{a.param} ({PARAMETERS[a.param][1]})"  # noqa: E731
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    if len(axes) == 1:
        (a,), (lo, hi) = axes, domain[0]
        x = [r[a.param] for r in rows]
        ax.plot(x, [r["success_rate"] for r in rows], marker="o")
        ax.fill_between(x, [r["ci_low"] for r in rows], [r["ci_high"] for r in rows], alpha=0.25, label="95 % interval")
        ax.axvspan(lo, hi, color="grey", alpha=0.15, label="training range")
        ax.set(xlabel=label(a), ylabel="success rate", ylim=(-0.02, 1.02))
        ax.legend(loc="lower left")
    else:
        ax_x, ax_y = axes
        rates = np.array([r["success_rate"] for r in rows]).reshape(ax_x.n, ax_y.n).T
        step = lambda a: (a.hi - a.lo) / (a.n - 1) if a.n > 1 else 1.0  # noqa: E731
        extent = (ax_x.lo - step(ax_x) / 2, ax_x.hi + step(ax_x) / 2, ax_y.lo - step(ax_y) / 2, ax_y.hi + step(ax_y) / 2)
        im = ax.imshow(rates, origin="lower", extent=extent, aspect="auto", vmin=0, vmax=1, cmap="viridis")
        fig.colorbar(im, ax=ax, label="success rate")
        (x0, x1), (y0, y1) = domain
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, edgecolor="white", linestyle="--", linewidth=1.5,
                               label="training range"))
        ax.set(xlabel=label(ax_x), ylabel=label(ax_y))
        ax.legend(loc="upper right", fontsize="small")
    set_wrapped_title(ax, title, width=60)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
