"""What makes the grasp hold: the scripted experts' success on the grasp tasks with each contact
parameter of :class:`bc2rl.envs.robot.GraspPhysics` (and the turn expert's lead) changed alone.

    python benchmarks/grasp_physics.py [--episodes 200]

Each row rebuilds the envs with one setting changed and plays the experts on the random variants
of turn-valve and reach-turn-valve (seeds 1,000 on), counting a success only when the valve
reached the goal with the grip kept. One more row applies the grasp tasks' pads to reach-valve's
thesis variant, which is why they are not the reach and push tasks' model. Writes its table into
docs/results/grasp.md between this script's markers.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from contextlib import contextmanager

from report import REPO, machine, write_section

import bc2rl.envs.experts as experts
import bc2rl.envs.valve_env as valve_env
from bc2rl.envs import get_task, make_env
from bc2rl.envs.experts import make_expert
from bc2rl.envs.robot import GRASP_PHYSICS
from bc2rl.envs.rollout import run_episodes, wilson_interval

DOC = REPO / "docs" / "results" / "grasp.md"
#: Row label → (GraspPhysics changes, the turn expert's lead in degrees or None for its default).
ROWS: dict[str, tuple[dict, float | None]] = {
    "as shipped": ({}, None),
    "PyBullet's default pad friction (lateral 0.5)": ({"lateral_friction": 0.5}, None),
    "spinning friction 0.01": ({"spinning_friction": 0.01}, None),
    "no friction anchor": ({"friction_anchor": False}, None),
    "solver iterations 10": ({"solver_iterations": 10}, None),
    "gripper force 2 N": ({"gripper_force": 2.0}, None),
    "gripper force 20 N": ({"gripper_force": 20.0}, None),
    "turn expert's lead 6°": ({}, 6.0),
}


@contextmanager
def settings(changes: dict, lead: float | None):
    """Envs made inside the block use these grasp physics, and the turn expert this lead."""
    saved = valve_env.GRASP_PHYSICS, experts.TURN_LEAD
    valve_env.GRASP_PHYSICS = dataclasses.replace(GRASP_PHYSICS, **changes)
    if lead is not None:
        experts.TURN_LEAD = math.radians(lead)
    try:
        yield
    finally:
        valve_env.GRASP_PHYSICS, experts.TURN_LEAD = saved


def success(task: str, variant: str, episodes: int, pads: bool = False) -> str:
    """The expert's success rate [95 % interval] on ``episodes`` seeded episodes; ``pads`` gives a
    reach or push env the grasp tasks' contact model first."""
    env = make_env(task, **get_task(task).env_kwargs(variant))
    u = env.unwrapped
    if pads:
        u.robot.use_grasp_physics(GRASP_PHYSICS)
        u.valve.use_grasp_physics(GRASP_PHYSICS)
        u._initial_state = u.client.saveState()
    try:
        results = run_episodes(env, make_expert(env), range(1000, 1000 + episodes))
    finally:
        env.close()
    k = sum(r.success for r in results)
    lo, hi = wilson_interval(k, episodes)
    return f"{k / episodes:.1%} [{lo:.1%}, {hi:.1%}]"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=200)
    args = ap.parse_args()
    p = GRASP_PHYSICS
    lines = [f"Command: `python benchmarks/grasp_physics.py --episodes {args.episodes}`. Machine: {machine()}.", "",
             f"As shipped: pad and handle lateral friction {p.lateral_friction}, spinning friction "
             f"{p.spinning_friction}, friction anchor {'on' if p.friction_anchor else 'off'}, gripper force "
             f"{p.gripper_force:g} N, {p.solver_iterations} solver iterations, the turn expert's lead "
             f"{math.degrees(experts.TURN_LEAD):.0f}°. Expert success on {args.episodes} random-variant episodes "
             "(seeds 1,000 on), 95 % Wilson intervals; a lost grip is a failure.", "",
             "| setting | turn-valve | reach-turn-valve |", "|---|---:|---:|"]
    for label, (changes, lead) in ROWS.items():
        with settings(changes, lead):
            lines.append(f"| {label} | {success('turn-valve', 'random', args.episodes)} "
                         f"| {success('reach-turn-valve', 'random', args.episodes)} |")
        print(lines[-1])
    lines += ["", f"Reach-valve's expert with these pads on the thesis variant: {success('reach-valve', 'thesis', args.episodes, pads=True)} "
              f"(with PyBullet's defaults: {success('reach-valve', 'thesis', args.episodes)}): the pads catch on "
              "the handle, so the reach and push tasks keep PyBullet's defaults and their published figures."]
    write_section("grasp_physics", "\n".join(lines), doc=DOC)
    print("wrote", DOC)


if __name__ == "__main__":
    main()
