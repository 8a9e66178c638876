"""Exploration from the demonstrations (bc2rl.rl.exploration): resets to demonstration states, the
guide roll-in (JSRL), their curriculum, the untouched evaluation envs, finetune end to end, refusals."""

import csv
import json

import numpy as np
import pytest

from bc2rl.bc.trainer import BCConfig, load_bc, load_bc_demonstrations, run_bc
from bc2rl.envs import make_env
from bc2rl.policy.evaluation import curve_seeds
from bc2rl.policy.network import deterministic_actions
from bc2rl.rl.exploration import (Curriculum, CurriculumStarts, DemoResets, GuideRollIn, StageSchedule,
                                  demonstration_episodes)
from bc2rl.rl.training import (NO_STABILISERS, NO_WARM_START_PREP, RunConfig, RunError, _eval_vec_env, _vec_env,
                               resolve_exploration, resolve_ppo, run_training)

SMALL = {"n_steps": 128, "batch_size": 64, "n_epochs": 2}


@pytest.fixture(scope="module")
def bc_run(tmp_path_factory, expert_dataset):
    out = tmp_path_factory.mktemp("bc") / "reach_bc"
    run_bc(expert_dataset("reach-valve", 20), "reach-valve", out, BCConfig(eval_episodes=0, epochs=3))
    return out


def _cfg(bc_run, **kw):
    base = dict(task="reach-valve", timesteps=256, ppo=resolve_ppo("default", SMALL), n_envs=1, eval_freq=128,
                eval_episodes=3, checkpoint_freq=10 ** 6, init=str(bc_run), stabilisers=dict(NO_STABILISERS),
                warm_start=dict(NO_WARM_START_PREP))
    base.update(kw)
    return RunConfig(**base)


