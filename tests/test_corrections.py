"""Correcting a running policy: takeovers recorded as LeRobot columns, the stand-in operator."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from bc2rl.cli import app
from bc2rl.cli.common import UserError

runner = CliRunner()


@pytest.fixture(scope="module")
def bc_run(expert_dataset, tmp_path_factory):
    """A BC policy for reach-valve (thesis), trained briefly on expert demonstrations."""
    from bc2rl.bc.trainer import BCConfig, run_bc

    out = tmp_path_factory.mktemp("corrections") / "bc"
    run_bc(expert_dataset("reach-valve", 6), "reach-valve", out, BCConfig(epochs=5, seed=0, eval_episodes=0))
    return out


def _record(tmp_path, bc_run, name: str, *flags: str):
    return runner.invoke(app, ["record", "--task", "reach-valve", "--dataset", str(tmp_path / name), "--episodes", "1",
                               "--policy", str(bc_run), "--no-display", *flags])


def test_keyboard_takeovers_are_recorded_frame_by_frame(tmp_path, bc_run):
    from bc2rl.datasets.lerobot_io import load_arrays, open_dataset

    keys = tmp_path / "keys.txt"
    # policy, policy, takeover (u), policy, hold (t): two operator steps (k, k), release (t), policy, save
    keys.write_text(". . u . t k k t . n")
    result = _record(tmp_path, bc_run, "ds", "--keys-file", str(keys))
    assert result.exit_code == 0, result.output
    ds = open_dataset(tmp_path / "ds")
    a = load_arrays(ds)
    assert a["is_intervention"].tolist() == [False, False, True, False, True, True, False]
    took = a["is_intervention"]
    np.testing.assert_allclose(a["action"][~took], a["policy_action"][~took])  # the policy's own steps
    np.testing.assert_allclose(a["action"][2], [0.03, 0.0])  # u: joint2 up, whatever the policy proposed
    np.testing.assert_allclose(a["action"][4], [0.0, -0.03])  # k: joint3 down
    info = runner.invoke(app, ["datasets", "info", str(tmp_path / "ds")])
    assert "3 of 7 frames (42.9%), in 1 of 1 episodes" in " ".join(info.output.split())
    replay = runner.invoke(app, ["datasets", "replay", str(tmp_path / "ds")])
    assert replay.exit_code == 0, replay.output
    plain = runner.invoke(app, ["record", "--task", "reach-valve", "--dataset", str(tmp_path / "ds"), "--episodes", "1",
                                "--source", "expert", "--no-display", "--resume"])
    assert "features differ in is_intervention" in str(plain.exception)  # demonstrations do not mix in silently


def test_the_stand_in_operator_is_deterministic(tmp_path, bc_run):
    from bc2rl.datasets.lerobot_io import load_arrays, open_dataset

    runs = []
    for name in ("a", "b"):
        result = _record(tmp_path, bc_run, name, "--source", "expert", "--seed", "3")
        assert result.exit_code == 0, result.output
        runs.append(load_arrays(open_dataset(tmp_path / name)))
    assert runs[0]["is_intervention"].tolist() == runs[1]["is_intervention"].tolist()
    np.testing.assert_array_equal(runs[0]["action"], runs[1]["action"])
    took = runs[0]["is_intervention"]
    departs = ~np.all(np.isclose(runs[0]["action"], runs[0]["policy_action"]), axis=1)
    assert took.any() and not departs[~took].any()  # it took over; where the policy drove, its command was applied
    assert bool(runs[0]["next.success"][-1])  # the expert's corrections carry the episode to the goal
    from bc2rl.envs import make_env
    from bc2rl.rl.models import load_model
    from bc2rl.teleop.corrections import ExpertCorrections, PolicyProposer, watch

    env = make_env("reach-valve")  # watching the same episode, nothing recorded: the session's takeovers
    assert watch(env, ExpertCorrections(PolicyProposer(load_model(bc_run, "reach-valve"), env), env), [3]) == (
        int(took.sum()), len(took))
    env.close()


def test_a_policy_for_another_task_is_refused_in_one_line(tmp_path, bc_run):
    result = runner.invoke(app, ["record", "--task", "push-valve", "--dataset", str(tmp_path / "ds"), "--episodes", "1",
                                 "--policy", str(bc_run), "--source", "expert", "--no-display"])
    assert isinstance(result.exception, UserError) and "\n" not in str(result.exception)
    assert "reach-valve" in str(result.exception) and not (tmp_path / "ds").exists()


def test_bc_on_demonstrations_and_corrections(tmp_path, bc_run, expert_dataset):
    """BC trains on several datasets at once; a correction session's policy frames weigh 0 by default
    (HG-DAgger) and as told otherwise; the weights are what the run records for the warm start."""
    from bc2rl.bc.trainer import BCConfig, load_bc, load_bc_demonstrations, run_bc

    assert _record(tmp_path, bc_run, "corr", "--source", "expert", "--seed", "3").exit_code == 0
    demos = expert_dataset("reach-valve", 6)
    run_bc([demos, tmp_path / "corr"], "reach-valve", tmp_path / "bc", BCConfig(epochs=2, eval_episodes=0))
    _, meta = load_bc(tmp_path / "bc")
    assert [fp["path"] for fp in meta["dataset"]["datasets"]] == [str(demos.resolve()), str((tmp_path / "corr").resolve())]
    both, env = load_bc_demonstrations(meta)
    env.close()
    corr = meta["dataset"]["datasets"][1]
    assert len(both.obs) == meta["dataset"]["datasets"][0]["frames"] + corr["frames"]
    assert both.labelled.sum() == meta["dataset"]["datasets"][0]["frames"] + corr["takeovers"]
    assert len(np.unique(both.episodes)) == 6 + 1  # the datasets' episodes kept apart
    run_bc([demos, tmp_path / "corr"], "reach-valve", tmp_path / "bc_all",
           BCConfig(epochs=2, eval_episodes=0, policy_frame_weight=0.5))
    every, env = load_bc_demonstrations(load_bc(tmp_path / "bc_all")[1])
    env.close()
    assert every.labelled.all() and set(np.unique(every.weights)) == {0.5, 1.0}

    from bc2rl.rl.training import RunConfig, warm_start_inputs

    cfg = RunConfig(task="reach-valve", timesteps=64, env_kwargs=meta["env_kwargs"], init=str(tmp_path / "bc"),
                    stabilisers={"bc_reg_weight": 1.0, "bc_reg_target": "demos"})
    _, _, obs, targets, _ = warm_start_inputs(cfg)  # finetune's demo term: the operator's frames only
    assert len(obs) == len(targets) == both.labelled.sum() < len(both.obs)
    other = runner.invoke(app, ["bc", "--dataset", str(demos), "--dataset", str(expert_dataset("push-valve", 2)),
                                "--task", "reach-valve", "--out", str(tmp_path / "mixed")])
    assert isinstance(other.exception, UserError) and "push-valve" in str(other.exception)


def test_one_dagger_round_end_to_end(tmp_path, bc_run, monkeypatch):
    import json

    import bc2rl.experiments.dagger as dagger

    result = runner.invoke(app, ["dagger", "--init", str(bc_run), "--out", str(tmp_path / "dagger"), "--rounds", "1",
                                 "--episodes-per-round", "2", "--eval-episodes", "3", "--probe-episodes", "2"])
    assert result.exit_code == 0, result.output
    rows = json.loads((tmp_path / "dagger" / "rounds.json").read_text())
    assert [r["round"] for r in rows] == [0, 1]
    assert [r["probe_episodes"] for r in rows] == [2, 2] and rows[0]["probe_takeover_rate"] > 0  # the tiny BC strays
    assert rows[1]["labelled_frames"] == rows[0]["labelled_frames"] + rows[1]["takeover_frames"]
    assert 0 < rows[1]["takeover_frames"] <= rows[1]["frames"]
    assert (tmp_path / "dagger" / "round_1" / "bc" / "bc_meta.json").exists()
    assert "episodes_per_round: 2" in (tmp_path / "dagger" / "config.yaml").read_text()  # for --config to repeat it
    import bc2rl.teleop.corrections as corrections

    monkeypatch.setattr(dagger, "evaluate", None)  # a resumed loop measures nothing again
    monkeypatch.setattr(corrections, "watch", None)
    again = runner.invoke(app, ["dagger", "--init", str(bc_run), "--out", str(tmp_path / "dagger"), "--rounds", "1",
                                "--episodes-per-round", "2", "--eval-episodes", "3", "--probe-episodes", "2"])  # resumes
    assert again.exit_code == 0 and json.loads((tmp_path / "dagger" / "rounds.json").read_text()) == rows
