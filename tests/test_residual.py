"""Residual PPO: its base's policy before any update, the value warm-up, save/load/eval, refusals."""

import json

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

from bc2rl.bc.trainer import BCConfig, load_bc, run_bc
from bc2rl.envs.experts import make_expert
from bc2rl.experiments.compare import CompareConfig, run_compare
from bc2rl.policy.evaluation import HELDOUT_SEED_BASE, evaluate, outcomes
from bc2rl.policy.network import ACTOR_PREFIXES, CRITIC_PREFIXES
from bc2rl.rl.models import load_model
from bc2rl.rl.residual import EXPERT_CONFIDENCE, ResidualObservation, ResidualSpec
from bc2rl.rl.training import NO_STABILISERS, RunConfig, build_model, make_run_env, resolve_ppo

SMALL = {"n_steps": 128, "batch_size": 64, "n_epochs": 2}
SMALL_ARGS = ["--n-steps", "128", "--batch-size", "64", "--n-epochs", "2", "--n-envs", "1", "--eval-freq", "256",
              "--eval-episodes", "4", "--checkpoint-freq", "256"]


@pytest.fixture(scope="module")
def bc_runs(tmp_path_factory, expert_dataset):
    """A discrete and a continuous BC policy of reach-valve (the thesis variant), briefly trained."""
    root = expert_dataset("reach-valve", 10)
    runs = {}
    for continuous in (False, True):
        out = tmp_path_factory.mktemp("bc") / f"bc_{'box' if continuous else 'discrete'}"
        run_bc(root, "reach-valve", out, BCConfig(epochs=2, eval_episodes=0),
               env_kwargs={"continuous": True} if continuous else None)
        runs[continuous] = out
    return runs


def _cfg(residual: dict, env_kwargs: dict | None = None, **kw) -> RunConfig:
    return RunConfig(task="reach-valve", timesteps=256, env_kwargs=env_kwargs or {}, ppo=resolve_ppo("default", SMALL),
                     residual=residual, n_envs=1, eval_freq=128, eval_episodes=4, checkpoint_freq=10**9, **kw)


@pytest.mark.parametrize("base", ["expert", "bc"])
@pytest.mark.parametrize("continuous", [False, True])
def test_before_any_update_the_residual_policy_acts_as_its_base(base, continuous, bc_runs, make):
    spec = {"base": base, "init": str(bc_runs[continuous]) if base == "bc" else None}
    kwargs = {"continuous": True} if continuous else {}
    cfg = _cfg(spec, kwargs)
    env = make_run_env("reach-valve", kwargs, spec)
    model = build_model(cfg, DummyVecEnv([lambda: make_run_env("reach-valve", kwargs, spec)]))
    plain = make("reach-valve", **kwargs)
    if base == "expert":
        expert = make_expert(plain)
        act = lambda obs: expert()  # noqa: E731
    else:
        bc_policy = load_bc(bc_runs[continuous])[0]
        act = lambda obs: bc_policy.predict(obs, deterministic=True)[0]  # noqa: E731
    try:
        for seed in range(HELDOUT_SEED_BASE, HELDOUT_SEED_BASE + 5):  # every step of every episode
            obs, _ = env.reset(seed=seed)
            base_obs, _ = plain.reset(seed=seed)
            done, steps = False, 0
            while not done:
                mine, _ = model.predict(obs, deterministic=True)
                theirs = act(base_obs)
                np.testing.assert_allclose(np.asarray(mine, dtype=float), np.asarray(theirs, dtype=float), atol=1e-6)
                obs, _, term, trunc, _ = env.step(mine)
                base_obs, _, _, _, _ = plain.step(theirs)
                np.testing.assert_array_equal(obs[:len(base_obs)], base_obs)  # the two envs stay in step
                done, steps = term or trunc, steps + 1
            assert steps > 0
    finally:
        env.close()
    head = model.policy.action_net.linear
    assert not head.weight.any() and not head.bias.any()  # the residual starts at exactly zero
    if continuous:
        assert np.allclose(np.exp(model.policy.log_std.detach().numpy()), 0.1)  # the initial standard deviation


def test_the_expert_base_is_a_softened_one_hot(make):
    env = ResidualObservation(make("reach-valve"), ResidualSpec("expert"))
    obs, _ = env.reset(seed=HELDOUT_SEED_BASE)
    logits = obs[-env.action_space.n:]
    probs = np.exp(logits)
    assert probs.sum() == pytest.approx(1.0, abs=1e-5) and probs.max() == pytest.approx(EXPERT_CONFIDENCE)
    assert env.observation_space.contains(obs)


