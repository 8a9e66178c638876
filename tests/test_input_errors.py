"""Bad input is refused in one line, in seconds, before anything is written: env options of a wrong type
or beyond the model's limits, an unreachable Ray cluster, an Optuna storage that cannot be opened."""

import inspect
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bc2rl.cli import app
from bc2rl.cli.common import UserError
from bc2rl.envs import TASKS
from bc2rl.envs.options import MAX_DELTA, check_env_options
from bc2rl.envs.valve_env import ValveEnv

REPO = Path(__file__).resolve().parent.parent

#: One or more values of a wrong type for every env option (none of them would reach a clear check in the env).
WRONG_TYPES = {
    "active_joints": ["2,3", 23, [2.0, 3.0], [True, 3]],
    "continuous": [1, "false", None],
    "delta": ["0.03", True, [0.03], None],
    "substeps": [8.5, "8", True],
    "initial_joints": [0.5, [0, 0, 0], ["0", 0, 0, 0]],
    "joint_noise": ["0.05", False, float("nan")],
    "valve_x_range": [5, [0.01], [0, "0.01"], "[-0.02, 0.02]", {"lo": 0, "hi": 1}],
    "valve_z_range": [0.02, [0, 0.01, 0.02], [True, False]],
    "handle_angle_range": [1.0, [0, float("inf")]],
    "obs_noise": ["none", None],
    "valve_friction": ["0.002", [0.002], None],
    "valve_damping": [True, None],
    "valve_friction_range": [0.002, ["a", "b"]],
    "valve_damping_range": [0.001, [0.001]],
    "valve_locked": [0, "yes"],
    "goal_tolerance": ["1 cm", None],
    "goal_angle_deg": ["90", [90]],
    "turn_direction": [1, True, None],
    "reward_mode": [0, ["sparse"], None],
    "grip_offset_range": [0.004, [0.004]],
    "grip_steps": [2.5, "3", None],
    "handle_length": ["4 cm", [0.04]],
    "handle_radius": [True],
    "axle_radius": ["0.012"],
    "valve_scale": ["2", None],
    "push_min_improvement": ["5%", None],
    "reach_min_improvement": [[0.002], None],
    "observe_valve": [1, "true", None],
    "observe_targets": [0, None],
    "render_mode": [1, True],
    "render_width": [320.5, "320", None],
    "render_height": [240.0, None],
    "world": ["real", 1, {}],
    "actuator": ["real", 5, True, [1, 2], {"armature": "heavy"}, {"coulomb": [0.1, 0.2]}],
    "actuator_ranges": ["omx", 3, {"backlash": 0.01}, {"backlash": ["a", 1]}],
    "settle": ["slow", 1, None],
    "target_lag_deadband": ["wide", None, [0.01]],
    "valve_camera": ["yes", 3, [0.28], {"zoom": 2}, {"distance": "far"}],
}


def _env_options() -> set[str]:
    """ValveEnv's keyword arguments but task (which the env class, or --task, sets)."""
    return set(inspect.signature(ValveEnv.__init__).parameters) - {"self", "task"}


def _refusal(kwargs: dict, task: str = "reach-valve") -> str:
    with pytest.raises(ValueError) as e:
        check_env_options(task, kwargs)
    message = str(e.value)
    assert "\n" not in message, message
    return message


def test_every_env_option_has_a_check_and_the_defaults_and_variants_pass():
    assert set(WRONG_TYPES) == _env_options()  # a new env option needs its wrong types here, and a check
    defaults = {k: p.default for k, p in inspect.signature(ValveEnv.__init__).parameters.items()
                if k in _env_options()}
    for spec in TASKS.values():
        check_env_options(spec.name, defaults)
        check_env_options(spec.kind, spec.env_kwargs("random"))


@pytest.mark.parametrize("name", sorted(WRONG_TYPES))
def test_an_env_option_of_a_wrong_type_is_refused_in_one_line_naming_it(name):
    for value in WRONG_TYPES[name]:
        message = _refusal({name: value})
        assert message.startswith(name) and json.dumps(value) in message, message


