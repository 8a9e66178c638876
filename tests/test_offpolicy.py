"""The off-policy learners with the demonstrations kept (bc2rl.rl.offpolicy): the margin loss, the
fixed demonstration buffer and its share of every batch, training end to end with save, SB3 load
and eval, compare's dqn_demo, and the refusals."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv

from bc2rl.datasets.transitions import Transitions
from bc2rl.policy.evaluation import CURVE_SEED_BASE, evaluate
from bc2rl.rl.models import load_model
from bc2rl.rl.offpolicy import (DemoSAC, LayerNormCritic, OffPolicyError, attach_demonstrations, build_offpolicy,
                                large_margin_loss, penalise_takeovers, resolve_offpolicy)

SMALL = ["--batch-size", "32", "--learning-starts", "100", "--pretrain-steps", "10", "--buffer-size", "1000",
         "--eval-freq", "100", "--eval-episodes", "1", "--checkpoint-freq", "100", "--torch-threads", "1"]


def test_the_margin_loss_is_zero_once_the_demonstrated_action_leads_by_the_margin():
    actions = th.tensor([[1], [0]])
    labelled = th.tensor([True, True])
    leads = th.tensor([[0.0, 1.0, 0.1], [1.0, 0.1, 0.0]])  # a_E leads every other by >= 0.8
    assert large_margin_loss(leads, actions, labelled, 0.8).item() == 0.0
    short = th.tensor([[0.0, 0.5, 0.1], [1.0, 0.2, 0.0]])  # row 0 leads by 0.4 only: loss 0.4 there, mean 0.2
    assert large_margin_loss(short, actions, labelled, 0.8).item() == pytest.approx(0.2)
    # unlabelled rows (a policy's own frames) never count
    assert large_margin_loss(short, actions, th.tensor([False, True]), 0.8).item() == 0.0


def _fake_transitions(n: int, obs_dim: int, marker: float) -> Transitions:
    """Two episodes whose observations are all ``marker`` (outside the env's [-1, 1]), so a batch's
    demonstration rows can be counted; the first half is unlabelled (a policy's own frames)."""
    obs = np.full((n, obs_dim), marker, np.float32)
    ends = np.zeros(n, bool)
    ends[[n // 2 - 1, n - 1]] = True
    return Transitions(obs=obs, actions=np.arange(n) % 4, rewards=ends.astype(np.float32), next_obs=obs.copy(),
                       terminated=ends, truncated=np.zeros(n, bool), episodes=(np.arange(n) >= n // 2).astype(np.int64),
                       labelled=np.arange(n) >= n // 2)


def test_rlif_penalises_the_policy_step_before_each_takeover_only():
    t = _fake_transitions(8, 3, 0.0)  # episode 0: frames 0-3, the policy's; episode 1: frames 4-7, the operator's
    t.labelled[:] = [False, True, True, False, False, False, True, True]  # takeovers from frames 1 and 6
    out = penalise_takeovers(t, 0.5)
    np.testing.assert_allclose(out.rewards - t.rewards, [-0.5, 0, 0, 0, 0, -0.5, 0, 0])
    # frame 3 (episode 0's last) is followed by episode 1's frames, never a takeover of its own
    demos = _fake_transitions(8, 3, 0.0)
    demos.labelled[:] = True
    np.testing.assert_array_equal(penalise_takeovers(demos, 0.5).rewards, demos.rewards)


def test_the_demonstrations_stay_fixed_and_fill_their_share_of_every_batch(make):
    env = DummyVecEnv([lambda: make("reach-valve")])
    params = resolve_offpolicy("dqn", {"batch_size": 32, "learning_starts": 50, "buffer_size": 300, "demo_share": 0.25})
    model = build_offpolicy("dqn", params, env, None, seed=0)
    demos = attach_demonstrations(model, _fake_transitions(40, env.observation_space.shape[0], 7.0), 0.25)
    before = {k: getattr(demos, k).copy() for k in ("observations", "actions", "rewards", "dones", "next_observations")}
    model.set_logger(Logger(None, []))
    model.pretrain(10)
    seen = []
    sample = model.replay_buffer.sample_mixed

    def spy(batch_size, env=None):
        data, labelled = sample(batch_size, env)
        seen.append((data, labelled))
        return data, labelled

    model.replay_buffer.sample_mixed = spy
    model.learn(300)  # the online buffer (300) fills and wraps around
    assert model.replay_buffer.full and 240 <= len(seen) <= 251
    for data, labelled in seen:
        from_demos = (data.observations == 7.0).all(dim=1)
        assert int(from_demos.sum()) == 8  # round(0.25 × 32), every batch
        assert not labelled[~from_demos].any() and from_demos[labelled].all()
    assert any(labelled.any() and not labelled[24:].all() for _, labelled in seen)  # labelled and unlabelled demos
    for key, value in before.items():
        assert np.array_equal(getattr(demos, key), value), key
    assert not (model.replay_buffer.observations == 7.0).any()  # no demonstration went to the online buffer
    with pytest.raises(RuntimeError, match="fixed"):
        demos.add(before["observations"][0], before["observations"][0], np.zeros(1), np.zeros(1), np.zeros(1), [{}])


def test_weight_averaging_gives_the_final_model_the_mean_of_the_last_updates(make, tmp_path):
    env = DummyVecEnv([lambda: make("reach-valve")])
    params = resolve_offpolicy("dqn", {"batch_size": 16, "learning_starts": 20, "average_last": 0.5})
    model = build_offpolicy("dqn", params, env, None, seed=0)
    attach_demonstrations(model, _fake_transitions(40, env.observation_space.shape[0], 7.0), 0.5)
    model.set_logger(Logger(None, []))
    snapshots, step = [], model.policy.optimizer.step

    def spy(*args, **kwargs):
        out = step(*args, **kwargs)
        if model._current_progress_remaining <= 0.5:
            snapshots.append([p.detach().clone() for p in model.q_net.parameters()])
        return out

    model.policy.optimizer.step = spy
    model.learn(120)
    assert model.averaged_updates == len(snapshots) and 55 <= len(snapshots) <= 61  # the last half's updates
    assert not th.equal(snapshots[0][0], snapshots[-1][0])
    mean = [th.stack(ps).mean(dim=0) for ps in zip(*snapshots)]
    for net in (model.q_net, model.q_net_target):
        for p, m in zip(net.parameters(), mean):
            th.testing.assert_close(p.detach(), m)
    model.save(tmp_path / "dqn.zip")
    loaded = DQN.load(str(tmp_path / "dqn.zip"), device="cpu")
    for p, m in zip(loaded.q_net.parameters(), mean):
        th.testing.assert_close(p.detach(), m)
    # DQN's rate decays to 0 by default where the reward is sparse, and stays constant where it is shaped
    assert resolve_offpolicy("dqn", {}, {"reward_mode": "sparse"})["learning_rate_end"] == 0.0
    assert resolve_offpolicy("dqn", {}, {})["learning_rate_end"] == resolve_offpolicy("dqn")["learning_rate"]
    # and its weights are averaged over the second half by default where the rate decays to 0, only
    assert resolve_offpolicy("dqn", {}, {"reward_mode": "sparse"})["average_last"] == 0.5
    assert resolve_offpolicy("dqn", {"learning_rate_end": 0.0})["average_last"] == 0.5
    assert resolve_offpolicy("dqn", {}, {})["average_last"] == 0.0
    assert resolve_offpolicy("dqn", {"average_last": 0.0}, {"reward_mode": "sparse"})["average_last"] == 0.0
    with pytest.raises(OffPolicyError, match="--average-last 1.5 is outside"):
        resolve_offpolicy("dqn", {"average_last": 1.5})
    with pytest.raises(OffPolicyError, match="average_last is not sac's"):
        resolve_offpolicy("sac", {"average_last": 0.5})


@pytest.fixture(scope="module")
def dataset(expert_dataset):
    return expert_dataset("reach-valve", 3)


def test_dqn_trains_saves_loads_and_evaluates(dataset, tmp_path, run_cli):
    out = tmp_path / "dqn"
    # no --algo: a sparse reward, Discrete actions and demonstrations make DQN finetune's default
    r = run_cli("finetune", "--task", "reach-valve", "--env-kwargs", '{"reward_mode": "sparse"}', "--dataset",
                str(dataset), "--timesteps", "200", "--out", str(out), "--conservative-weight", "0.5", "--anchor-weight",
                "0.5", "--select", "best", *SMALL)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "--algo dqn: the reward is sparse" in r.stdout
    config = json.loads((out / "config.json").read_text())
    assert config["algo"] == "dqn" and config["demos"] == [str(dataset)]
    assert config["offpolicy"]["batch_size"] == 32 and config["offpolicy"]["n_step"] == 3
    assert config["warm_start_report"]["demo_transitions"] > 0 and config["result"]["env_steps"] == 200
    rows = (out / "curve.csv").read_text().splitlines()
    assert [int(x.split(",")[0]) for x in rows[1:]] == [0, 100, 200]
    progress = (out / "progress.csv").read_text()
    assert all(f"train/{term}_loss" in progress for term in ("margin", "conservative", "anchor"))
    assert config["offpolicy"]["conservative_weight"] == 0.5 and config["offpolicy"]["anchor_weight"] == 0.5
    # --select best: the folder names the curve's best checkpoint, and finetune says so first
    assert config["select"] == "best" and config["result"]["selected"] == "best_model.zip"
    assert load_model(out, "reach-valve").file == out / "best_model.zip"
    assert f"the run's model is its selected checkpoint {out / 'best_model.zip'}" in " ".join(r.stdout.split())
    for name in ("dqn.zip", "best_model.zip", "start_model.zip"):
        model = DQN.load(str(out / name), device="cpu")  # SB3's own load opens it
        assert model.margin == 0.8 and model.double_q
    # the start: the policy the curve's first point measured (after the pre-training, before any update)
    start = load_model(out / "start_model.zip", "reach-valve")
    first = float(rows[1].split(",")[1])
    again = evaluate(start.policy, "reach-valve", config["env_kwargs"], config["eval_episodes"],
                     modes=("deterministic",), seed=CURVE_SEED_BASE)["deterministic"]["success_rate"]
    final_weights = th.nn.utils.parameters_to_vector(load_model(out / "dqn.zip", "reach-valve").policy.policy.parameters())
    assert again == first and not th.equal(th.nn.utils.parameters_to_vector(start.policy.policy.parameters()), final_weights)
    # by default the rate decays linearly from 3e-4 toward 0 over the run
    final = DQN.load(str(out / "dqn.zip"), device="cpu")
    assert final.lr_schedule(1.0) == pytest.approx(3e-4) and final.lr_schedule(0.0) == 0.0
    assert final.policy.optimizer.param_groups[0]["lr"] < 3e-4 / 10
    assert any((out / "checkpoints").iterdir()) and (out / "tensorboard").is_dir()
    r = run_cli("eval", str(out), "--episodes", "2")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "DQN" in r.stdout and "best_model.zip" in "".join(r.stdout.split()) and "deterministic" in r.stdout


def test_sac_trains_saves_loads_and_evaluates(dataset, tmp_path, run_cli):
    out = tmp_path / "sac"
    r = run_cli("finetune", "--task", "reach-valve", "--algo", "sac", "--dataset", str(dataset), "--env-kwargs",
                '{"continuous": true}', "--timesteps", "200", "--n-critics", "3", "--critic-hidden", "32,32", "--out",
                str(out), *SMALL)
    assert r.returncode == 0, r.stderr[-3000:]
    model = DemoSAC.load(str(out / "sac.zip"), device="cpu")
    critics = model.policy.critic
    assert isinstance(critics, LayerNormCritic) and len(critics.q_networks) == 3
    # critics of their own layers (ReLU, RLPD's, by default) beside the actor of BC's architecture, as saved
    layers = critics.q_networks[0]
    assert [m.out_features for m in layers if isinstance(m, th.nn.Linear)] == [32, 32, 1]
    assert any(isinstance(m, th.nn.LayerNorm) for m in layers) and any(isinstance(m, th.nn.ReLU) for m in layers)
    actor = [m for m in model.policy.actor.latent_pi if isinstance(m, th.nn.Linear)]
    assert [m.out_features for m in actor] == [400, 400] and isinstance(model.policy.actor.latent_pi[1], th.nn.Tanh)
    assert (resolve_offpolicy("sac")["critic_hidden"], resolve_offpolicy("sac")["critic_activation"]) == ([256, 256], "relu")
    for bad, message in (({"critic_hidden": [256, 0]}, "--critic-hidden"), ({"critic_activation": "gelu"}, "choose")):
        with pytest.raises(OffPolicyError, match=message):
            resolve_offpolicy("sac", bad)
    assert model.critic_target.target_subset == 2
    obs, act = th.zeros(4, model.observation_space.shape[0]), th.zeros(4, model.action_space.shape[0])
    assert len(model.critic_target(obs, act)) == 2 and len(critics(obs, act)) == 3
    r = run_cli("eval", str(out), "--episodes", "2")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "SAC" in r.stdout


@pytest.mark.parametrize("algo, continuous", [("dqn", False), ("sac", True)])
def test_the_network_starts_from_the_bc_actor(algo, continuous, dataset, tmp_path, run_cli):
    """DQN's Q network (--q-from-bc) and SAC's actor (--actor-from-bc) start as the BC run's actor."""
    from bc2rl.bc.trainer import load_bc

    kwargs = json.dumps({"continuous": continuous})
    bc = run_cli("bc", "--dataset", str(dataset), "--task", "reach-valve", "--epochs", "2", "--eval-episodes", "0",
                 *(["--continuous"] if continuous else []), "--out", str(tmp_path / "bc"))
    assert bc.returncode == 0, bc.stderr[-3000:]
    flag = "--q-from-bc" if algo == "dqn" else "--actor-from-bc"
    args = ("finetune", "--task", "reach-valve", "--algo", algo, "--env-kwargs", kwargs, "--timesteps", "100",
            "--dataset", str(dataset), flag, "--out", str(tmp_path / algo), *SMALL)
    refused = run_cli(*args)
    assert refused.returncode == 2 and f"{flag} starts the" in refused.stderr and "pass --init BC_RUN" in refused.stderr
    # no update before the run ends (learning starts later, no pre-training): the saved model is the loaded one
    r = run_cli(*args[:-len(SMALL)], "--init", str(tmp_path / "bc"), "--learning-starts", "1000", "--pretrain-steps",
                "0", "--eval-freq", "100", "--eval-episodes", "1", "--torch-threads", "1")
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads((tmp_path / algo / "config.json").read_text())["warm_start_report"][flag[2:].replace("-", "_")]
    policy, _ = load_bc(tmp_path / "bc")
    obs = th.as_tensor(np.random.default_rng(0).uniform(-1, 1, (16, policy.observation_space.shape[0])),
                       dtype=th.float32)
    dist = policy.get_distribution(obs).distribution
    if algo == "dqn":
        model = DQN.load(str(tmp_path / "dqn" / "dqn.zip"), device="cpu")
        q = model.q_net(obs)
        th.testing.assert_close(q - q.logsumexp(-1, keepdim=True), dist.logits)  # Q values are BC's logits
    else:
        model = DemoSAC.load(str(tmp_path / "sac" / "sac.zip"), device="cpu")
        mean, log_std, _ = model.actor.get_action_dist_params(obs)
        th.testing.assert_close(mean, dist.mean)  # SAC squashes it: its greedy action is tanh(BC's mean)
        th.testing.assert_close(log_std, dist.stddev.log())
        # its entropy coefficient starts at 0.01, not SB3's 1, which would widen the copied actor
        assert model.ent_coef == "auto_0.01" and resolve_offpolicy("sac")["ent_coef"] == "auto"


@pytest.mark.parametrize("args, message", [
    (["--algo", "dqn", "--env-kwargs", '{"continuous": true}'], "dqn learns Discrete actions but this env's are Box"),
    (["--algo", "sac"], "sac learns Box actions but this env's are Discrete"),
    (["--algo", "dqn", "--demo-share", "1"], "--demo-share 1.0 is outside [0, 1)"),
    (["--algo", "dqn", "--ent-coef", "0.01"], "--ent-coef is PPO's"),
    (["--n-step", "3"], "--n-step, --dataset are for --algo dqn or sac"),  # the shaped reward: PPO by default
    (["--env-kwargs", '{"reward_mode": "sparse"}', "--ent-coef", "0.01"], "--dataset is for --algo dqn or sac"),
    (["--algo", "dqn", "--task", "push-valve"], "holds reach-valve episodes, not push-valve"),
    (["--algo", "dqn", "--anchor-weight", "1", "--pretrain-steps", "0"], "--anchor-weight holds the run to its start"),
    (["--algo", "dqn", "--select", "last"], "unknown --select 'last': choose final or best"),
])
def test_refused_combinations_fail_in_one_line(args, message, dataset, tmp_path, run_cli):
    task = [] if "--task" in args else ["--task", "reach-valve"]
    r = run_cli("finetune", *task, *args, "--dataset", str(dataset), "--out", str(tmp_path / "x"), "--timesteps", "100")
    assert r.returncode == 2, r.stdout
    assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "x").exists()


@pytest.mark.usefixtures("fast_bootstrap")
def test_compare_runs_dqn_demo_with_the_heldout_evaluation(tmp_path):
    from bc2rl.experiments.compare import CompareConfig, check_resumable, offpolicy_run_config, run_compare

    cfg = CompareConfig(task="reach-valve", variant="thesis", seeds=1, timesteps=200, demos=2, eval_freq=100,
                        eval_episodes=2, heldout_episodes=3, workers=1, methods=("dqn_demo",),
                        offpolicy={"dqn": {"batch_size": 32, "learning_starts": 64, "pretrain_steps": 10}})
    results = run_compare(cfg, tmp_path / "cmp")
    entry = results["methods"]["dqn_demo"]
    assert entry["heldout"]["episodes_per_seed"] == 3
    run = json.loads((tmp_path / "cmp" / "seed_0" / "dqn_demo" / "config.json").read_text())
    assert run["algo"] == "dqn" and run["offpolicy"]["pretrain_steps"] == 10
    assert run["demos"] == [str(tmp_path / "cmp" / "seed_0" / "dataset")]  # the seed's own draw
    assert "| DQN with demonstrations" in (tmp_path / "cmp" / "results.md").read_text()
    # a resume is judged on the settings the runs used, not on the overrides asked: a changed default
    # (here a run recorded before learning_rate_end existed, i.e. at a constant rate) is caught
    path = tmp_path / "cmp" / "seed_0" / "dqn_demo" / "config.json"
    del run["offpolicy"]["learning_rate_end"]
    path.write_text(json.dumps(run))
    grown = replace(cfg, seeds=2, offpolicy={"dqn": {**cfg.offpolicy["dqn"], "learning_rate_end": 0.0}})
    # (and with the decay asked, the weight averaging that is its default)
    with pytest.raises(ValueError, match=r"dqn learning_rate_end: 0.0003 there, 0.0 asked; dqn average_last: 0.0 "
                                         r"there, 0.5 asked\): pass them in --offpolicy"):
        check_resumable(grown, tmp_path / "cmp")
    constant = {"dqn": {**cfg.offpolicy["dqn"], "learning_rate_end": 3e-4}}
    assert check_resumable(replace(cfg, offpolicy=constant), tmp_path / "cmp")["offpolicy"] == constant
    with pytest.raises(ValueError, match="--offpolicy-kwargs: margin is not sac's"):
        CompareConfig(task="reach-valve", methods=("sac_demo",), offpolicy={"sac": {"margin": 0.5}})
    # a run that starts from BC starts from its seed's BC run, which the compare must then train
    box, from_bc = {"continuous": True}, {"sac": {"actor_from_bc": True}}
    with pytest.raises(ValueError, match="actor_from_bc starts sac_demo from BC's runs: add bc to --methods"):
        CompareConfig(task="reach-valve", env_kwargs=box, methods=("sac_demo",), offpolicy=from_bc)
    both = CompareConfig(task="reach-valve", env_kwargs=box, methods=("bc", "sac_demo"), offpolicy=from_bc)
    assert offpolicy_run_config(both, "sac_demo", 0, box, tmp_path / "d", tmp_path / "bc").init == str(tmp_path / "bc")
    assert offpolicy_run_config(cfg, "dqn_demo", 0, {}, tmp_path / "d", tmp_path / "bc").init is None


def test_the_conservative_term_pushes_down_what_the_data_did_not_take():
    from bc2rl.rl.offpolicy import conservative_loss, recorded_offpolicy, resolve_offpolicy

    q = th.tensor([[1.0, 2.0, 0.0], [0.5, 0.5, 0.5]], requires_grad=True)
    actions = th.tensor([[1], [0]])
    loss = conservative_loss(q, actions)
    expected = (th.logsumexp(q[0], 0) - 2.0 + th.logsumexp(q[1], 0) - 0.5) / 2
    assert loss.item() == pytest.approx(expected.item())
    loss.backward()
    # a step down the loss lowers the untaken actions' values and raises the taken one's
    assert q.grad[0, 1] < 0 and q.grad[0, 0] > 0 and q.grad[0, 2] > 0 and q.grad[1, 0] < 0
    assert resolve_offpolicy("dqn")["conservative_weight"] == 0.0  # off by default: every figure as it was
    assert recorded_offpolicy("dqn", {"learning_rate": 3e-4})["conservative_weight"] == 0.0  # runs before it had none
    with pytest.raises(OffPolicyError, match="--conservative-weight -1"):
        resolve_offpolicy("dqn", {"conservative_weight": -1.0})
    with pytest.raises(OffPolicyError, match="not sac's"):
        resolve_offpolicy("sac", {"conservative_weight": 1.0})


def test_the_anchor_holds_the_online_greedy_actions_to_the_start(make):
    import copy

    from bc2rl.rl.offpolicy import recorded_offpolicy

    def greedy_agreement(anchor_weight: float) -> float:
        env = DummyVecEnv([lambda: make("reach-valve")])
        params = resolve_offpolicy("dqn", {"batch_size": 32, "learning_starts": 20, "learning_rate": 3e-3,
                                           "anchor_weight": anchor_weight})
        model = build_offpolicy("dqn", params, env, {"hidden": [64, 64]}, seed=0)
        attach_demonstrations(model, _fake_transitions(40, env.observation_space.shape[0], 7.0), 0.25)
        model.set_logger(Logger(None, []))
        model.pretrain(20)
        start = copy.deepcopy(model.q_net)
        model.learn(80)
        seen = th.as_tensor(model.replay_buffer.observations[:80, 0])
        with th.no_grad():
            return float((model.q_net(seen).argmax(1) == start(seen).argmax(1)).float().mean())

    # the anchor is a margin loss on the online rows toward the start's greedy action: with it the
    # online updates keep far more of what the start does on the states the run visited
    free, held = greedy_agreement(0.0), greedy_agreement(5.0)
    assert held > 0.9 and held > free + 0.2, (free, held)
    assert resolve_offpolicy("dqn")["anchor_weight"] == 0.0  # off by default: every figure as it was
    assert recorded_offpolicy("dqn", {"learning_rate": 3e-4})["anchor_weight"] == 0.0
    with pytest.raises(OffPolicyError, match="--anchor-weight -1"):
        resolve_offpolicy("dqn", {"anchor_weight": -1.0})



def test_a_crashed_run_resumes_from_its_last_point_and_goes_on_the_same_way_every_time(dataset, tmp_path, run_cli,
                                                                                    monkeypatch):
    import shutil

    from bc2rl.rl import training

    out = tmp_path / "dqn"
    args = ["finetune", "--task", "reach-valve", "--env-kwargs", '{"reward_mode": "sparse"}', "--dataset", str(dataset),
            "--timesteps", "400", "--out", str(out), *SMALL[:-4], "--checkpoint-freq", "200", "--torch-threads", "1"]
    step = training.CurveCallback._on_step

    def crash(self):  # the machine goes down between two resume points
        if self.num_timesteps >= 250:
            raise RuntimeError("power cut")
        return step(self)

    monkeypatch.setattr(training.CurveCallback, "_on_step", crash)
    with pytest.raises(RuntimeError, match="power cut"):
        run_cli(*args)
    monkeypatch.setattr(training.CurveCallback, "_on_step", step)
    assert not (out / "dqn.zip").exists() and (out / "resume" / "state.json").exists()
    shutil.copytree(out, tmp_path / "again")
    shutil.copytree(out, tmp_path / "third")
    r = run_cli(*args, "--resume")
    assert r.returncode == 0, r.stderr[-3000:]
    config = json.loads((out / "config.json").read_text())
    assert config["resumed_at"] == [200] and config["result"]["env_steps"] == 400
    assert not (out / "resume").exists()  # a finished run keeps no resume point
    rows = (out / "curve.csv").read_text().splitlines()[1:]
    assert [int(x.split(",")[0]) for x in rows] == [0, 100, 200, 300, 400]  # none twice, the dead run's after 200 dropped
    assert (out / "progress_until_200.csv").exists()  # the killed run's log kept beside the resumed one's
    import csv

    first = next(csv.DictReader((out / "progress.csv").open()))  # it went on from the point, not from the start
    assert int(first["time/total_timesteps"]) > 200 and int(first["train/n_updates"]) > 100, first
    # from the same point, the same run: to the bit
    again = tmp_path / "again"
    r = run_cli(*[a if a != str(out) else str(again) for a in args], "--resume")
    assert r.returncode == 0, r.stderr[-3000:]
    for a, b in zip(DQN.load(str(out / "dqn.zip"), device="cpu").q_net.parameters(),
                    DQN.load(str(again / "dqn.zip"), device="cpu").q_net.parameters()):
        assert th.equal(a, b)
    # and refused in one line: another setting, a finished run, with --overwrite
    third = [a if a != str(out) else str(tmp_path / "third") for a in args]
    for given, said in (([a if a != "400" else "800" for a in third], "--timesteps differs"),
                        (args, "has finished its 400 env steps"), ([*third, "--overwrite"], "pass one of them")):
        r = run_cli(*given, "--resume")
        assert r.returncode == 2 and said in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
