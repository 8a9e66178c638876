"""The correction loop, headless (HG-DAgger with the scripted expert standing in for the operator):
correct the present policy for a round of episodes, retrain BC on the demonstrations and every
round's corrections, evaluate on the held-out episodes, repeat; one row per round. Each round's
policy is also probed: the stand-in operator watches it on the first held-out episodes without
recording, and the share of steps it takes over is the policy's takeover rate on episodes that are
the same for every round (a round's own rate is of its few new episodes).

Every round's folder (``round_<r>/corrections``, ``round_<r>/bc``, ``round_<r>/evaluation.json``;
``round_0`` holds the first policy's evaluation) is kept, and a round whose BC run is complete is
not run again, nor its evaluation, so an interrupted loop resumes where it stopped.
"""

from __future__ import annotations

import csv
import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from bc2rl.bc.trainer import POLICY_FILE, BCConfig, load_bc, run_bc
from bc2rl.policy.evaluation import HELDOUT_EPISODES, HELDOUT_SEED_BASE, PROBE_EPISODES, evaluate

#: First seed of the corrected episodes (inside the demonstrations' range, above any recording's default).
CORRECTION_SEED_BASE = 50_000


@dataclass
class DaggerRound:
    round: int
    corrected_episodes: int
    takeover_frames: int  # this round's
    frames: int  # this round's, the policy's included
    takeover_rate: float  # this round's takeover frames / frames
    labelled_frames: int  # every frame an operator labelled so far: the demonstrations' and all takeovers
    success_rate: float
    success_ci95: tuple[float, float]
    episodes: int  # held-out episodes of the evaluation
    probe_takeover_rate: float | None = None  # the stand-in's takeover steps / steps, watching the policy evaluated here
    probe_episodes: int = 0  # on the first held-out episodes


def _labelled(fingerprint: dict) -> int:
    """The frames an operator labelled in one dataset (a correction session's: its takeovers)."""
    return int(fingerprint.get("takeovers", fingerprint["frames"]))


def run_dagger(init: Path | str, out: Path | str, rounds: int, episodes_per_round: int, seed: int = 0,
               eval_episodes: int = HELDOUT_EPISODES, bc: BCConfig | None = None,
               on_round=None, probe_episodes: int = PROBE_EPISODES) -> list[DaggerRound]:
    """Run (or resume) the loop from the BC run ``init``; returns a row per round (round 0: ``init``)."""
    from bc2rl.datasets.lerobot_io import DatasetWriter, load_arrays, open_dataset
    from bc2rl.envs import make_env
    from bc2rl.rl.models import load_model
    from bc2rl.teleop.corrections import ExpertCorrections, PolicyProposer, watch
    from bc2rl.teleop.recorder import record

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _, meta = load_bc(init)
    task, env_kwargs = meta["task"], meta["env_kwargs"]
    demos = [fp["path"] for fp in meta["dataset"].get("datasets") or [meta["dataset"]]]
    labelled = sum(_labelled(fp) for fp in meta["dataset"].get("datasets") or [meta["dataset"]])
    cfg = replace(bc or BCConfig(**{k: v for k, v in meta["config"].items() if k in BCConfig.__dataclass_fields__},
                                 arch=meta["architecture"]), eval_episodes=0, seed=seed)

    def evaluated(policy_dir: Path) -> dict:
        policy, _ = load_bc(policy_dir)
        return evaluate(policy, task, env_kwargs, eval_episodes, modes=("deterministic",))["deterministic"]

    def probed(policy_dir: Path) -> dict:
        if not probe_episodes:
            return {}
        env = make_env(task, **env_kwargs)
        try:
            took, steps = watch(env, ExpertCorrections(PolicyProposer(load_model(policy_dir, task), env), env),
                                range(HELDOUT_SEED_BASE, HELDOUT_SEED_BASE + probe_episodes))
        finally:
            env.close()
        return {"probe_takeover_rate": took / steps, "probe_episodes": probe_episodes}

    def measured(policy_dir: Path, folder: Path) -> tuple[dict, dict]:
        """The held-out success and the probe of a round's policy, kept in its folder (a resumed loop
        measures again only what has changed)."""
        weights = (policy_dir.parent if policy_dir.is_file() else policy_dir) / POLICY_FILE  # a retrained policy is new
        settings = {"policy": str(policy_dir), "weights_mtime_ns": weights.stat().st_mtime_ns,
                    "eval_episodes": eval_episodes, "probe_episodes": probe_episodes}
        file = folder / "evaluation.json"
        if file.exists() and (kept := json.loads(file.read_text()))["settings"] == settings:
            return kept["success"], kept["probe"]
        success, probe = evaluated(policy_dir), probed(policy_dir)
        folder.mkdir(parents=True, exist_ok=True)
        file.write_text(json.dumps({"settings": settings, "success": success, "probe": probe}, indent=1))
        return success, probe

    m, probe = measured(Path(init), out / "round_0")
    rows = [DaggerRound(0, 0, 0, 0, 0.0, labelled, m["success_rate"], tuple(m["success_ci95"]), eval_episodes,
                        **probe)]
    if on_round:
        on_round(rows[-1])
    corrections: list[str] = []
    policy_dir = Path(init)
    for r in range(1, rounds + 1):
        folder = out / f"round_{r}"
        data, bc_dir = folder / "corrections", folder / "bc"
        if not (bc_dir / "bc_meta.json").exists():
            env = make_env(task, **env_kwargs)
            try:
                proposer = PolicyProposer(load_model(policy_dir, task), env)
                writer = DatasetWriter(data, task, env, env_kwargs, overwrite=True, corrections=True,
                                       source={"source": "expert", "corrects": str(policy_dir), "round": r})
                record(env, ExpertCorrections(proposer, env), writer, episodes_per_round,
                       seed=CORRECTION_SEED_BASE + (r - 1) * episodes_per_round)
            finally:
                env.close()
            run_bc(demos + corrections + [str(data)], task, bc_dir, cfg, overwrite=True)
        corrections.append(str(data))
        took = np.asarray(load_arrays(open_dataset(data))["is_intervention"], bool).reshape(-1)
        labelled += int(took.sum())
        m, probe = measured(bc_dir, folder)
        rows.append(DaggerRound(r, episodes_per_round, int(took.sum()), len(took), float(took.mean()), labelled,
                                m["success_rate"], tuple(m["success_ci95"]), eval_episodes, **probe))
        if on_round:
            on_round(rows[-1])
        policy_dir = bc_dir
    _write(out, rows)
    return rows


def _write(out: Path, rows: list[DaggerRound]) -> None:
    (out / "rounds.json").write_text(json.dumps([asdict(r) for r in rows], indent=1))
    with open(out / "rounds.csv", "w", newline="") as f:
        w = csv.writer(f)
        fields = list(asdict(rows[0]))
        w.writerow(fields)
        for r in rows:
            w.writerow([v if not isinstance(v, tuple) else f"{v[0]:.4f}-{v[1]:.4f}" for v in asdict(r).values()])


__all__ = ["DaggerRound", "run_dagger", "CORRECTION_SEED_BASE"]
