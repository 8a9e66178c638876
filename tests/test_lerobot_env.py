"""bc2rl's envs in LeRobot (its EnvConfig registry, make_env and lerobot-eval), and LeRobot
policies trained with lerobot-train evaluated by bc2rl."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from bc2rl.envs import TASKS

#: A Diffusion policy small enough to train for a few steps in seconds.
TINY_DIFFUSION = {"steps": 4, "batch_size": 8, "down_dims": [16, 32], "diffusion_step_embed_dim": 16,
                  "num_inference_steps": 2, "horizon": 8, "n_action_steps": 4}


@pytest.mark.parametrize("task", list(TASKS))
def test_every_task_builds_through_lerobots_make_env_and_steps_with_lerobot_actions(task):
    from lerobot.envs.configs import EnvConfig
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import add_envs_task, env_to_policy_features, preprocess_observation

    from bc2rl.lerobot_env.configs import env_type

    cfg = EnvConfig.get_choice_class(env_type(task))(variant="random", episode_length=6)
    vec = make_env(cfg, n_envs=2)[cfg.type][0]
    try:
        obs, _ = vec.reset(seed=[1_000_000, 1_000_001])
        features = env_to_policy_features(cfg)
        batch = add_envs_task(vec, preprocess_observation(obs))
        assert batch["observation.state"].shape == (2, *features["observation.state"].shape)
        assert batch["observation.environment_state"].shape == (2, *features["observation.environment_state"].shape)
        assert batch["task"] == [TASKS[task].description] * 2
        assert vec.call("_max_episode_steps") == (6, 6)
        assert vec.unwrapped.metadata["render_fps"] == cfg.fps
        action = np.zeros((2, features["action"].shape[0]), np.float32)
        action[:, 0] = [0.03, -0.03]  # joint increments in rad, as the datasets' action column
        ended = False
        for _ in range(6):
            obs, reward, terminated, truncated, info = vec.step(action)
            ended |= "final_info" in info
        assert ended and info["final_info"]["is_success"].shape == (2,)  # what lerobot-eval reads
        assert vec.envs[0].render().shape[2] == 3
    finally:
        vec.close()


def test_the_adapter_gives_the_dataset_columns_and_maps_commands_through_the_action_encoding(make):
    from bc2rl.lerobot_env import LeRobotEnv

    env = LeRobotEnv(make("reach-valve"), camera=(24, 32))
    obs, info = env.reset(seed=3)
    np.testing.assert_array_equal(obs["agent_pos"], info["robot_state"])
    np.testing.assert_array_equal(obs["environment_state"], info["environment_state"])
    assert obs["pixels"]["front"].shape == (24, 32, 3) and obs["pixels"]["front"].dtype == np.uint8
    assert env.observation_space.contains(obs)
    assert env.env_action([0.0, -0.02]) == 3  # the nearest discrete action: joint 2 down
    q0 = obs["agent_pos"].copy()
    obs, *_ = env.step(np.array([0.03, 0.0], np.float32))
    assert obs["agent_pos"][0] > q0[0]
    with pytest.raises(ValueError, match="has 3 values but this env's command has 2"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="not finite"):
        env.step(np.array([np.nan, 0.0], np.float32))


def test_a_config_refuses_a_task_that_is_not_its_own_and_unknown_options():
    from bc2rl.lerobot_env.configs import CONFIGS

    with pytest.raises(ValueError, match="is for task reach-valve, not push-valve: use --env.type=bc2rl_push_valve"):
        CONFIGS["reach-valve"](task="push-valve")
    with pytest.raises(ValueError, match="--env.variant=wild is not one of thesis, random"):
        CONFIGS["push-valve"](variant="wild")


#: Under pytest-xdist the tests of ``diffusion_compare`` share one worker, so it trains once.
SHARES_TINY_DIFFUSION = pytest.mark.xdist_group("tiny_diffusion")
#: The compare that trains it: BC and LeRobot's Diffusion on the same 3 reach-valve demonstrations.
DIFFUSION_COMPARE = dict(task="reach-valve", seeds=1, demos=3, eval_episodes=2, heldout_episodes=3, workers=1,
                         methods=("bc", "lerobot_diffusion"), lerobot={"diffusion": TINY_DIFFUSION})


@pytest.fixture(scope="module")
def diffusion_compare(tmp_path_factory, fast_bootstrap_module):
    """The compare of :data:`DIFFUSION_COMPARE` (lerobot-train trains Diffusion for a few steps):
    its results and folder."""
    from bc2rl.experiments.compare import CompareConfig, run_compare

    out = tmp_path_factory.mktemp("lerobot") / "cmp"
    return run_compare(CompareConfig(**DIFFUSION_COMPARE), out), out


@pytest.fixture(scope="module")
def tiny_diffusion(diffusion_compare):
    """The Diffusion policy's lerobot-train output folder."""
    return diffusion_compare[1] / "seed_0" / "lerobot_diffusion" / "train"