@pytest.mark.parametrize("kwargs, says", [
    ({"joint_noise": -0.01}, "joint_noise must be at least 0 (rad), not -0.01"),
    ({"obs_noise": -1}, "obs_noise must be at least 0"),
    ({"valve_friction": -0.002}, "valve_friction must be at least 0 (N·m)"),
    ({"valve_damping": -1e-3}, "valve_damping must be at least 0"),
    ({"goal_tolerance": 0}, "goal_tolerance must be positive (m), not 0"),
    ({"goal_angle_deg": 0}, "goal_angle_deg must be positive and at most 180 (degrees), not 0"),
    ({"goal_angle_deg": 270}, "goal_angle_deg must be positive and at most 180"),
    ({"grip_steps": 0}, "grip_steps must be at least 1, not 0"),
    ({"delta": 0.0}, "delta must be positive and at most 0.5 (rad), not 0.0"),
    ({"delta": 3}, "delta must be positive and at most 0.5"),
    ({"substeps": 0}, "substeps must be at least 1"),
    ({"render_width": 0}, "render_width must be at least 1 (pixels)"),
    ({"push_min_improvement": 1.5}, "push_min_improvement must be in [0, 1]"),
    ({"active_joints": [3, 4]}, "active_joints must be one of [2, 3], [2, 3, 4], [1, 2, 3, 4] (joint numbers), not [3, 4]"),
    ({"reward_mode": "dense"}, 'reward_mode must be one of "shaped", "sparse", not "dense"'),
    ({"turn_direction": "sideways"}, 'turn_direction must be one of "away", "toward", not "sideways"'),
    ({"render_mode": "video"}, 'render_mode must be one of "rgb_array", "human", null, not "video"'),
    ({"valve_x_range": [0.02, -0.02]}, "valve_x_range [0.02, -0.02] has lo above hi: give [-0.02, 0.02]"),
    ({"valve_friction_range": [-0.001, 0.004]}, "valve_friction_range's ends must be at least 0 (N·m)"),
    ({"valve_damping_range": (0.002, 0.001)}, "valve_damping_range [0.002, 0.001] has lo above hi"),
    ({"handle_angle_range": [0, 90]}, "handle_angle_range's ends must be within ±6.283 (rad, not degrees)"),
    ({"initial_joints": [0, 3.0, 0, 0]}, "initial_joints: joint2 at 3 rad is outside its limits [-1.5, 1.5] rad"),
    ({"handle_length": 0.01}, "ends inside the axle of radius 0.012 m: lengthen handle_length or shrink axle_radius"),
    ({"valve_scale": 0}, "valve_scale must be positive"),
    ({"grip_offset_range": [-0.05, 0.0]}, "grip_offset_range [-0.05, 0.0] moves the grip off the handle"),
    ({"valve_colour": "red"}, 'unknown env option "valve_colour": did you mean valve_scale'),
    ({"max_episode_steps": 5}, 'unknown env option "max_episode_steps": the options are active_joints, continuous'),
    ({"task": "push"}, "task is not an env option: choose the task with --task"),
])
def test_values_beyond_the_models_limits_are_refused_with_the_fix(kwargs, says):
    assert says in _refusal(kwargs)


def test_the_limits_themselves_and_other_spellings_of_a_good_value_pass():
    for kwargs in ({"goal_angle_deg": 180}, {"delta": MAX_DELTA}, {"valve_x_range": (0.3, 0.3)},  # a valve out of the way
                   {"valve_friction_range": np.array([0.0, 0.004])}, {"joint_noise": np.float32(0.05)},
                   {"active_joints": (1, 2, 3, 4)}, {"observe_valve": np.bool_(True)}, {"grip_steps": np.int64(2)},
                   {"handle_angle_range": [-3.14, 0.1]}, {"goal_tolerance": 1e-9}, {"render_mode": None}):
        check_env_options("reach-valve", kwargs)
    with pytest.raises(ValueError, match="unknown task 'open-door'"):
        check_env_options("open-door", {})


def _one_error_line(r: subprocess.CompletedProcess) -> str:
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), (r.returncode, r.stderr[-2000:])
    return lines[0]


def _timed_cli(*args) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, str(REPO / "cli.py"), *args], capture_output=True, text=True, cwd=REPO,
                       timeout=120)
    return r, time.monotonic() - t0


def test_train_with_a_bad_env_option_exits_2_and_leaves_no_folder(tmp_path):
    out = tmp_path / "runs" / "x"
    r, _ = _timed_cli("train", "--task", "reach-valve", "--env-kwargs", '{"valve_x_range": 5}', "--timesteps", "64",
                      "--out", str(out))
    line = _one_error_line(r)
    assert "--env-kwargs: valve_x_range must be a [lo, hi] pair" in line  # the brackets survive rich's markup
    assert not (tmp_path / "runs").exists()


def _refused(args: list[str]) -> str:
    """The UserError a command raises (in this process: the refusals come before any heavy import)."""
    result = CliRunner().invoke(app, args)
    assert isinstance(result.exception, UserError), (result.exception, result.output)
    return str(result.exception)


def test_every_command_taking_env_kwargs_refuses_bad_ones_before_writing(tmp_path, expert_dataset):
    bad = ["--env-kwargs", '{"valve_friction": -1}']
    dataset = expert_dataset("push-valve", 1)
    says = "--env-kwargs: valve_friction must be at least 0 (N·m), not -1"
    out = ["--timesteps", "64", "--out", str(tmp_path / "out")]  # tiny budgets: a check that regressed ends soon
    for args in (["train", "--task", "push-valve", *bad, *out],
                 ["finetune", "--task", "push-valve", "--residual", "expert", *bad, *out],
                 ["compare", "--task", "push-valve", "--seeds", "1", "--methods", "ppo", *bad, *out],
                 ["sweep", "--task", "push-valve", "--trials", "1", *bad, *out],
                 ["experts", "--task", "push-valve", "--episodes", "1", *bad],
                 ["record", "--task", "push-valve", "--source", "expert", "--episodes", "1", "--dataset",
                  str(tmp_path / "out"), *bad],
                 ["map", "expert", "--task", "push-valve", "--x", "valve_x:0:0.01:2", *bad, "--out", str(tmp_path / "m")],
                 ["datasets", "replay", str(dataset), *bad]):
        assert says in _refused(args), args
    assert "unknown env option \"obs_nosie\": did you mean obs_noise or joint_noise?" in _refused(
        ["train", "--task", "reach-valve", "--env-kwargs", '{"obs_nosie": 0.1}', *out])
    assert list(tmp_path.iterdir()) == []


