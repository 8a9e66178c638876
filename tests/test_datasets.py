"""Working with recorded datasets: replay, robomimic HDF5 round trip, and LeRobot's own tools on them."""

import json
import shutil
import sys

import h5py
import numpy as np
import pytest

from bc2rl.datasets.hdf5 import export_hdf5, import_hdf5
from bc2rl.datasets.lerobot_io import (EPISODE_LOG, DatasetError, _log_text, _parse_log, load_arrays, open_dataset,
                                      read_sidecar)
from bc2rl.datasets.replay import replay_episode
from bc2rl.envs import get_task


@pytest.mark.parametrize("variant", ["thesis", "random"])
@pytest.mark.parametrize("task", ["reach-valve", "push-valve", "turn-valve", "reach-turn-valve"])
def test_replay_reproduces_recorded_trajectories(expert_dataset, task, variant):
    root = expert_dataset(task, 3, noise=0.2, variant=variant)
    for episode in range(3):
        result = replay_episode(root, episode)
        assert result.matches, result
        assert result.max_state_error < 1e-5 and result.ended_together


def test_replay_detects_a_different_start(expert_dataset, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(expert_dataset("reach-valve", 3, noise=0.2), root)
    log = root / EPISODE_LOG
    lines = _parse_log(log.read_text())
    lines[0]["configuration"]["handle_angle"] += 0.3
    log.write_text(_log_text(lines))
    result = replay_episode(root, 0)
    assert not result.matches and result.max_env_state_error > 1e-3
    other = replay_episode(expert_dataset("reach-valve", 3, noise=0.2), 1, env_kwargs={"delta": 0.05})
    assert not other.matches and other.max_state_error > 1e-3  # the recorded keys, bigger steps


@pytest.mark.parametrize("task", ["reach-valve", "reach-turn-valve"])
def test_transitions_replay_a_shaped_dataset_in_the_trained_env(expert_dataset, task):
    """Shaped recordings: the shaped replay reproduces next.reward, the sparse relabelling is next.success
    (by replay and by the cheap route alike), the observations are the dataset's, the ends its ends."""
    from bc2rl.bc.trainer import load_demonstrations
    from bc2rl.datasets.transitions import demonstration_rewards, demonstration_transitions

    root = expert_dataset(task, 3, noise=0.2, variant="random")
    kwargs = get_task(task).env_kwargs("random")  # its ranges are tuples, the sidecar's lists
    assert "reward_mode" not in read_sidecar(root)["env_kwargs"] and read_sidecar(root)["reward_mode"] == "shaped"
    arrays = load_arrays(open_dataset(root))
    demos, env = load_demonstrations(root, task)
    env.close()
    shaped = demonstration_transitions(root, task, kwargs)
    np.testing.assert_array_equal(shaped.obs, demos.obs)
    np.testing.assert_array_equal(shaped.actions, demos.actions)
    np.testing.assert_allclose(shaped.rewards, arrays["next.reward"], atol=1e-5)
    same_episode = shaped.episodes[1:] == shaped.episodes[:-1]
    np.testing.assert_allclose(shaped.next_obs[:-1][same_episode], shaped.obs[1:][same_episode], atol=1e-6)
    np.testing.assert_array_equal(shaped.terminated | shaped.truncated, arrays["next.done"])
    assert shaped.labelled.all()
    sparse = demonstration_transitions(root, task, {**kwargs, "reward_mode": "sparse"})
    np.testing.assert_array_equal(sparse.rewards, arrays["next.success"].astype(np.float32))
    assert not np.array_equal(sparse.rewards, shaped.rewards)
    cheap = demonstration_rewards(root, task, {**kwargs, "reward_mode": "sparse"})
    assert cheap.how == "relabelled: sparse from next.success"
    np.testing.assert_array_equal(cheap.rewards, sparse.rewards)
    assert demonstration_rewards(root, task, kwargs).how == "recorded"
    two = demonstration_transitions([root, root], task, kwargs)  # episodes kept apart
    assert len(np.unique(two.episodes)) == 2 * len(np.unique(shaped.episodes))


def test_transitions_refusals(expert_dataset, tmp_path):
    from bc2rl.datasets.transitions import ReplayDivergence, demonstration_rewards, demonstration_transitions

    root = expert_dataset("reach-valve", 3, noise=0.2)
    with pytest.raises(DatasetError, match="reach-valve episodes, not push-valve"):
        demonstration_transitions(root, "push-valve", {})
    with pytest.raises(DatasetError, match="other env dynamics.*delta 0.03 vs 0.05"):
        demonstration_transitions(root, "reach-valve", {"delta": 0.05})
    moved = tmp_path / "moved"
    shutil.copytree(root, moved)
    log = moved / EPISODE_LOG
    lines = _parse_log(log.read_text())
    lines[1]["configuration"]["handle_angle"] += 0.3
    log.write_text(_log_text(lines))
    with pytest.raises(ReplayDivergence, match=r"moved episode 1 diverges from its recording at step 0") as e:
        demonstration_transitions(moved, "reach-valve", {"reward_mode": "sparse"})
    assert "\n" not in str(e.value)
    # the recorded reward, or sparse from next.success, needs no replay: the changed start does not matter
    assert demonstration_rewards(moved, "reach-valve", {}).how == "recorded"
    assert demonstration_rewards(moved, "reach-valve", {"reward_mode": "sparse"}).how.startswith("relabelled: sparse")


def test_replay_cli_video_and_errors(expert_dataset, tmp_path, run_cli):
    root = expert_dataset("reach-valve", 3, noise=0.2)
    video = tmp_path / "replay.mp4"
    ok = run_cli("datasets", "replay", root, "--episode", "2", "--video", video)
    assert ok.returncode == 0, ok.stderr
    assert "matches" in ok.stdout
    import av

    with av.open(str(video)) as container:
        frames = sum(1 for _ in container.decode(video=0))
    n = int(np.sum(load_arrays(open_dataset(root))["episode_index"] == 2))
    assert frames == n + 1  # the reset frame and one per step
    again = run_cli("datasets", "replay", root, "--episode", "2", "--video", video)
    assert again.returncode == 2 and "already exists" in again.stderr
    missing = run_cli("datasets", "replay", root, "--episode", "9")
    assert missing.returncode == 2 and "--episode 9" in missing.stderr and len(missing.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("task,variant", [("push-valve", "thesis"), ("push-valve", "random"),
                                          ("reach-turn-valve", "random")])
def test_hdf5_layout_and_lossless_round_trip(expert_dataset, tmp_path, task, variant):
    root = expert_dataset(task, 3, noise=0.2, variant=variant)
    h5 = tmp_path / "demos.hdf5"
    export_hdf5(root, h5, valid_fraction=0.34)
    src = load_arrays(open_dataset(root))
    with h5py.File(h5, "r") as f:
        data = f["data"]
        env_args = json.loads(data.attrs["env_args"])
        assert env_args["env_name"] == get_task(task).env_id and env_args["type"] == 2 and "env_kwargs" in env_args
        assert data.attrs["total"] == len(src["index"])
        assert sorted(data.keys()) == ["demo_0", "demo_1", "demo_2"]
        demo = data["demo_1"]
        rows = src["episode_index"] == 1
        assert demo.attrs["num_samples"] == rows.sum()
        np.testing.assert_array_equal(demo["actions"][()], src["action"][rows])
        np.testing.assert_array_equal(demo["obs/state"][()], src["observation.state"][rows])
        np.testing.assert_array_equal(demo["next_obs/state"][:-1], src["observation.state"][rows][1:])
        for key in ("rewards", "dones"):
            assert demo[key].shape == (rows.sum(),)
        assert f["mask/train"][()].tolist() == [b"demo_0", b"demo_1"] and f["mask/valid"][()].tolist() == [b"demo_2"]
    back = tmp_path / "back"
    import_hdf5(h5, back)
    dst = load_arrays(open_dataset(back))
    assert sorted(src) == sorted(dst)
    for key in src:
        np.testing.assert_array_equal(src[key], dst[key], err_msg=key)
    a, b = read_sidecar(root), read_sidecar(back)
    assert a == b
    assert open_dataset(back).meta.tasks.index.tolist() == open_dataset(root).meta.tasks.index.tolist()
    assert replay_episode(back, 1).matches  # the initial states came through too


def test_hdf5_refusals(expert_dataset, tmp_path):
    root = expert_dataset("reach-valve", 3, noise=0.2)
    h5 = tmp_path / "demos.hdf5"
    export_hdf5(root, h5)
    with pytest.raises(DatasetError, match="already exists"):
        export_hdf5(root, h5)
    with pytest.raises(DatasetError, match="already exists"):
        import_hdf5(h5, root)
    foreign = tmp_path / "foreign.hdf5"
    shutil.copy(h5, foreign)
    with h5py.File(foreign, "a") as f:
        f["data"].attrs["env_args"] = json.dumps({"env_name": "Lift", "type": 1, "env_kwargs": {}})
    with pytest.raises(DatasetError, match="not a bc2rl task"):
        import_hdf5(foreign, tmp_path / "x")
    assert not (tmp_path / "x").exists()
    bad = tmp_path / "bad.hdf5"
    shutil.copy(h5, bad)
    with h5py.File(bad, "a") as f:  # a state of the wrong width, found only at the last demo
        del f["data/demo_2/obs/state"]
        f["data/demo_2/obs/state"] = np.zeros((int(f["data/demo_2"].attrs["num_samples"]), 3), np.float32)
    with pytest.raises(DatasetError, match="does not fit"):
        import_hdf5(bad, tmp_path / "y")
    assert not (tmp_path / "y").exists() and not any(p.name.startswith(".y") for p in tmp_path.iterdir())


def test_lerobot_tools_open_our_datasets(expert_dataset, tmp_path, monkeypatch, capfd, lerobot_scripts):
    """lerobot-dataset-viz and lerobot-edit-dataset, run in this process as their entry points run them."""
    from lerobot.scripts import lerobot_dataset_viz, lerobot_edit_dataset

    root = expert_dataset("reach-valve", 3, noise=0.2)
    monkeypatch.setattr(sys, "argv", ["lerobot-dataset-viz", "--repo-id", "local/x", "--root", str(root),
                                      "--episode-index", "0", "--save", "1", "--output-dir", str(tmp_path / "out"),
                                      "--num-workers", "0"])
    lerobot_dataset_viz.main()
    rrd = list((tmp_path / "out").glob("*.rrd"))
    assert len(rrd) == 1 and rrd[0].stat().st_size > 1000
    monkeypatch.setattr(sys, "argv", ["lerobot-edit-dataset", "--repo_id", "local/x", "--root", str(root),
                                      "--operation.type", "info"])
    capfd.readouterr()
    lerobot_edit_dataset.main()
    said = "".join(capfd.readouterr())
    frames = len(load_arrays(open_dataset(root))["index"])
    assert "Total episode: 3" in said and f"{frames}({frames})" in said


def test_viz_command_on_a_camera_dataset(expert_dataset, tmp_path, run_cli):
    root = expert_dataset("reach-valve", 2, camera=(64, 64))
    out = run_cli("datasets", "viz", root, "--episode", "1", "--output-dir", tmp_path / "out")
    assert out.returncode == 0, out.stderr[-2000:]
    rrd = list((tmp_path / "out").glob("*episode_1.rrd"))
    assert len(rrd) == 1 and rrd[0].stat().st_size > 10_000  # holds the camera frames