def test_resets_reach_the_recorded_states(bc_run, make):
    meta = load_bc(bc_run)[1]
    env = make("reach-valve")
    episodes = demonstration_episodes(meta, env)
    demos, denv = load_bc_demonstrations(meta)
    denv.close()
    assert len(episodes) == 20  # the expert succeeds on every one
    np.testing.assert_allclose(episodes[3].obs, demos.obs[demos.episodes == 3], atol=1e-6)
    np.testing.assert_array_equal(episodes[3].actions, demos.actions[demos.episodes == 3])
    wrapper = DemoResets(env, episodes, Curriculum())
    for ep in (episodes[0], episodes[7]):
        for k in (0, 1, len(ep.actions) // 2, len(ep.actions) - 1):
            obs, info = wrapper.replay(ep, k)
            np.testing.assert_allclose(obs, ep.obs[k], atol=1e-5)  # observation by observation
            assert env._elapsed_steps == k  # the replayed steps count toward the episode's budget


def test_a_reset_starts_within_its_stage(bc_run, make):
    episodes = demonstration_episodes(load_bc(bc_run)[1], make("reach-valve"))
    wrapper = DemoResets(make("reach-valve"), episodes, Curriculum(stages=3, task_share=0.0))
    wrapper.reset(seed=5)
    for stage in (0, 1):
        wrapper.set_stage(stage)
        for _ in range(4):
            obs, info = wrapper.reset()
            k = info["start_step"]
            assert info["curriculum_stage"] == stage
            fits = [e for e in episodes if wrapper.start_range(e, stage)[0] <= k < wrapper.start_range(e, stage)[1]]
            assert any(np.allclose(obs, e.obs[k], atol=1e-5) for e in fits)
            _, _, _, _, step_info = wrapper.step(wrapper.action_space.sample())
            assert step_info["curriculum_stage"] == stage and step_info["start_step"] == k
    wrapper.set_stage(2)  # the last stage: the task's own starts
    _, info = wrapper.reset()
    assert info["start_step"] == 0 and wrapper.env._elapsed_steps == 0


def test_the_schedule_moves_the_start_back_and_ends_at_the_task_starts(bc_run, make):
    schedule = StageSchedule(Curriculum(stages=3, threshold=0.5, window=4))
    for success in (False, False, True, False):
        schedule.record(0, success)
    assert not schedule.advance(100) and schedule.stage == 0  # 1 of 4
    for _ in range(3):
        schedule.record(None, True)  # the task share's episodes do not count
        schedule.record(1, True)  # nor another stage's
    assert not schedule.advance(200)
    schedule.record(0, True)
    schedule.record(0, True)
    assert schedule.advance(300) and schedule.stage == 1 and schedule.outcomes == []
    for _ in range(4):
        schedule.record(1, True)
    assert schedule.advance(400) and schedule.stage == 2
    for _ in range(4):
        schedule.record(2, True)
    assert not schedule.advance(500) and schedule.stage == 2  # the last stage stays
    assert [h["stage"] for h in schedule.history] == [0, 1, 2]
    assert [h["env_steps"] for h in schedule.history] == [0, 300, 400]
    assert Curriculum(stages=3).fraction(2) == 0.0
    # the share of task starts throughout: not counted toward the stage
    episodes = demonstration_episodes(load_bc(bc_run)[1], make("reach-valve"))
    wrapper = DemoResets(make("reach-valve"), episodes, Curriculum(task_share=0.5))
    wrapper.reset(seed=0)
    tags = [wrapper.reset()[1] for _ in range(30)]
    shared = [t for t in tags if t["curriculum_stage"] is None]
    assert 5 < len(shared) < 25 and all(t["start_step"] == 0 for t in shared)


def test_the_guide_acts_for_exactly_h_steps(bc_run, make):
    policy = load_bc(bc_run)[0]
    wrapper = GuideRollIn(make("reach-valve"), bc_run, horizon=10, curriculum=Curriculum(stages=2, task_share=0.0))
    assert wrapper.guide_steps(0) == 5 and wrapper.guide_steps(1) == 0
    obs, info = wrapper.reset(seed=123)
    assert info["start_step"] == 5 and info["curriculum_stage"] == 0
    assert wrapper.env._elapsed_steps == 5
    plain = make("reach-valve")
    expected, _ = plain.reset(seed=123)
    for _ in range(5):
        expected, *_ = plain.step(deterministic_actions(policy, expected[None])[0])
    np.testing.assert_array_equal(obs, expected)  # PPO's first observation: the state after the guide's steps
    wrapper.set_stage(1)
    obs, info = wrapper.reset(seed=7)
    np.testing.assert_array_equal(obs, plain.reset(seed=7)[0])
    assert info["start_step"] == 0


def test_evaluation_envs_are_untouched(bc_run):
    cfg = _cfg(bc_run, demo_resets={"stages": 3})
    explore = resolve_exploration(cfg, None)
    train, evaluation = _vec_env(cfg, 1, 0, explore), _eval_vec_env(cfg)
    try:
        assert train.env_is_wrapped(DemoResets) == [True]
        assert evaluation.env_is_wrapped(CurriculumStarts) == [False]
        plain = make_env("reach-valve")
        want = [plain.reset(seed=s)[0] for s in curve_seeds(3)]
        plain.close()
        got = [evaluation.reset()[0] for _ in range(3)]
        np.testing.assert_array_equal(np.concatenate(got).reshape(3, -1), np.stack(want))  # the curve's seeds, from the task's starts
    finally:
        train.close()
        evaluation.close()


def test_finetune_demo_resets_and_jsrl_end_to_end(bc_run, tmp_path, run_cli):
    common = ["--task", "reach-valve", "--init", str(bc_run), "--timesteps", "256", "--n-steps", "128", "--batch-size",
              "64", "--n-epochs", "2", "--eval-freq", "256", "--eval-episodes", "2", "--curriculum-window", "1",
              "--curriculum-threshold", "0.01", "--curriculum-stages", "3", "--value-pretrain", "0"]
    runs = {"resets": ["--demo-resets", "--n-envs", "1"],
            "jsrl": ["--jsrl", "--n-envs", "2", "--vec-env", "subproc", "--jsrl-horizon", "20"]}
    for name, extra in runs.items():
        r = run_cli("finetune", *common, *extra, "--out", str(tmp_path / name))
        assert r.returncode == 0, r.stderr + r.stdout
        assert "curve (its own evaluation seeds): start " in r.stdout and f"python cli.py eval {tmp_path / name / 'ppo.zip'}" in r.stdout
        config = json.loads((tmp_path / name / "config.json").read_text())
        kind = "demo_resets" if name == "resets" else "jsrl"
        assert config["exploration"]["kind"] == kind and config[kind]["stages"] == 3
        rows = list(csv.DictReader((tmp_path / name / "progress.csv").open()))
        stages = [int(float(row["exploration/stage"])) for row in rows if row.get("exploration/stage")]
        assert stages and stages == sorted(stages)  # logged per update, moving only forward
        state = json.loads((tmp_path / name / "curriculum.json").read_text())
        assert state["stage"] == config["result"]["curriculum"]["stage"] in (stages[-1], stages[-1] + 1)  # logged before a move
        if name == "resets":  # late demonstration states succeed: the 0.01 threshold moves the stage on
            assert state["stage"] >= 1 and len(state["history"]) == state["stage"] + 1
        ev = run_cli("eval", str(tmp_path / name), "--episodes", "2")
        assert ev.returncode == 0 and "success" in ev.stdout, ev.stderr
    assert json.loads((tmp_path / "jsrl" / "config.json").read_text())["exploration"]["horizon"] == 20


@pytest.mark.parametrize("kw, says", [
    ({"demo_resets": {}, "jsrl": {}}, "choose one"),
    ({"jsrl": {}, "init": None, "residual": {"base": "expert"}}, "not on a residual"),
    ({"demo_resets": {}, "init": None}, "needs --init"),
    ({"demo_resets": {"threshold": 1.5}}, "threshold must be in (0, 1]"),
    ({"jsrl": {"stages": 1}}, "at least 2 stages"),
    ({"jsrl": {"horizon": 0}}, "--jsrl-horizon must be a positive"),
    ({"demo_resets": {"horizon": 5}}, "unknown --demo-resets settings"),
])
def test_refused_combinations(bc_run, tmp_path, kw, says):
    with pytest.raises(RunError) as e:
        run_training(_cfg(bc_run, **kw), tmp_path / "x", progress_bar=False)
    assert says in str(e.value) and "\n" not in str(e.value)
    assert not (tmp_path / "x").exists()


def test_refused_without_the_demonstrations_or_for_another_task(bc_run, tmp_path, run_cli):
    moved = tmp_path / "bc"
    moved.mkdir()
    meta = json.loads((bc_run / "bc_meta.json").read_text())
    meta["dataset"]["path"] = str(tmp_path / "gone")
    (moved / "bc_meta.json").write_text(json.dumps(meta))
    (moved / "bc_policy.pth").write_bytes((bc_run / "bc_policy.pth").read_bytes())
    with pytest.raises(RunError, match="cannot be replayed") as e:
        run_training(_cfg(moved, demo_resets={}), tmp_path / "x", progress_bar=False)
    assert "\n" not in str(e.value) and not (tmp_path / "x").exists()
    with pytest.raises(RunError, match="--jsrl-horizon"):
        run_training(_cfg(moved, jsrl={}), tmp_path / "x", progress_bar=False)
    r = run_cli("finetune", "--task", "push-valve", "--init", str(bc_run), "--jsrl", "--out", str(tmp_path / "y"))
    assert r.returncode != 0 and "trained for reach-valve" in r.stderr + r.stdout and not (tmp_path / "y").exists()
    r = run_cli("finetune", "--task", "reach-valve", "--init", str(bc_run), "--task-start-share", "0.2", "--out",
                str(tmp_path / "y"))
    assert r.returncode != 0 and "add one of them" in r.stderr + r.stdout and not (tmp_path / "y").exists()


def test_compare_methods_build_their_curriculum():
    from bc2rl.experiments.compare import BASE_OF, BC_METHODS, CompareConfig, exploration_options

    cfg = CompareConfig(task="reach-valve", methods=("bc", "bc_ppo_resets", "bc_ppo_jsrl"),
                        curriculum={"threshold": 0.5, "horizon": 30})
    assert {"bc_ppo_resets", "bc_ppo_jsrl"} <= set(BC_METHODS) and BASE_OF["bc_ppo_jsrl"] == "bc"
    resets, jsrl = exploration_options(cfg, "bc_ppo_resets"), exploration_options(cfg, "bc_ppo_jsrl")
    assert resets == {"demo_resets": {"stages": 5, "threshold": 0.5, "window": 20, "task_share": 0.1}}
    assert jsrl["jsrl"]["horizon"] == 30 and exploration_options(cfg, "bc_ppo") == {}
    with pytest.raises(ValueError, match="unknown curriculum settings"):
        CompareConfig(task="reach-valve", curriculum={"stage": 2})
    with pytest.raises(ValueError, match="add bc to --methods"):
        CompareConfig(task="reach-valve", methods=("bc_ppo_jsrl",))
