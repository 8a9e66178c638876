"""Statistics across seeds, with rliable (Agarwal et al., 2021): the interquartile mean (IQM) with
stratified-bootstrap 95 % intervals, and the probability of improvement of one method over another.

Every bootstrap uses a fixed random state, so the same runs always give the same intervals (a test
checks it).
"""

from __future__ import annotations

import warnings
from contextlib import contextmanager

import numpy as np

#: Bootstrap replications and the random state of every interval here.
BOOTSTRAP_REPS = 2_000
BOOTSTRAP_SEED = 0


def _state() -> np.random.RandomState:
    return np.random.RandomState(BOOTSTRAP_SEED)


@contextmanager
def _quiet():
    """Repeatable and quiet: rliable's stratified bootstrap draws from numpy's global generator
    whatever random state it is given, so that is seeded here (and restored after); and rliable
    hands arch a RandomState, which arch now announces it will stop taking."""
    saved = np.random.get_state()
    np.random.seed(BOOTSTRAP_SEED)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="random_state is deprecated", category=FutureWarning)
            yield
    finally:
        np.random.set_state(saved)


def iqm_interval(scores: list[float] | np.ndarray) -> dict:
    """IQM of per-seed scores with its stratified-bootstrap 95 % interval."""
    from rliable import library as rly
    from rliable import metrics

    x = np.asarray(scores, dtype=float).reshape(-1, 1)  # (runs, tasks = 1)
    with _quiet():
        point, ci = rly.get_interval_estimates({"m": x}, lambda s: np.array([metrics.aggregate_iqm(s)]),
                                               reps=BOOTSTRAP_REPS, random_state=_state())
    return {"iqm": float(point["m"][0]), "ci95": [float(ci["m"][0, 0]), float(ci["m"][1, 0])]}


def probability_of_improvement(x: list[float] | np.ndarray, y: list[float] | np.ndarray) -> dict:
    """P(X > Y) over seeds (Mann-Whitney), with its stratified-bootstrap 95 % interval."""
    from rliable import library as rly
    from rliable import metrics

    pair = (np.asarray(x, dtype=float).reshape(-1, 1), np.asarray(y, dtype=float).reshape(-1, 1))
    with _quiet():
        point, ci = rly.get_interval_estimates({"x,y": pair}, metrics.probability_of_improvement,
                                               reps=BOOTSTRAP_REPS, random_state=_state())
    return {"probability": float(np.asarray(point["x,y"]).reshape(-1)[0]),
            "ci95": [float(v) for v in np.asarray(ci["x,y"]).reshape(-1)[:2]]}


def iqm_curve(values: np.ndarray, reps: int = 500) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IQM over seeds at every curve point of ``values`` (seeds × points), with 95 % bands."""
    from rliable import library as rly
    from rliable import metrics

    x = np.asarray(values, dtype=float)[:, None, :]  # (runs, tasks = 1, points)
    with _quiet():
        point, ci = rly.get_interval_estimates(
            {"m": x}, lambda s: np.array([metrics.aggregate_iqm(s[..., i]) for i in range(s.shape[-1])]),
            reps=reps, random_state=_state())
    return point["m"], ci["m"][0], ci["m"][1]
