"""Policies that observe the valve through a camera: the same policy with the valve's angle from the
physics (an encoder's reading) and from the simulated camera (``valve_camera``: rendered markers, a
webcam's blur, noise and JPEG, the last good reading held over a missed frame).

    python benchmarks/camera_policies.py --tasks push-valve turn-valve reach-turn-valve --episodes 200

The policies are the reality-gap benchmark's (``benchmarks/reality_gap.py``: BC from 20 expert
demonstrations, BC→PPO on the shaped reward, ``finetune``'s sparse default; trained there where missing,
into the same folders), all trained with the exact angle. Each is evaluated on the same held-out seeds
(from 1,000,000) both ways; the difference is paired episode by episode (bootstrap interval, McNemar's
test). Rendered images, not a real webcam's: docs/REAL.md, "A camera for the valve". Writes its table
into docs/results/reality-gap.md. Target: within 3 points of the encoder's success on every task and policy.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from late_gap import paired
from reality_gap import LABELS, RECIPES, train
from report import REPO, machine, rerun_command, write_section

DOC = REPO / "docs" / "results" / "reality-gap.md"
#: The most the camera may cost a policy, in success-rate points.
WITHIN = 3.0


def outcomes(path: Path, task: str, camera: bool, episodes: int, cache: Path) -> tuple[np.ndarray, float]:
    """(success per held-out episode, seconds) of the policy at ``path``, with or without the camera, cached."""
    if cache.exists():
        got = np.load(cache)
        return got[:-1], float(got[-1])
    from bc2rl.policy.evaluation import evaluate
    from bc2rl.rl.models import load_model

    m = load_model(path, task)
    kwargs = {**m.env_kwargs, **({"valve_camera": True} if camera else {})}
    t0 = time.perf_counter()
    r = evaluate(m.policy, m.task, kwargs, episodes, modes=("deterministic",), per_episode=True)["deterministic"]
    seconds = time.perf_counter() - t0
    got = np.array(r["successes"], dtype=float)
    cache.parent.mkdir(parents=True, exist_ok=True)
    np.save(cache, np.r_[got, seconds])
    return got, seconds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tasks", nargs="+", default=["push-valve", "turn-valve", "reach-turn-valve"])
    ap.add_argument("--recipes", nargs="+", default=list(RECIPES), choices=RECIPES)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--models", default="runs/reality_gap", help="Where reality_gap.py keeps (or trains) the policies.")
    ap.add_argument("--out", default="runs/camera_policies")
    args = ap.parse_args()
    from bc2rl.experiments.compare import fmt_interval
    from bc2rl.envs.rollout import wilson_interval

    lines = ["| task | policy | encoder (the physics' angle) | camera | camera − encoder, points (95 % CI), p | "
             f"within {WITHIN:g} | s per episode, encoder / camera |", "|---|---|---|---|---|---|---|"]
    for task in args.tasks:
        runs = train(task, Path(args.models) / task, tuple(args.recipes), None, {})
        for recipe in args.recipes:
            cache = Path(args.out) / task / recipe
            enc, t_enc = outcomes(runs[recipe], task, False, args.episodes, cache / "encoder.npy")
            cam, t_cam = outcomes(runs[recipe], task, True, args.episodes, cache / "camera.npy")
            d = paired(cam, enc)
            lo, hi = d["ci95"]
            cells = [fmt_interval(x.mean(), list(wilson_interval(int(x.sum()), len(x)))) for x in (enc, cam)]
            lines.append(f"| {task} | {LABELS[recipe]} | {cells[0]} | {cells[1]} | {d['diff']:+.1f} [{lo:+.1f}, {hi:+.1f}], "
                         f"p {d['p']:.2f} | {'yes' if abs(d['diff']) <= WITHIN else 'no'} | "
                         f"{t_enc / len(enc):.2f} / {t_cam / len(cam):.2f} |")
    body = (f"Command: `{rerun_command('camera_policies.py', args)}`. Machine: {machine()}. {args.episodes} held-out "
            "episodes per cell (from seed 1,000,000), the same seeds both ways; 95 % Wilson intervals. The camera: "
            "640×480, 0.28 m from the hub face, 25° off the axle's line, 3 cm markers, each frame blurred, noised and "
            "JPEG-compressed (`valve_camera: true`). Rendered images, not a real webcam's.\n\n" + "\n".join(lines))
    print(body)
    write_section("camera_policies", body, DOC)


if __name__ == "__main__":
    main()
