"""Warm start, PPO fine-tuning and training runs, evaluation, and refusals."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO

from bc2rl.bc.trainer import BCConfig, load_bc, load_demonstrations, run_bc
from bc2rl.envs import get_task
from bc2rl.policy.evaluation import CURVE_SEED_BASE, evaluate, outcomes
from bc2rl.policy.network import ACTOR_PREFIXES, CRITIC_PREFIXES, deterministic_actions
from bc2rl.rl.ppo import Stabilisers
from bc2rl.rl.training import (NO_STABILISERS, STABILISER_DEFAULTS, RunConfig, RunError, _eval_vec_env, build_model,
                               resolve_ppo, run_training)
from bc2rl.rl.warmstart import (WarmStartError, check_compatible, discounted_returns, load_actor, mean_entropy,
                                pretrain_value, temper_actor)

REPO = Path(__file__).resolve().parent.parent
SMALL = {"n_steps": 128, "batch_size": 64, "n_epochs": 2}


@pytest.fixture(scope="module")
def bc_run(tmp_path_factory, expert_dataset):
    out = tmp_path_factory.mktemp("bc") / "reach_bc"
    run_bc(expert_dataset("reach-valve", 20), "reach-valve", out, BCConfig(eval_episodes=20))
    return out


def _cfg(**kw):
    base = dict(task="reach-valve", timesteps=256, ppo=resolve_ppo("default", SMALL), n_envs=1, eval_freq=128,
                eval_episodes=5, checkpoint_freq=128)
    base.update(kw)
    return RunConfig(**base)


def test_warm_started_ppo_acts_exactly_as_bc(bc_run, make):
    bc_policy, meta = load_bc(bc_run)
    env = make("reach-valve")
    model = build_model(_cfg(arch=meta["architecture"]), env)
    loaded = load_actor(model, bc_policy)
    assert sorted(loaded) == sorted(k for k in model.policy.state_dict() if k.startswith(ACTOR_PREFIXES))
    demos, denv = load_demonstrations(meta["dataset"]["path"], "reach-valve")
    denv.close()
    np.testing.assert_array_equal(deterministic_actions(model.policy, demos.obs), deterministic_actions(bc_policy, demos.obs))
    assert outcomes(evaluate(model, "reach-valve", {}, 20)) == outcomes(evaluate(bc_policy, "reach-valve", {}, 20))


def test_finetune_starts_at_the_bc_policy(bc_run, tmp_path):
    summary = run_training(_cfg(init=str(bc_run), stabilisers=dict(NO_STABILISERS)), tmp_path / "ft", progress_bar=False)
    bc_success = evaluate(load_bc(bc_run)[0], "reach-valve", {}, 5, modes=("deterministic",), seed=CURVE_SEED_BASE)
    assert summary["curve"][0]["env_steps"] == 0
    assert summary["curve"][0]["success_rate"] == bc_success["deterministic"]["success_rate"]
    report = json.loads((tmp_path / "ft" / "config.json").read_text())["warm_start_report"]
    assert report["probe_checked"] > 0 and "action_net.weight" in report["loaded"]


def test_curve_evaluations_play_the_curve_episodes_from_the_first_one(make):
    env_kwargs = get_task("reach-valve").env_kwargs("random")
    venv = _eval_vec_env(_cfg(env_kwargs=env_kwargs, eval_episodes=2))
    env = make("reach-valve", **env_kwargs)
    for _ in range(2):  # each evaluation restarts the seed list
        venv.env_method("restart")
        np.testing.assert_array_equal(venv.reset()[0], env.reset(seed=CURVE_SEED_BASE)[0])
    venv.close()


def test_a_run_builds_its_networks_on_its_own_torch_threads(tmp_path, monkeypatch):
    import bc2rl.rl.training as training

    seen = []
    build = training.build_model
    monkeypatch.setattr(training, "build_model", lambda *a, **k: (seen.append(th.get_num_threads()), build(*a, **k))[1])
    before = th.get_num_threads()
    th.set_num_threads(2)
    try:
        run_training(_cfg(timesteps=128, torch_threads=1), tmp_path / "run", progress_bar=False)
        assert seen == [1]  # the initialisation's sums, like the updates', run on the run's threads
        assert th.get_num_threads() == 2  # and the caller's come back
    finally:
        th.set_num_threads(before)


def test_init_threads_set_the_threads_until_ppo_starts_and_the_run_learns_what_it_would_on_them(bc_run, tmp_path,
                                                                                                   monkeypatch):
    """``init_threads`` (the pipeline's parallel stages): the networks' init and the warm start's
    critic regression (whose partial last batch sums in a thread-dependent order) on that count,
    PPO on the run's; the run learns, to the bit, what a run on that count throughout learns."""
    import bc2rl.rl.training as training
    from bc2rl.rl.ppo import WarmStartPPO

    seen = {}

    def spy(name, real):
        return lambda *a, **k: (seen.setdefault(name, th.get_num_threads()), real(*a, **k))[1]

    monkeypatch.setattr(training, "build_model", spy("init", training.build_model))
    monkeypatch.setattr(training, "prepare_warm_start", spy("warm start", training.prepare_warm_start))
    monkeypatch.setattr(WarmStartPPO, "learn", spy("learn", WarmStartPPO.learn))
    warm = {"target_entropy": 0.0, "value_pretrain_epochs": 2}
    before = th.get_num_threads()
    try:
        th.set_num_threads(1)
        one = run_training(_cfg(init=str(bc_run), warm_start=warm, init_threads=2), tmp_path / "one", progress_bar=False)
        assert seen == {"init": 2, "warm start": 2, "learn": 1} and th.get_num_threads() == 1
        th.set_num_threads(2)
        two = run_training(_cfg(init=str(bc_run), warm_start=warm), tmp_path / "two", progress_bar=False)
    finally:
        th.set_num_threads(before)
    assert json.loads((tmp_path / "one" / "config.json").read_text())["init_threads"] == 2
    curve = lambda run: json.dumps([{k: v for k, v in row.items() if k != "wall_time"} for row in run["curve"]])  # noqa: E731
    assert curve(one) == curve(two)  # (as JSON: NaN, no training episode ended yet, equals NaN)
    weights = [PPO.load(str(tmp_path / run / "ppo.zip"), device="cpu").policy.state_dict() for run in ("one", "two")]
    assert all(th.equal(weights[0][k], weights[1][k]) for k in weights[0])


def test_critic_warmup_freezes_the_actor_then_releases_it(bc_run, make):
    bc_policy, meta = load_bc(bc_run)
    env = make("reach-valve")
    cfg = _cfg(arch=meta["architecture"], stabilisers={"critic_warmup_steps": 384, "actor_lr_ramp_steps": 128,
                                                        "bc_reg_weight": 0.0, "bc_reg_steps": 0})
    model = build_model(cfg, env)
    load_actor(model, bc_policy)

    def split():
        sd = {k: v.clone() for k, v in model.policy.state_dict().items()}
        return ({k: v for k, v in sd.items() if k.startswith(ACTOR_PREFIXES)},
                {k: v for k, v in sd.items() if k.startswith(("mlp_extractor.value_net", "value_net"))})

    actor0, critic0 = split()
    model.learn(256, reset_num_timesteps=False)  # updates at steps 128 and 256, inside the warm-up
    actor1, critic1 = split()
    assert all(th.equal(actor0[k], actor1[k]) for k in actor0)
    assert any(not th.equal(critic0[k], critic1[k]) for k in critic0)
    model.learn(256, reset_num_timesteps=False)  # past the warm-up
    actor2, _ = split()
    assert any(not th.equal(actor1[k], actor2[k]) for k in actor1)


def test_tempering_keeps_greedy_actions_and_reaches_the_target_entropy(bc_run, make):
    bc_policy, meta = load_bc(bc_run)
    demos, denv = load_demonstrations(meta["dataset"]["path"], "reach-valve")
    denv.close()
    model = build_model(_cfg(arch=meta["architecture"]), make("reach-valve"))
    load_actor(model, bc_policy)
    before = mean_entropy(model.policy, demos.obs)
    assert before < 0.5
    t = temper_actor(model.policy, demos.obs, 0.5)
    assert t > 1.0 and mean_entropy(model.policy, demos.obs) == pytest.approx(0.5, abs=1e-3)
    np.testing.assert_array_equal(deterministic_actions(model.policy, demos.obs), deterministic_actions(bc_policy, demos.obs))
    assert temper_actor(model.policy, demos.obs, 0.05) < 1.0  # and down: sharper than cloned
    assert mean_entropy(model.policy, demos.obs) == pytest.approx(0.05, abs=1e-3)
    np.testing.assert_array_equal(deterministic_actions(model.policy, demos.obs), deterministic_actions(bc_policy, demos.obs))
    with pytest.raises(WarmStartError, match="between 0 and log"):
        temper_actor(model.policy, demos.obs, 2.0)


def test_value_pretraining_changes_the_critic_not_the_actor(bc_run, make):
    bc_policy, meta = load_bc(bc_run)
    demos, denv = load_demonstrations(meta["dataset"]["path"], "reach-valve")
    denv.close()
    returns = discounted_returns(demos.rewards, demos.episodes, 0.99)
    last = np.flatnonzero(np.r_[demos.episodes[1:] != demos.episodes[:-1], True])
    np.testing.assert_allclose(returns[last], demos.rewards[last])  # an episode's last frame: its own reward
    t = last[0] - 1
    assert returns[t] == pytest.approx(demos.rewards[t] + 0.99 * returns[t + 1])
    model = build_model(_cfg(arch=meta["architecture"]), make("reach-valve"))
    load_actor(model, bc_policy)
    sd0 = {k: v.clone() for k, v in model.policy.state_dict().items()}
    before, after = pretrain_value(model.policy, demos.obs, returns, epochs=20)
    sd1 = model.policy.state_dict()
    assert after < 0.5 * before
    assert all(th.equal(sd0[k], sd1[k]) for k in sd0 if k.startswith(ACTOR_PREFIXES))
    assert any(not th.equal(sd0[k], sd1[k]) for k in sd0 if k.startswith(CRITIC_PREFIXES))


def test_the_critic_is_pretrained_on_the_trained_envs_reward_not_the_datasets(bc_run, make, monkeypatch):
    """A shaped-reward dataset, a sparse-reward fine-tune: the critic regresses on the sparse returns
    (from next.success), never on the recorded shaped ones (issue 26: PPO then destroyed the policy)."""
    from bc2rl.datasets.lerobot_io import load_arrays, open_dataset
    from bc2rl.rl import training, warmstart

    bc_policy, meta = load_bc(bc_run)
    demos, denv = load_demonstrations(meta["dataset"]["path"], "reach-valve")
    denv.close()
    success = load_arrays(open_dataset(meta["dataset"]["path"]))["next.success"].astype(np.float32)
    assert not np.array_equal(demos.rewards, success)  # the dataset's reward is the shaped one
    fitted = []
    monkeypatch.setattr(warmstart, "pretrain_value", lambda policy, obs, returns, *a, **k: fitted.append(returns) or (1.0, 0.5))
    cfg = _cfg(arch=meta["architecture"], env_kwargs={"reward_mode": "sparse"},
               warm_start={"target_entropy": 0.0, "value_pretrain_epochs": 1})
    model = build_model(cfg, make("reach-valve", reward_mode="sparse"))
    report = training.prepare_warm_start(model, cfg, bc_policy, demos, demos.obs)
    np.testing.assert_array_equal(fitted[0], discounted_returns(success, demos.episodes, cfg.ppo["gamma"]))
    assert report["value_targets"] == {"reward_mode": "sparse", "how": "relabelled: sparse from next.success"}


def test_finetune_cli_with_the_warm_start_preparations(bc_run, tmp_path, run_cli):
    ft = run_cli("finetune", "--task", "reach-valve", "--init", str(bc_run), "--timesteps", "256", "--target-entropy",
                 "0.4", "--value-pretrain", "3", "--out", str(tmp_path / "ft"), *SMALL_ARGS)
    assert ft.returncode == 0, ft.stderr[-3000:]
    config = json.loads((tmp_path / "ft" / "config.json").read_text())
    assert config["warm_start"] == {"target_entropy": 0.4, "value_pretrain_epochs": 3}
    report = config["warm_start_report"]
    assert report["entropy_after"] == pytest.approx(0.4, abs=1e-3) and report["value_loss_after"] < report["value_loss_before"]
    assert report["value_targets"] == {"reward_mode": "shaped", "how": "recorded"}


def test_ppo_decays_its_rate_and_saves_the_mean_of_its_last_policies(make, tmp_path):
    ppo = resolve_ppo("default", {**SMALL, "n_steps": 32, "batch_size": 32, "n_epochs": 1, "learning_rate_end": 0.0,
                                  "average_last": 0.5})
    model = build_model(_cfg(ppo=ppo), make("reach-valve"))
    snapshots, train, rates = [], model.train, []

    def spy():
        train()
        rates.append(model.policy.optimizer.param_groups[0]["lr"])
        if model._current_progress_remaining <= 0.5:
            snapshots.append([p.detach().clone() for p in model.policy.parameters()])

    model.train = spy
    model.learn(256)  # 8 rollouts of 32
    assert rates[0] == pytest.approx(3e-4 * (1 - 32 / 256)) and rates[-1] == 0.0  # linear to 0 by the last step
    assert model.averaged_updates == len(snapshots) == 5 and not th.equal(snapshots[0][0], snapshots[-1][0])
    mean = [th.stack(ps).mean(dim=0) for ps in zip(*snapshots)]
    model.save(tmp_path / "ppo.zip")
    for p, m in zip(PPO.load(str(tmp_path / "ppo.zip"), device="cpu").policy.parameters(), mean, strict=True):
        th.testing.assert_close(p.detach(), m)
    for bad, said in (({"learning_rate_end": 1.0}, "--learning-rate-end 1.0 must lie in 0..--learning-rate"),
                      ({"average_last": -0.1}, "--average-last -0.1 is outside"), ({"lr": 1.0}, "unknown hyper")):
        with pytest.raises(RunError, match=said):
            resolve_ppo("default", bad)


def test_stabiliser_schedules():
    s = Stabilisers(critic_warmup_steps=100, actor_lr_ramp_steps=100, bc_reg_weight=2.0, bc_reg_steps=200)
    assert s.actor_factor(50) == 0.0 and s.bc_weight(50) == 0.0
    assert 0 < s.actor_factor(120) < 1 and s.actor_factor(250) == 1.0
    assert s.bc_weight(100) == 2.0 and s.bc_weight(200) == pytest.approx(1.0) and s.bc_weight(400) == 0.0
    scaled = Stabilisers(critic_warmup_steps=100, actor_lr_scale=0.25)
    assert scaled.actor_factor(50) == 0.0 and scaled.actor_factor(150) == 0.25
    for bad in ({"bc_reg_loss": "l1"}, {"bc_reg_target": "expert"}, {"bc_reg_when": "never"}, {"actor_lr_scale": 0.0},
                {"actor_lr_scale": 1.5}):
        with pytest.raises(ValueError):
            Stabilisers(**bad)


@pytest.mark.parametrize("loss", ["mse", "kl"])
def test_bc_term_joins_the_optimiser_step(bc_run, make, loss):
    """With PPO's own gradients zero, the wrapped optimiser step moves the actor toward the BC
    targets when the BC weight is on (either divergence), and leaves it alone when it is off; a
    lower actor learning rate scales the actor's step."""
    from bc2rl.policy.network import action_targets

    bc_policy, meta = load_bc(bc_run)
    demos, denv = load_demonstrations(meta["dataset"]["path"], "reach-valve")
    denv.close()
    obs = th.as_tensor(demos.obs)
    targets = np.full((len(demos.obs), 4), 0.25, dtype=np.float32)  # uniform: far from BC's peaked output
    first_steps = {}
    for weight, scale in ((0.0, 1.0), (1.0, 1.0), (1.0, 0.5)):
        env = make("reach-valve")
        cfg = _cfg(arch=meta["architecture"], stabilisers={"critic_warmup_steps": 0, "actor_lr_ramp_steps": 0,
                                                           "bc_reg_weight": weight, "bc_reg_steps": 0,
                                                           "bc_reg_loss": loss, "actor_lr_scale": scale})
        model = build_model(cfg, env, demo_obs=demos.obs, demo_targets=targets)
        load_actor(model, bc_policy)
        mse = lambda: float(((action_targets(model.policy, obs).detach() - th.as_tensor(targets)) ** 2).mean())  # noqa: E731
        actor = lambda: th.cat([p.detach().flatten() for p in model._actor_params])  # noqa: E731
        before, start = mse(), actor()
        for k in range(20):
            model.policy.optimizer.zero_grad()
            model.policy.optimizer.step()
            if k == 0:
                first_steps[weight, scale] = float(th.linalg.norm(actor() - start))
        after = mse()
        if weight:
            assert after < 0.8 * before
        else:
            assert after == before
    assert first_steps[1.0, 0.5] == pytest.approx(0.5 * first_steps[1.0, 1.0], rel=1e-3) and first_steps[0.0, 1.0] == 0.0


def test_the_bc_term_targets_the_bc_policy_or_the_demonstrations(bc_run, make):
    """``bc_reg_target`` bc: the frozen BC policy's probabilities on the demonstration states;
    demos: the demonstrated actions, one-hot (the loss BC itself trained on)."""
    from bc2rl.policy.network import action_targets
    from bc2rl.rl.training import warm_start_inputs

    stab = {**NO_STABILISERS, "bc_reg_weight": 1.0}
    bc_policy, _, obs, to_bc, demos = warm_start_inputs(_cfg(init=str(bc_run), stabilisers=stab))
    with th.no_grad():
        np.testing.assert_allclose(to_bc, action_targets(bc_policy, th.as_tensor(obs)).numpy(), rtol=1e-6)
    _, _, obs_d, to_demos, _ = warm_start_inputs(_cfg(init=str(bc_run), stabilisers={**stab, "bc_reg_target": "demos"}))
    np.testing.assert_array_equal(obs_d, demos.obs)
    np.testing.assert_array_equal(to_demos, np.eye(4, dtype=np.float32)[demos.actions])
    assert not np.allclose(to_bc, to_demos)
    # the term draws the demonstrated frames as BC's loss weighed them: uniformly here, by rarity
    # after a class-weighted BC (so the rare keys BC learned are not pulled back out)
    from bc2rl.bc.trainer import class_weights
    from bc2rl.rl.training import demo_term_weights

    demos_cfg = _cfg(init=str(bc_run), stabilisers={**stab, "bc_reg_target": "demos"})
    meta = json.loads((Path(bc_run) / "bc_meta.json").read_text())
    assert demo_term_weights(demos_cfg, meta, demos) is None
    weighted = {**meta, "config": {**meta["config"], "class_weighting": "inverse"}}
    w = demo_term_weights(demos_cfg, weighted, demos)
    np.testing.assert_allclose(w, class_weights(demos.actions, np.arange(len(demos.actions)), "inverse"))
    assert demo_term_weights(_cfg(init=str(bc_run), stabilisers=stab), weighted, demos) is None  # target bc
    model = build_model(demos_cfg, make("reach-valve"), obs_d, to_demos, w)
    assert model._demo_p.sum() == pytest.approx(1.0) and model._demo_p.argmax() == w.argmax()


def test_the_default_bc_term_finishes_only_a_cut_short_bc_run(bc_run, expert_dataset, tmp_path):
    """``bc_reg_when`` unfinished: over a 1-epoch BC run (its loss still falling) BC's loss on the
    demonstrations joins PPO's; over a BC run that early stopping ended, it does not."""
    from bc2rl.bc.trainer import finished_training

    short = tmp_path / "bc1"
    run_bc(expert_dataset("reach-valve", 20), "reach-valve", short, BCConfig(epochs=1, eval_episodes=0), tensorboard=False)
    assert finished_training(json.loads((short / "bc_meta.json").read_text()))[0] is False
    assert finished_training(load_bc(bc_run)[1])[0] is True
    for init, on in ((short, True), (bc_run, False)):
        out = tmp_path / f"ft_{on}"
        run_training(_cfg(init=str(init), stabilisers=dict(STABILISER_DEFAULTS)), out, progress_bar=False)
        config = json.loads((out / "config.json").read_text())
        assert config["warm_start_report"]["bc_term"].startswith("on: the BC run was cut short" if on else "off:")
        assert config["stabilisers"] == STABILISER_DEFAULTS  # as asked; the report says what ran
        assert ("warmstart/bc_loss" in (out / "progress.csv").read_text().splitlines()[0]) == on


SMALL_ARGS = ["--n-steps", "128", "--batch-size", "64", "--n-epochs", "2", "--n-envs", "2", "--eval-freq", "256",
              "--eval-episodes", "5", "--checkpoint-freq", "256"]


def test_finetune_and_train_cli_end_to_end(bc_run, tmp_path, run_cli):
    ft = run_cli("finetune", "--task", "reach-valve", "--init", str(bc_run), "--timesteps", "512",
                 "--out", str(tmp_path / "ft"), *SMALL_ARGS)
    assert ft.returncode == 0, ft.stderr[-3000:]
    # test_ctrl_c_saves_the_model runs train in a process of its own
    tr = run_cli("train", "--task", "reach-valve", "--timesteps", "512", "--out", str(tmp_path / "ppo"),
                 "--learning-rate-end", "0", "--average-last", "0.5", "--select", "best", *SMALL_ARGS)
    assert tr.returncode == 0, tr.stderr[-3000:]
    from bc2rl.rl.models import load_model

    assert load_model(tmp_path / "ppo", "reach-valve").file.name == "best_model.zip"  # train names its best too
    for run in ("ft", "ppo"):
        folder = tmp_path / run
        for name in ("ppo.zip", "best_model.zip"):
            assert isinstance(PPO.load(str(folder / name), device="cpu"), PPO)
        rows = (folder / "curve.csv").read_text().strip().splitlines()
        assert rows[0] == ("env_steps,success_rate,success_low,success_high,mean_return,mean_length,"
                           "rollout_success_rate,wall_time")
        assert "train/approx_kl" in (folder / "progress.csv").read_text().splitlines()[0]
        assert len(rows) >= 3
        assert list((folder / "checkpoints").glob("ppo_*_steps.zip"))
        assert list((folder / "tensorboard").rglob("events.out.tfevents.*"))
        config = json.loads((folder / "config.json").read_text())
        assert config["ppo"]["n_steps"] == 128 and config["result"]["env_steps"] >= 512
        # fine-tuning's default BC term, off over this finished BC run; PPO from scratch has none
        assert config["stabilisers"] == (STABILISER_DEFAULTS if run == "ft" else NO_STABILISERS)
        assert "warmstart/bc_loss" not in (folder / "progress.csv").read_text().splitlines()[0]
        if run == "ft":
            assert config["warm_start_report"]["bc_term"].startswith("off: the BC run finished")
            # a constant rate (resolved to it) and no averaging unless asked
            assert config["ppo"]["learning_rate_end"] == config["ppo"]["learning_rate"]
            assert config["ppo"]["average_last"] == 0.0 and "averaged_updates" not in config["result"]
        else:  # 2 rollouts of 2 × 128 steps: both updates come at or after the run's half
            assert config["ppo"]["learning_rate_end"] == 0.0 and config["result"]["averaged_updates"] == 2
    again = run_cli("train", "--task", "reach-valve", "--timesteps", "512", "--out", str(tmp_path / "ppo"), *SMALL_ARGS)
    assert again.returncode == 2 and "already exists" in again.stderr


def test_eval_cli_on_a_known_policy(bc_run, run_cli):
    report = json.loads((bc_run / "bc_report.json").read_text())
    r = run_cli("eval", str(bc_run), "--task", "reach-valve", "--episodes", "20")
    assert r.returncode == 0, r.stderr
    line = next(x for x in r.stdout.splitlines() if "deterministic" in x)
    assert f"{report['deterministic']['success_rate']:.1%}" in line


def test_mismatched_checkpoints_are_refused(bc_run, tmp_path, make, run_cli):
    _, meta = load_bc(bc_run)
    with pytest.raises(WarmStartError, match="trained for reach-valve"):
        check_compatible(meta, "push-valve", make("push-valve"))
    with pytest.raises(WarmStartError, match="action space"):
        check_compatible(meta, "reach-valve", make("reach-valve", continuous=True))
    with pytest.raises(WarmStartError, match="observation space"):
        check_compatible(meta, "reach-valve", make("reach-valve", active_joints=(2, 3, 4)))
    r = run_cli("finetune", "--task", "push-valve", "--init", str(bc_run), "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "trained for reach-valve" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = run_cli("finetune", "--task", "reach-valve", "--init", str(tmp_path), "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "not a BC run" in r.stderr
    r = run_cli("eval", str(bc_run), "--task", "push-valve")
    assert r.returncode == 2 and "trained for reach-valve" in r.stderr
    assert not (tmp_path / "x").exists()
    with pytest.raises(RunError, match="batch size"):
        run_training(_cfg(ppo=resolve_ppo("default", {"n_steps": 16, "batch_size": 64})), tmp_path / "y")


def test_ctrl_c_saves_the_model(tmp_path):
    out = tmp_path / "ppo"
    log = (tmp_path / "stderr.txt").open("w")  # a file, not a pipe: the progress bar must never block on a full pipe
    proc = subprocess.Popen([sys.executable, str(REPO / "cli.py"), "train", "--task", "reach-valve", "--timesteps",
                             "1000000", "--out", str(out), "--n-envs", "1", *SMALL_ARGS[:6], "--eval-freq", "256",
                             "--eval-episodes", "2"],
                            stdout=subprocess.DEVNULL, stderr=log, start_new_session=True,
                            # a background shell (nohup, `&`) starts children with SIGINT ignored
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 180
    curve = out / "curve.csv"
    while time.time() < deadline and (not curve.exists() or len(curve.read_text().splitlines()) < 3):
        time.sleep(0.5)  # wait for the evaluations at steps 0 and 256: training is under way
    os.killpg(proc.pid, signal.SIGINT)
    proc.wait(timeout=120)
    log.close()
    assert proc.returncode == 130, (tmp_path / "stderr.txt").read_text()[-2000:]
    model = PPO.load(str(out / "ppo.zip"), device="cpu")
    assert 0 < model.num_timesteps < 1_000_000
    assert json.loads((out / "config.json").read_text())["result"]["interrupted"] is True