@SHARES_TINY_DIFFUSION
def test_lerobot_eval_runs_a_policy_lerobot_train_wrote_on_a_bc2rl_task(tiny_diffusion, tmp_path, monkeypatch,
                                                                         lerobot_scripts):
    from lerobot.scripts import lerobot_eval

    out = tmp_path / "eval"
    monkeypatch.setattr(sys, "argv", [
        "lerobot-eval", f"--policy.path={tiny_diffusion / 'checkpoints' / 'last' / 'pretrained_model'}",
        "--env.type=bc2rl_reach_valve", "--env.variant=random", "--env.discover_packages_path=bc2rl.lerobot_env",
        "--env.episode_length=10",
        "--eval.n_episodes=2", "--eval.batch_size=2", "--policy.device=cpu", "--seed=1000000", f"--output_dir={out}"])
    lerobot_eval.main()  # in this process, as lerobot-eval's entry point calls it
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2 and 0.0 <= info["overall"]["pc_success"] <= 100.0
    assert len(list((out / "videos").rglob("*.mp4"))) == 2


@SHARES_TINY_DIFFUSION
def test_cli_eval_runs_a_lerobot_policy_on_the_held_out_episodes(tiny_diffusion, run_cli):
    proc = run_cli("eval", tiny_diffusion, "--episodes", "2")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "LEROBOT-DIFFUSION" in proc.stdout and "reach-valve" in proc.stdout
    assert "seeds 1,000,000–1,000,001" in proc.stdout
    wrong = run_cli("eval", tiny_diffusion, "--task", "push-valve")
    assert wrong.returncode != 0 and "trained on reach-valve demonstrations" in wrong.stderr + wrong.stdout


@SHARES_TINY_DIFFUSION
def test_a_lerobot_policy_starts_each_episode_afresh(tiny_diffusion):
    """The rollout loop resets the policy's queues at every episode: the same seed gives the same episode."""
    from bc2rl.policy.evaluation import evaluate
    from bc2rl.rl.models import load_model

    loaded = load_model(tiny_diffusion)
    assert loaded.kind == "lerobot-diffusion" and loaded.modes == ("stochastic",)
    calls = []
    reset = loaded.policy.reset
    loaded.policy.reset = lambda: (calls.append(1), reset())
    a = evaluate(loaded.policy, loaded.task, loaded.env_kwargs, 2, modes=("stochastic",), wrap=loaded.wrap)
    b = evaluate(loaded.policy, loaded.task, loaded.env_kwargs, 2, modes=("stochastic",), wrap=loaded.wrap)
    assert len(calls) == 4
    assert a["stochastic"]["mean_return"] == b["stochastic"]["mean_return"]
    assert a["stochastic"]["policy_ms_per_step"] > 0


@SHARES_TINY_DIFFUSION
def test_compare_trains_lerobot_diffusion_on_the_same_demonstrations(diffusion_compare):
    from bc2rl.experiments.compare import CompareConfig, markdown_table, run_compare

    cfg = DIFFUSION_COMPARE
    results, out = diffusion_compare
    m = results["methods"]["lerobot_diffusion"]
    assert m["label"] == "LeRobot Diffusion" and m["heldout"]["episodes_per_seed"] == 3
    assert m["wall_time"]["mean"] > 0 and m["policy_ms_per_step"]["mean"] > 0
    run = out / "seed_0" / "lerobot_diffusion"
    train_config = json.loads((run / "train" / "checkpoints" / "last" / "pretrained_model" / "train_config.json").read_text())
    assert Path(train_config["dataset"]["root"]) == out / "seed_0" / "dataset"  # BC's demonstrations, the seed's own
    table = markdown_table(results, CompareConfig(**cfg))
    assert "LeRobot Diffusion trained by lerobot-train on them" in table.splitlines()[0]
    row = next(line for line in table.splitlines() if line.startswith("| LeRobot Diffusion |"))
    assert row.count("|") == 9
    stamp = (run / "done.json").stat().st_mtime_ns
    run_compare(CompareConfig(**cfg), out)  # resumed: nothing retrained
    assert (run / "done.json").stat().st_mtime_ns == stamp
    with pytest.raises(ValueError, match=r"other settings \(lerobot: .*'steps': 4.* there, .*'steps': 5.* asked\)"):
        run_compare(CompareConfig(**{**cfg, "lerobot": {"diffusion": {**TINY_DIFFUSION, "steps": 5}}}), out)


def test_lerobot_training_refuses_a_dataset_whose_environment_state_is_one_value(expert_dataset, tmp_path, run_cli):
    from bc2rl.lerobot_env.train import LeRobotTrainError, train_policy

    with pytest.raises(LeRobotTrainError, match="observation.environment_state has one value.*--variant random"):
        train_policy(expert_dataset("push-valve", 1), tmp_path / "out", "diffusion", settings=TINY_DIFFUSION)
    assert not (tmp_path / "out").exists()
    with pytest.raises(LeRobotTrainError, match="not a LeRobot dataset"):
        train_policy(tmp_path, tmp_path / "out", "diffusion")
    # in this process (cli.py's entry point): any other exception than the user error would reach the test
    proc = run_cli("compare", "--task", "push-valve", "--variant", "thesis", "--methods", "lerobot_diffusion", "--seeds",
                   "1", "--demos", "1", "--out", tmp_path / "c")
    assert proc.returncode != 0 and "has one value" in proc.stderr and "Traceback" not in proc.stderr