def test_the_value_warmup_trains_the_critic_and_freezes_the_actor():
    spec = {"base": "expert"}
    cfg = _cfg(spec, stabilisers={**NO_STABILISERS, "critic_warmup_steps": 384})
    model = build_model(cfg, DummyVecEnv([lambda: make_run_env("reach-valve", {}, spec)]))

    def split():
        sd = {k: v.clone() for k, v in model.policy.state_dict().items()}
        return ({k: v for k, v in sd.items() if k.startswith(ACTOR_PREFIXES)},
                {k: v for k, v in sd.items() if k.startswith(CRITIC_PREFIXES)})

    actor0, critic0 = split()
    assert "action_net.linear.weight" in actor0
    model.learn(256, reset_num_timesteps=False)  # updates at 128 and 256 steps: inside the warm-up
    actor1, critic1 = split()
    assert all(th.equal(actor0[k], actor1[k]) for k in actor0)
    assert any(not th.equal(critic0[k], critic1[k]) for k in critic0)
    model.learn(256, reset_num_timesteps=False)  # past it
    actor2, _ = split()
    assert any(not th.equal(actor1[k], actor2[k]) for k in actor1)


def test_residual_runs_save_load_and_evaluate(bc_runs, tmp_path, run_cli):
    out = tmp_path / "res"
    r = run_cli("finetune", "--task", "reach-valve", "--residual", "bc", "--init", str(bc_runs[False]), "--timesteps",
                "256", "--value-warmup", "100000", "--out", str(out), *SMALL_ARGS)
    assert r.returncode == 0, r.stderr[-3000:]
    config = json.loads((out / "config.json").read_text())
    assert config["residual"]["base"] == "bc" and config["stabilisers"]["critic_warmup_steps"] == 100_000
    assert config["init"] is None
    ppo = PPO.load(str(out / "ppo.zip"), device="cpu")  # plain PPO.load opens it
    assert not ppo.policy.action_net.linear.weight.any()  # the whole run was the value warm-up
    loaded = load_model(out)
    assert loaded.kind == "residual" and loaded.residual.init == str(bc_runs[False])
    mine = evaluate(loaded.policy, "reach-valve", {}, 10, modes=("deterministic",), wrap=loaded.wrap)
    base = evaluate(load_bc(bc_runs[False])[0], "reach-valve", {}, 10, modes=("deterministic",))
    assert outcomes(mine) == outcomes(base)  # still the base: the actor never moved
    r = run_cli("eval", str(out), "--episodes", "10", "--video", str(tmp_path / "res.mp4"))
    assert r.returncode == 0, r.stderr[-3000:]
    line = next(x for x in r.stdout.splitlines() if "deterministic" in x)
    assert f"{mine['deterministic']['success_rate']:.1%}" in line and "RESIDUAL" in r.stdout
    assert (tmp_path / "res.mp4").stat().st_size > 0


@pytest.mark.parametrize("args, message", [
    (["--residual", "policy"], "unknown residual base 'policy'"),
    (["--residual", "bc"], "--residual bc needs --init"),
    (["--residual", "expert", "--init", "BC"], "--residual expert takes no --init"),
    (["--residual", "expert", "--value-pretrain", "5"], "--value-pretrain prepare"),
    (["--task", "push-valve", "--residual", "bc", "--init", "BC"], "trained for reach-valve, not push-valve"),
])
def test_bad_residual_runs_are_refused_in_one_line(args, message, bc_runs, tmp_path, run_cli):
    args = [str(bc_runs[False]) if a == "BC" else a for a in args]
    task = [] if "--task" in args else ["--task", "reach-valve"]
    r = run_cli("finetune", *task, *args, "--out", str(tmp_path / "x"), "--timesteps", "128")
    assert r.returncode == 2, r.stdout
    assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "x").exists()


@pytest.mark.usefixtures("fast_bootstrap")
def test_compare_runs_the_expert_and_the_residual_methods(tmp_path, monkeypatch):
    from bc2rl.rl import training

    monkeypatch.setitem(training.PRESETS, "default", {**training.PRESETS["default"], "n_steps": 64, "batch_size": 32,
                                                      "n_epochs": 2})
    cfg = CompareConfig(task="reach-valve", seeds=1, timesteps=128, demos=3, eval_freq=64, eval_episodes=4,
                        heldout_episodes=6, workers=1, methods=("expert", "bc", "residual_expert", "residual_bc"),
                        residual={"temperature": 1.0, "std": 0.1, "value_warmup": 10**6})
    results = run_compare(cfg, tmp_path / "cmp")
    m = results["methods"]
    for method in ("residual_expert", "residual_bc"):  # the value warm-up covers the run: each stays its base
        base = "expert" if method == "residual_expert" else "bc"
        assert m[method]["heldout"]["per_seed"] == m[base]["heldout"]["per_seed"]
        assert m[method]["worst_drop_below_base"]["base"] == base
        assert f"{method}>{base}" in results["probability_of_improvement"]
    table = (tmp_path / "cmp" / "results.md").read_text()
    assert "| scripted expert |" in table and "| residual PPO over BC |" in table
    run = json.loads((tmp_path / "cmp" / "seed_0" / "residual_bc" / "config.json").read_text())
    assert run["residual"]["init"] == str(tmp_path / "cmp" / "seed_0" / "bc")
