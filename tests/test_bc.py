"""Behaviour cloning: the PPO actor's shapes, learning, determinism, success, and bad input."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy

from bc2rl.bc.trainer import BCConfig, BCError, load_bc, load_demonstrations, run_bc, train_policy
from bc2rl.datasets.lerobot_io import ROBOT_TYPE, DatasetWriter, _lerobot, dataset_features, repo_id_for
from bc2rl.policy.network import build_policy, policy_kwargs

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("continuous", [False, True])
def test_bc_policy_equals_a_fresh_ppo_actor(make, continuous):
    env = make("reach-valve", continuous=continuous)
    bc = build_policy(env.observation_space, env.action_space)
    ppo = PPO("MlpPolicy", env, policy_kwargs=policy_kwargs(), device="cpu")
    a, b = bc.state_dict(), ppo.policy.state_dict()
    assert list(a) == list(b)
    assert all(a[k].shape == b[k].shape for k in a)
    assert ("log_std" in a) == continuous
    assert [m.out_features for m in ppo.policy.mlp_extractor.policy_net if hasattr(m, "out_features")] == [400, 400]
    assert [m.out_features for m in ppo.policy.mlp_extractor.value_net if hasattr(m, "out_features")] == [400, 400]


def test_observations_and_actions_come_from_the_env_encodings(expert_dataset):
    root = expert_dataset("reach-valve", 20)
    demos, env = load_demonstrations(root, "reach-valve")
    try:
        u = env.unwrapped
        _, info = env.reset(seed=0)  # episode 0 starts from seed 0
        obs0 = u.obs_layout.scale(info["joint_positions"], info["environment_state"])
        np.testing.assert_allclose(demos.obs[0], obs0, atol=1e-6)
        assert demos.actions.dtype == np.int64 and set(np.unique(demos.actions)) <= set(range(env.action_space.n))
    finally:
        env.close()


def test_loss_decreases_and_same_seed_same_weights(expert_dataset):
    root = expert_dataset("reach-valve", 20)
    demos, env = load_demonstrations(root, "reach-valve")
    try:
        cfg = BCConfig(epochs=10, patience=100, eval_episodes=0)
        p1, logs, _ = train_policy(demos, env, cfg)
        p2, _, _ = train_policy(demos, env, cfg)
        p3, _, _ = train_policy(demos, env, BCConfig(epochs=10, patience=100, eval_episodes=0, seed=1))
    finally:
        env.close()
    assert logs[-1].train_loss < 0.5 * logs[0].train_loss
    assert logs[-1].val_loss < logs[0].val_loss
    for k, v in p1.state_dict().items():
        assert th.equal(v, p2.state_dict()[k]), k
    assert not th.equal(p1.action_net.weight, p3.action_net.weight)


def test_the_default_budget_gives_few_demonstrations_enough_steps_and_no_one_episode_split(expert_dataset, tmp_path):
    """3 demonstrations: all three trained on (a 1-episode split would hold out a third), for as
    many epochs as make MIN_STEPS gradient steps, with no early stop on the training loss; an
    explicit --epochs is that many; 20 keep 2 to validate on."""
    import math

    from bc2rl.bc.budget import DEFAULT_EPOCHS, MIN_STEPS, split_episodes

    episodes = np.repeat(np.arange(20), 5)
    assert len(np.unique(episodes[split_episodes(episodes, 0.1, 0)[1]])) == 2
    assert not split_episodes(episodes[:15], 0.1, 0)[1].any()  # 10 % of 3 would be 1 episode
    assert split_episodes(episodes[:15], 0.1, 0, min_val_episodes=1)[1].sum() == 5
    root = expert_dataset("reach-valve", 3)
    run_bc(root, "reach-valve", tmp_path / "bc", BCConfig(eval_episodes=0, patience=1), tensorboard=False)
    meta = json.loads((tmp_path / "bc" / "bc_meta.json").read_text())
    b = meta["budget"]
    assert b["val_episodes"] == 0 and b["train_episodes"] == 3 and b["train_frames"] == meta["dataset"]["frames"]
    assert b["steps_per_epoch"] == math.ceil(b["train_frames"] / 32)
    assert b["max_epochs"] == max(DEFAULT_EPOCHS, math.ceil(MIN_STEPS / b["steps_per_epoch"])) > DEFAULT_EPOCHS
    assert len(meta["epochs"]) == b["max_epochs"] and all(e["val_loss"] is None for e in meta["epochs"])
    run_bc(root, "reach-valve", tmp_path / "bc5", BCConfig(epochs=5, eval_episodes=0, patience=10_000), tensorboard=False)
    assert len(json.loads((tmp_path / "bc5" / "bc_meta.json").read_text())["epochs"]) == 5


@pytest.mark.parametrize("loss", ["mse", "nll"])
def test_bc_on_20_expert_demos_solves_reach_valve(expert_dataset, tmp_path, loss):
    root = expert_dataset("reach-valve", 20)
    report = run_bc(root, "reach-valve", tmp_path / "bc", BCConfig(loss=loss, eval_episodes=100))
    assert report["deterministic"]["success_rate"] >= 0.95
    policy, meta = load_bc(tmp_path / "bc")
    assert isinstance(ActorCriticPolicy.load(str(tmp_path / "bc" / "bc_policy.pth")), ActorCriticPolicy)
    assert meta["task"] == "reach-valve" and meta["architecture"]["hidden"] == [400, 400]
    assert meta["dataset"]["episodes"] == 20 and len(meta["dataset"]["sha256"]) == 64
    assert json.loads((tmp_path / "bc" / "bc_report.json").read_text())["deterministic"] == report["deterministic"]
    assert any((tmp_path / "bc" / "tensorboard").iterdir())


def test_box_policy_log_std_from_the_demonstrations(expert_dataset, tmp_path):
    root = expert_dataset("reach-valve", 20)
    run_bc(root, "reach-valve", tmp_path / "bc", BCConfig(epochs=2, eval_episodes=0), env_kwargs={"continuous": True})
    policy, meta = load_bc(tmp_path / "bc")
    demos, env = load_demonstrations(root, "reach-valve", {"continuous": True})
    env.close()
    expected = np.log(demos.actions.std(axis=0).mean())
    assert meta["action_space"]["type"] == "Box"
    np.testing.assert_allclose(policy.log_std.detach().numpy(), expected, atol=1e-5)


def _cli_bc(*args):
    return subprocess.run([sys.executable, str(REPO / "cli.py"), "bc", *args], capture_output=True, text=True)


def test_bad_inputs_are_one_line_errors(expert_dataset, tmp_path, make, run_cli):
    good = expert_dataset("reach-valve", 20)
    cases = []
    cases.append((["--dataset", str(tmp_path / "none"), "--task", "reach-valve"], "no dataset"))
    (tmp_path / "plain").mkdir()
    cases.append((["--dataset", str(tmp_path / "plain"), "--task", "reach-valve"], "not a LeRobot dataset"))
    cases.append((["--dataset", str(good), "--task", "push-valve"], "not push-valve"))
    # a 3-joint recording for the 2-joint task env
    env = make("reach-valve", active_joints=(2, 3, 4))
    w = DatasetWriter(tmp_path / "three", "reach-valve", env, {"active_joints": [2, 3, 4]})
    _, info = env.reset(seed=0)
    w.add_frame(info["joint_positions"], info["environment_state"], [0.03, 0, 0], 0.0, False, False)
    w.save_episode(0, info["configuration"])
    header = json.loads((tmp_path / "three" / "meta" / "bc2rl.json").read_text())
    header["env_kwargs"] = {}
    (tmp_path / "three" / "meta" / "bc2rl.json").write_text(json.dumps(header))
    cases.append((["--dataset", str(tmp_path / "three"), "--task", "reach-valve"], "the reach-valve env's are (joint2, joint3)"))
    # NaN in the state
    env2 = make("reach-valve")
    w = DatasetWriter(tmp_path / "nan", "reach-valve", env2, {})
    w.add_frame([np.nan, 0.0], [0.0, 0.0], [0.03, 0], 0.0, False, False)
    w.save_episode(0, info["configuration"])
    cases.append((["--dataset", str(tmp_path / "nan"), "--task", "reach-valve"], "NaN"))
    # an action that moves no joint cannot be a Discrete action
    w = DatasetWriter(tmp_path / "still", "reach-valve", env2, {})
    w.add_frame([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], 0.0, False, False)
    w.save_episode(0, info["configuration"])
    cases.append((["--dataset", str(tmp_path / "still"), "--task", "reach-valve"], "Discrete"))
    # a LeRobot dataset created and finalised without any episode
    empty = _lerobot().create(repo_id_for(tmp_path / "empty"), fps=30, features=dataset_features(env2),
                              root=tmp_path / "empty", robot_type=ROBOT_TYPE, use_videos=False)
    empty.finalize()
    cases.append((["--dataset", str(tmp_path / "empty"), "--task", "reach-valve"], "holds no episodes"))
    for i, (args, message) in enumerate(cases):
        out = tmp_path / "out"
        # the first through cli.py in a process of its own, the rest in this one (the same entry point)
        r = (_cli_bc if i == 0 else lambda *a: run_cli("bc", *a))(*args, "--out", str(out))
        assert r.returncode == 2, (args, r.stderr)
        assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1, (message, r.stderr)
        assert not out.exists()


def test_existing_run_folder_is_refused(expert_dataset, tmp_path):
    (tmp_path / "bc").mkdir()
    (tmp_path / "bc" / "keep.txt").write_text("x")
    with pytest.raises(BCError, match="already exists"):
        run_bc(expert_dataset("reach-valve", 20), "reach-valve", tmp_path / "bc", BCConfig(epochs=1, eval_episodes=0))
    assert (tmp_path / "bc" / "keep.txt").exists()


def test_class_weighting_weighs_rare_actions_up_and_refuses_box_actions(make):
    from bc2rl.bc.trainer import CLASS_WEIGHTINGS, Demonstrations, class_weights
    from bc2rl.experiments.compare import CompareConfig

    actions = np.array([0] * 90 + [1] * 10 + [2] * 5)  # action 2 only in the validation frames
    train = np.arange(100)
    assert class_weights(actions, train, "none") is None
    for weighting, ratio in (("inverse", 9.0), ("sqrt", 3.0)):
        w = class_weights(actions, train, weighting)
        assert w[train].mean() == pytest.approx(1.0) and w[95] / w[0] == pytest.approx(ratio)
        assert w[100] == pytest.approx(w[0] * 90 ** CLASS_WEIGHTINGS[weighting])  # unseen in training: as if seen once
    env = make("reach-valve", continuous=True)
    demos = Demonstrations(np.zeros((4, env.observation_space.shape[0]), np.float32), np.zeros((4, 2), np.float32),
                           np.arange(4), "reach-valve", {"continuous": True}, {})
    with pytest.raises(BCError, match="--class-weighting weighs Discrete actions"):
        train_policy(demos, env, BCConfig(class_weighting="sqrt"))
    with pytest.raises(BCError, match="unknown class weighting 'focal'"):
        train_policy(demos, env, BCConfig(class_weighting="focal"))
    with pytest.raises(ValueError, match="unknown --bc-class-weighting 'focal'"):
        CompareConfig(task="reach-valve", bc_class_weighting="focal")


def test_compare_trains_its_bc_runs_with_its_bc_options_and_refuses_bad_ones():
    from dataclasses import asdict

    from bc2rl.experiments.compare import CompareConfig, _bc_training, bc_options, bc_run_config

    nll = bc_run_config(3, None, **bc_options(CompareConfig(task="reach-valve", bc_loss="nll", bc_val_fraction=0.0)))
    assert (nll.seed, nll.loss, nll.val_fraction, nll.class_weighting, nll.eval_episodes) == (3, "nll", 0.0, "none", 0)
    default = bc_run_config(3, None, **bc_options(CompareConfig(task="reach-valve")))
    assert (default.loss, default.val_fraction) == (BCConfig.loss, BCConfig.val_fraction)  # BC's own defaults
    theirs, mine = _bc_training(asdict(default), 20), _bc_training(asdict(nll), 20)  # what a resume compares
    assert theirs[1] == "2 validation episodes" and mine[1] == "0 validation episodes" and "nll" in mine
    for kw, says in ((dict(bc_loss="focal"), "unknown --bc-loss 'focal': choose mse or nll"),
                     (dict(bc_val_fraction=1.0), r"--bc-val-fraction 1.0 is outside \[0, 0.9\]")):
        with pytest.raises(ValueError, match=says):
            CompareConfig(task="reach-valve", **kw)