def test_env_options_from_configs_and_files_are_refused_before_anything_is_written(tmp_path):
    from bc2rl.experiments.compare import CompareConfig
    from bc2rl.experiments.maps import Axis, MapError, run_map
    from bc2rl.experiments.sweep import SweepConfig, SweepError, run_sweep
    from bc2rl.rl.training import RunConfig, RunError, run_training

    with pytest.raises(RunError, match="valve_x_range must be a"):  # e.g. a BC run's meta that was edited
        run_training(RunConfig(task="reach-valve", timesteps=64, env_kwargs={"valve_x_range": 5}), tmp_path / "run")
    with pytest.raises(ValueError, match="goal_angle_deg must be positive"):
        CompareConfig(task="push-valve", env_kwargs={"goal_angle_deg": -60})
    with pytest.raises(SweepError, match='reward_mode must be one of "shaped", "sparse"'):
        run_sweep(SweepConfig(task="reach-valve", trials=1, env_kwargs={"reward_mode": "dense"}), tmp_path / "sweep")
    with pytest.raises(MapError, match="is beyond what the env accepts, narrow the axis .valve_friction_range"):
        run_map("expert", "push-valve", {}, [Axis.parse("friction:-0.002:0.002:3")], 1, workers=1)
    assert list(tmp_path.iterdir()) == []


def _closed_port() -> int:
    """A local port nothing listens on (the kernel just handed it out, and it was let go)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_ray_cluster_is_refused_in_seconds_before_any_work(tmp_path):
    address = f"127.0.0.1:{_closed_port()}"
    says = f"no Ray cluster at {address} (connection refused): start one with `ray start --head`"
    r, seconds = _timed_cli("compare", "--task", "reach-valve", "--backend", "ray", "--ray-address", address,
                            "--seeds", "1", "--out", str(tmp_path / "compare"))
    assert says in _one_error_line(r) and seconds < 30  # it hung for over 6 minutes
    for command in (["map", "expert", "--task", "reach-valve", "--x", "valve_x:0:0.01:2"], ["sweep", "--task", "reach-valve"]):
        assert says in _refused([*command, "--backend", "ray", "--ray-address", address, "--out", str(tmp_path / "o")])
    assert list(tmp_path.iterdir()) == []


def test_ray_addresses_are_checked_as_ray_would_join_them(monkeypatch):
    from bc2rl.experiments.backends import BackendError, check_backend

    with socket.socket() as server:  # something listening: the probe passes (ray.init then joins it)
        server.bind(("127.0.0.1", 0))
        server.listen()
        check_backend("ray", f"127.0.0.1:{server.getsockname()[1]}")
    with pytest.raises(BackendError, match="--ray-address head-node is not HOST:PORT: .* e.g. 10.0.0.1:6379"):
        check_backend("ray", "head-node")
    monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{_closed_port()}")
    with pytest.raises(BackendError, match="fix RAY_ADDRESS, or unset it for an embedded Ray"):
        check_backend("ray")
    check_backend("local")  # RAY_ADDRESS is Ray's alone


def test_a_storage_that_cannot_be_opened_is_refused_before_the_sweep_folder(tmp_path):
    out = tmp_path / "sweep"
    r, seconds = _timed_cli("sweep", "--task", "reach-valve", "--storage", "bogus://x", "--out", str(out))
    line = _one_error_line(r)
    assert "--storage bogus://x cannot be opened (NoSuchModuleError" in line and seconds < 30
    assert line.endswith("pass a journal file path (e.g. sweep.journal) or an RDB URL such as sqlite:///sweep.db")
    assert not out.exists()


def test_the_storage_forms_the_refusal_names_open(tmp_path):
    from bc2rl.experiments.sweep import SweepConfig, SweepError, check_sweep

    def storage(text: str):
        return check_sweep(SweepConfig(task="reach-valve", trials=1, storage=text), tmp_path / "sweep")

    assert type(storage(str(tmp_path / "sweep.journal"))).__name__ == "JournalStorage"
    assert type(storage(f"sqlite:///{tmp_path / 'sweep.db'}")).__name__ == "RDBStorage"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep.db", "sweep.journal"]  # the sweep folder waits
    with pytest.raises(SweepError, match=r"cannot be opened \(FileNotFoundError.*: pass a journal file path"):
        storage(str(tmp_path / "no" / "such" / "sweep.journal"))
    with pytest.raises(SweepError, match=r"cannot be opened \(OperationalError"):
        storage(f"sqlite:///{tmp_path / 'no' / 'sweep.db'}")
