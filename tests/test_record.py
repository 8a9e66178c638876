"""Recording into LeRobot datasets through every command source, and what survives failures."""

import io
import json
import os
import re
import shutil
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bc2rl.datasets.lerobot_io import DatasetError, DatasetWriter, load_arrays, open_dataset, read_sidecar
from bc2rl.envs import get_task
from bc2rl.teleop.keys import FileKeySource, GuiKeySource, KeyMap, KeySourceError, PynputKeySource, TerminalKeySource
from bc2rl.teleop.recorder import CommandSource, ExpertCommands, KeyboardCommands, RecordingStats, record
from bc2rl.teleop.sideview import SideView

REPO = Path(__file__).resolve().parent.parent


def _writer(tmp_path, env, task="reach-valve", **kw):
    return DatasetWriter(tmp_path / "ds", task, env, {}, **kw)


def test_expert_recording_reopens_with_exact_frames(tmp_path, make):
    env = make("reach-valve")
    stats = record(env, ExpertCommands(env), _writer(tmp_path, env), episodes=3, seed=0)
    ds = open_dataset(tmp_path / "ds")
    assert ds.num_episodes == 3 and ds.num_frames == stats.frames
    arrays = load_arrays(ds)
    # frame 0 is the reset observation of seed 0; its action is the expert's first increment
    _, info = env.reset(seed=0)
    np.testing.assert_allclose(arrays["observation.state"][0], info["joint_positions"], atol=1e-6)
    np.testing.assert_allclose(arrays["observation.environment_state"][0], info["environment_state"], atol=1e-6)
    assert np.count_nonzero(arrays["action"][0]) == 1 and abs(arrays["action"][0]).max() == pytest.approx(0.03)
    ends = np.flatnonzero(np.r_[arrays["episode_index"][1:] != arrays["episode_index"][:-1], True])
    assert arrays["next.done"][ends].all() and arrays["next.success"][ends].all()
    assert ds.fps == env.metadata["render_fps"]
    side = read_sidecar(tmp_path / "ds")
    assert [e["seed"] for e in side["episodes"]] == [0, 1, 2]
    assert ds[0]["task"] == get_task("reach-valve").description


def _record_keys(tmp_path, env, keys: str):
    f = tmp_path / "keys.txt"
    f.write_text(keys)
    src = KeyboardCommands(FileKeySource(f), KeyMap.parse((2, 3), None), 0.03)
    return record(env, src, _writer(tmp_path, env), episodes=5)


def test_keys_file_controls(tmp_path, make):
    env = make("reach-valve")
    # episode 0: u u i, then n (save); episode 1: j k, r (re-record), k, then Esc saves it and stops
    stats = _record_keys(tmp_path, env, "u u i n  j k r k  esc")
    assert stats.stopped and stats.discarded == 1 and stats.saved == [0, 1]
    arrays = load_arrays(open_dataset(tmp_path / "ds"))
    np.testing.assert_allclose(arrays["action"], [[0.03, 0], [0.03, 0], [0, 0.03], [0, -0.03]], atol=1e-7)
    assert arrays["episode_index"].tolist() == [0, 0, 0, 1]


def test_inactive_joint_keys_do_nothing(tmp_path, make):
    env = make("reach-valve")
    stats = _record_keys(tmp_path, env, "y h o l u esc")  # joint1/joint4 keys with joints (2, 3) active
    assert stats.frames == 1


def test_pynput_handler_with_keycodes(tmp_path, make, monkeypatch):
    monkeypatch.setenv("PYNPUT_BACKEND", "dummy")
    from pynput.keyboard import Key, KeyCode

    keys = PynputKeySource(start=False)
    # (the dummy backend aliases every special Key to one value, so controls go by their letters here)
    for k in (KeyCode.from_char("i"), KeyCode.from_char("I"), Key.shift, KeyCode.from_char("j"),
              KeyCode.from_char("n"), KeyCode.from_char("q")):
        keys.on_press(k)
    env = make("reach-valve")
    stats = record(env, KeyboardCommands(keys, KeyMap.parse((2, 3), None), 0.03, poll=0.01), _writer(tmp_path, env), 5)
    arrays = load_arrays(open_dataset(tmp_path / "ds"))
    np.testing.assert_allclose(arrays["action"], [[0, 0.03], [0, 0.03], [-0.03, 0]], atol=1e-7)
    assert stats.saved == [0] and stats.stopped


def test_terminal_source_through_a_pty(tmp_path, make):
    master, slave = os.openpty()
    keys = TerminalKeySource(fd=slave)
    try:
        os.write(master, b"u\x1b[Ck\x1bq")  # u, right arrow, k, lone Esc, q
        assert [keys.read(1.0) for _ in range(5)] == ["u", "right", "k", "esc", "q"]
        assert keys.read(0.05) is None
        os.write(master, b"uu\x1b[C")
        env = make("reach-valve")
        src = KeyboardCommands(keys, KeyMap.parse((2, 3), None), 0.03, poll=0.05)
        os.write(master, b"q")
        stats = record(env, src, _writer(tmp_path, env), episodes=1)
        assert stats.saved == [0] and stats.frames == 2
    finally:
        keys.close()
        os.close(master)
        os.close(slave)


class _FakeGuiClient:
    """PyBullet's ``getKeyboardEvents`` replayed from a script: one dict of key code -> state per poll."""

    def __init__(self, polls):
        self.polls = list(polls)

    def getKeyboardEvents(self):
        return self.polls.pop(0) if self.polls else {}


def test_gui_source_with_pybullet_key_events(tmp_path, make):
    from types import SimpleNamespace

    from bc2rl.envs.bullet import p

    down, hit, up = p.KEY_IS_DOWN, p.KEY_WAS_TRIGGERED | p.KEY_IS_DOWN, p.KEY_WAS_RELEASED
    polls = [{}, {ord("u"): hit}, {ord("u"): down}, {ord("u"): up},  # one press held over two polls: one key
             {ord("U"): hit, ord("i"): hit},  # two presses between polls: both, upper case folded
             {p.B3G_RIGHT_ARROW: hit}, {ord("j"): hit}, {27: hit}]
    fake_env = SimpleNamespace(unwrapped=SimpleNamespace(render_mode="human", client=_FakeGuiClient(polls)))
    keys = GuiKeySource(fake_env)
    env = make("reach-valve")
    stats = record(env, KeyboardCommands(keys, KeyMap.parse((2, 3), None), 0.03, poll=0.05), _writer(tmp_path, env), 5)
    assert stats.saved == [0, 1] and stats.stopped
    arrays = load_arrays(open_dataset(tmp_path / "ds"))
    np.testing.assert_allclose(arrays["action"], [[0.03, 0], [0.03, 0], [0, 0.03], [-0.03, 0]], atol=1e-7)
    assert arrays["episode_index"].tolist() == [0, 0, 0, 1]
    assert keys.read(0.05) is None  # nothing more pressed
    with pytest.raises(KeySourceError, match="--gui"):
        GuiKeySource(SimpleNamespace(unwrapped=SimpleNamespace(render_mode=None, client=None)))


def test_gui_source_counts_a_press_whose_trigger_pybullet_dropped():
    """Under Xvfb PyBullet sometimes reports a press only by its release (or only as held): still one press each."""
    from types import SimpleNamespace

    from bc2rl.envs.bullet import p

    down, hit, up = p.KEY_IS_DOWN, p.KEY_WAS_TRIGGERED | p.KEY_IS_DOWN, p.KEY_WAS_RELEASED
    polls = [{ord("u"): up},  # the trigger lost: the release alone
             {ord("u"): hit}, {ord("u"): up},  # seen whole: one press
             {ord("i"): down}, {ord("i"): down}, {ord("i"): up},  # the trigger lost, then held: one press
             {ord("j"): hit | up}]
    keys = GuiKeySource(SimpleNamespace(unwrapped=SimpleNamespace(render_mode="human", client=_FakeGuiClient(polls))))
    assert [keys.read(0.05) for _ in range(5)] == ["u", "u", "i", "j", None]


def _panel_rows(text: str) -> dict[str, str]:
    """The rows of the last panel rich printed: label -> value."""
    last = text.split("bc2rl record — ")[-1]
    width = SideView().width  # the side view, when drawn, is the panel's first column
    rows = [re.match(r"│ (?:.{%d}   )?(\S+(?: \S+)*)\s{2,}(.*?)\s*│$" % width, line) for line in last.splitlines()]
    return {m[1]: m[2] for m in rows if m}


def test_operator_panel_shows_what_the_agent_sees(tmp_path, make):
    """The live panel's last frame: the agent's observation, the joints, the task state, reward and return,
    the step, success, the saved-episode count (after the save) and the key help."""
    from rich.console import Console

    from bc2rl.envs.actions import from_increments
    from bc2rl.teleop.display import OperatorDisplay

    env = make("reach-valve")
    out = io.StringIO()
    help_text = KeyMap.parse((2, 3), None).help()
    with OperatorDisplay("reach-valve", help_text, Console(file=out, width=220, force_terminal=False), env=env) as display:
        stats = record(env, ExpertCommands(env), _writer(tmp_path, env), episodes=1, display=display)
    rows = _panel_rows(out.getvalue())
    arrays = load_arrays(open_dataset(tmp_path / "ds"))
    obs, info = env.reset(seed=0)  # replay the episode to know its last observation
    for action in arrays["action"]:
        obs, reward, _, _, info = env.step(from_increments(action, env.unwrapped.continuous, env.unwrapped.delta))
    assert stats.saved == [0] and info["is_success"]
    assert rows["observation"] == np.array2string(obs, precision=3, suppress_small=True)
    assert rows["joints (rad)"] == np.array2string(info["joint_positions"], precision=3)
    assert rows["task state"] == np.array2string(info["environment_state"], precision=4)
    assert rows["reward / return"] == f"{reward:+.3f} / {arrays['next.reward'].sum():+.2f}"
    assert rows["step"] == str(stats.frames)
    assert rows["success"] == "yes" and rows["episodes saved"] == "1 / 1" and rows["keys"] == help_text


class _InterruptAfter(CommandSource):
    def __init__(self, env, n):
        self.expert, self.n = ExpertCommands(env), n

    def next(self, obs, info):
        self.n -= 1
        if self.n < 0:
            raise KeyboardInterrupt
        return self.expert.next(obs, info)


def test_interrupt_keeps_finished_episodes(tmp_path, make):
    env = make("push-valve")  # expert episodes last 13 steps: interrupt in the middle of the second
    stats = RecordingStats()
    with pytest.raises(KeyboardInterrupt):
        record(env, _InterruptAfter(env, 20), _writer(tmp_path, env, task="push-valve"), episodes=5, stats=stats)
    ds = open_dataset(tmp_path / "ds")
    assert ds.num_episodes == 1 and ds.num_frames == 13
    assert stats.saved == [0] and stats.lengths == [13] and len(stats.seconds) == 1  # what the session summary shows
    # and recording resumes where it stopped
    w = DatasetWriter(tmp_path / "ds", "push-valve", env, {}, resume=True)
    record(env, ExpertCommands(env), w, episodes=1, seed=0)
    assert open_dataset(tmp_path / "ds").num_episodes == 2 and read_sidecar(tmp_path / "ds")["episodes"][1]["seed"] == 1


def _cli(*args, **kw):
    return subprocess.run([sys.executable, str(REPO / "cli.py"), *args], capture_output=True, text=True, cwd=REPO, **kw)


@pytest.mark.parametrize("kind, saved", [("SIGKILL", 3), ("SIGHUP", 1)])
def test_sigkill_or_a_closed_terminal_leaves_a_readable_dataset(tmp_path, kind, saved):
    """SIGKILL loses at most the episode under way; a hang-up (the operator's terminal closed) ends the
    session as Ctrl-C does: the episode under way discarded, exit 130, not the hang-up's silent death."""
    ds_dir = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, str(REPO / "cli.py"), "record", "--task", "reach-valve", "--dataset",
                             str(ds_dir), "--episodes", "100000", "--source", "expert", "--no-display"],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            side = read_sidecar(ds_dir) if (ds_dir / "meta" / "bc2rl.json").exists() else None
            if side and len(side["episodes"]) >= saved:
                break
            time.sleep(0.2)
        os.kill(proc.pid, getattr(signal, kind))
    finally:
        code = proc.wait(timeout=60)
    assert code == (-signal.SIGKILL if kind == "SIGKILL" else 130)
    ds = open_dataset(ds_dir)
    assert ds.num_episodes >= saved
    assert len(load_arrays(ds)["action"]) == ds.num_frames


_CUT_OFF = """
import os, sys
import bc2rl.datasets.lerobot_io as io
from bc2rl.envs import make_env
from bc2rl.teleop.recorder import ExpertCommands, record
cut_after, rename = sys.argv[2], os.replace
def dying_rename(src, dst):
    rename(src, dst)
    if str(dst).endswith(cut_after):
        os._exit(9)  # the process dies in the middle of publishing episode 1
os.replace = dying_rename
env = make_env("reach-valve")
record(env, ExpertCommands(env), io.DatasetWriter(sys.argv[1], "reach-valve", env, {}), episodes=2)
"""


@pytest.mark.parametrize("cut_after, committed", [("meta/stats.json", False), ("meta/info.json", True)])
def test_a_publication_cut_off_is_finished_or_rolled_back(tmp_path, make, cut_after, committed):
    """Dying with episode 1's frames, metadata and stats in place loses episode 1; dying after its info.json keeps it."""
    root = tmp_path / "ds"
    child = subprocess.run([sys.executable, "-c", _CUT_OFF, str(root), cut_after], cwd=REPO, capture_output=True,
                           text=True)
    assert child.returncode == 9, child.stderr
    cut = open_dataset(root)  # LeRobot opens it either way, with the committed episodes' frames only
    assert cut.num_episodes == 1 + committed and len(load_arrays(cut)["action"]) == cut.num_frames
    assert len(read_sidecar(root)["episodes"]) == 1 + committed
    env = make("reach-valve")
    record(env, ExpertCommands(env), DatasetWriter(root, "reach-valve", env, {}, resume=True), episodes=1)
    ds = open_dataset(root)
    side = read_sidecar(root)
    assert ds.num_episodes == len(ds.meta.episodes) == len(side["episodes"]) == 2 + committed
    assert ds.num_frames == ds.meta.total_frames == len(load_arrays(ds)["action"]) == ds.meta.stats["action"]["count"][0]
    assert [e["seed"] for e in side["episodes"]] == list(range(2 + committed))
    assert not [p.name for p in root.rglob(".*")]  # no journal leftovers (.prev, .part)


def test_one_writer_per_dataset(tmp_path, make):
    env = make("reach-valve")
    first = _writer(tmp_path, env)
    with pytest.raises(DatasetError, match="another bc2rl process is writing to"):
        _writer(tmp_path, env)
    first.close()
    _writer(tmp_path, env).close()


def test_overwrite_and_resume_refusals(tmp_path, make):
    env = make("reach-valve")
    record(env, ExpertCommands(env), _writer(tmp_path, env), episodes=1)
    with pytest.raises(DatasetError, match="already exists: pass --resume .* or --overwrite"):
        _writer(tmp_path, env)
    push = make("push-valve")
    with pytest.raises(DatasetError, match="task reach-valve vs push-valve"):
        DatasetWriter(tmp_path / "ds", "push-valve", push, {}, resume=True)
    with pytest.raises(DatasetError, match="features differ in observation.images.front"):
        _writer(tmp_path, env, camera=(32, 32), resume=True)
    with pytest.raises(DatasetError, match="env options"):
        DatasetWriter(tmp_path / "ds", "reach-valve", env, {"joint_noise": 0.1}, resume=True)
    assert open_dataset(tmp_path / "ds").num_episodes == 1  # nothing was touched
    _writer(tmp_path, env, overwrite=True).close()  # nothing saved: the old dataset stays
    assert open_dataset(tmp_path / "ds").num_episodes == 1
    w = _writer(tmp_path, env, overwrite=True)
    record(env, ExpertCommands(env), w, episodes=2)
    assert open_dataset(tmp_path / "ds").num_episodes == 2


def test_cli_record_errors_are_one_line(tmp_path, run_cli):
    ds_dir = tmp_path / "d"
    ok = run_cli("record", "--task", "push-valve", "--dataset", str(ds_dir), "--episodes", "1", "--source", "expert",
                 "--no-display", "--env-kwargs", '{"reward_mode": "sparse"}')
    assert ok.returncode == 0, ok.stderr
    sidecar = read_sidecar(ds_dir)  # the reward mode next.reward is in, recorded
    assert sidecar["reward_mode"] == "sparse" and sidecar["env_kwargs"] == {"reward_mode": "sparse"}
    arrays = load_arrays(open_dataset(ds_dir))
    np.testing.assert_array_equal(arrays["next.reward"], arrays["next.success"].astype(np.float32))
    for text, says in (('{"reward_mode": "dense"}', "reward_mode must be one of"), ("{reward", "is not JSON")):
        bad = run_cli("record", "--task", "push-valve", "--dataset", str(tmp_path / "e"), "--episodes", "1", "--source",
                      "expert", "--no-display", "--env-kwargs", text)
        assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0 and says in bad.stderr, bad.stderr
        assert not (tmp_path / "e").exists() and not list(tmp_path.glob(".e.*"))
    again = run_cli("record", "--task", "push-valve", "--dataset", str(ds_dir), "--episodes", "1", "--source", "expert",
                    "--no-display")
    assert again.returncode == 2
    assert again.stderr.strip().count("\n") == 0 and "already exists" in again.stderr
    bad = run_cli("record", "--task", "open-door", "--dataset", str(tmp_path / "x"), "--source", "expert")
    assert bad.returncode == 2 and "unknown task 'open-door'" in bad.stderr
    info = run_cli("datasets", "info", str(ds_dir), env={"COLUMNS": "120"})
    assert info.returncode == 0 and "success rate" in info.stdout and "100.0%" in info.stdout
    assert "│ sparse" in next(line for line in info.stdout.splitlines() if "reward (next.reward)" in line)
    stats = json.loads((ds_dir / "meta" / "stats.json").read_text())
    for key in ("observation.state", "observation.environment_state", "action", "next.reward", "next.success"):
        row = next(line for line in info.stdout.splitlines() if f" {key} " in line)  # the whole name, uncut
        assert f"{stats[key]['mean'][0]:.4g}" in row and f"{stats[key]['max'][0]:.4g}" in row
    missing = run_cli("datasets", "info", str(tmp_path / "nope"))
    assert missing.returncode == 2 and "no dataset at" in missing.stderr
    # no display and no controlling terminal (a process of its own): say so and name the flags, and leave no dataset behind
    headless = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    for flags, says in (([], "no keyboard available"), (["--keyboard", "terminal"], "no controlling terminal"),
                        (["--keyboard", "gui", "--no-gui"], "needs the PyBullet window")):
        keys = _cli("record", "--task", "reach-valve", "--dataset", str(tmp_path / "k"), *flags, env=headless,
                    stdin=subprocess.DEVNULL, start_new_session=True)
        assert keys.returncode == 2 and keys.stderr.strip().count("\n") == 0 and says in keys.stderr, keys.stderr
        assert "--" in keys.stderr.split(says)[1] and not (tmp_path / "k").exists()


def test_cli_records_a_human_like_operator_with_its_source(tmp_path, run_cli):
    ds_dir = tmp_path / "human"
    ok = run_cli("record", "--task", "reach-valve", "--variant", "random", "--dataset", str(ds_dir), "--episodes", "2",
                 "--source", "expert", "--expert-style", "human", "--seed", "5", "--no-display",
                 env={"COLUMNS": "250"})  # wide enough that no path in the summary wraps
    assert ok.returncode == 0, ok.stderr
    assert "Map:" not in ok.stderr + ok.stdout  # Hugging Face datasets' progress bars stay out of the panel
    sidecar = read_sidecar(ds_dir)
    assert sidecar["source"] == {"source": "expert", "noise": 0.0, "style": "human", "seed": 5}
    summary = " ".join(ok.stdout.split())  # the session's summary table
    mean = len(load_arrays(open_dataset(ds_dir))["episode_index"]) / 2
    successes = sum(bool(x) for x in load_arrays(open_dataset(ds_dir))["next.success"])
    for text in ("episodes saved │ 2 (the dataset now holds 2)", "episodes discarded │ 0",
                 f"success rate │ {successes / 2:.0%} ({successes} of 2)", f"mean length │ {mean:.1f} frames",
                 f"python cli.py datasets info {ds_dir}", f"lerobot-dataset-viz --repo-id local/human --root {ds_dir}"):
        assert text in summary, (text, summary)
    assert [e["seed"] for e in sidecar["episodes"]] == [5, 6]
    names = json.loads((ds_dir / "meta" / "info.json").read_text())["features"]["observation.environment_state"]["names"]
    assert names == ["goal_dx", "goal_dz", "handle_sin", "handle_cos", "valve_dx", "valve_dz",
                     "joint2_target_lag", "joint3_target_lag"]
    bad = run_cli("record", "--task", "reach-valve", "--dataset", str(tmp_path / "b"), "--expert-style", "human",
                  "--keys-file", str(tmp_path / "none"))
    assert bad.returncode == 2 and "--expert-style goes with --source expert" in bad.stderr
    bad = run_cli("record", "--task", "reach-valve", "--dataset", str(tmp_path / "c"), "--source", "expert",
                  "--expert-style", "sloppy", "--no-display")
    assert bad.returncode == 2 and "unknown expert style 'sloppy'" in bad.stderr and not (tmp_path / "c").exists()


def test_camera_frames_decode(tmp_path, make):
    """Each episode's video frames decode to the images the camera saw at those steps."""
    from bc2rl.envs.actions import from_increments

    env = make("reach-valve")
    u = env.unwrapped
    scheduling = os.sched_getscheduler(0)
    record(env, ExpertCommands(env), _writer(tmp_path, env, camera=(48, 48)), episodes=3, camera=(48, 48))
    # SVT-AV1, LeRobot's encoder, makes a root process's thread real-time: the writer puts it back
    assert os.sched_getscheduler(0) == scheduling
    ds = open_dataset(tmp_path / "ds")
    side = read_sidecar(tmp_path / "ds")
    arrays = load_arrays(ds)
    for k in range(3):
        rows = np.flatnonzero(arrays["episode_index"] == k)
        env.reset(seed=side["episodes"][k]["seed"], options={"configuration": side["episodes"][k]["configuration"]})
        expected = []
        for r in rows:  # the image of frame r is taken before its action
            expected.append(u.camera_image(48, 48).astype(np.float32) / 255.0)
            env.step(from_increments(arrays["action"][r], u.continuous, u.delta))
        first, last = (ds[int(r)]["observation.images.front"].permute(1, 2, 0).numpy() for r in (rows[0], rows[-1]))
        assert first.shape == (48, 48, 3)
        assert np.abs(first - expected[0]).mean() < 0.02 and np.abs(last - expected[-1]).mean() < 0.02
        if len(rows) > 5:  # the arm moved: the check above tells frames apart
            assert np.abs(last - expected[0]).mean() > 0.02


@pytest.mark.parametrize("task", ["reach-valve", "push-valve", "turn-valve", "reach-turn-valve"])
def test_side_view_draws_the_tool_and_the_goal_where_kinematics_puts_them(task, make):
    """The panel's drawing of the arm: the tool point (the pinch point on the grasp tasks) and the
    goal are marked in the cells that forward kinematics and the valve's geometry give."""
    from bc2rl.envs.kinematics import arm_geometry, planar_points
    from bc2rl.envs.robot import valve_shape
    from bc2rl.envs.tasks import grip_point
    from bc2rl.teleop.sideview import SideView

    env = make(task, **get_task(task).env_kwargs("random"))
    u = env.unwrapped
    env.reset(seed=4)
    for action in (0, 0, 2):
        env.step(action)
    view = SideView().draw(env)
    lines = view.lines()
    q = u.robot.joint_positions()
    hand = arm_geometry().pinch if u.grasps else None
    tool = planar_points(q[1:4], hand=hand)[-1]
    row, col = view.cell(*tool)
    assert lines[row][col] == "o"
    if task == "reach-valve":
        goal = u.task.goal[[0, 2]]
    else:
        goal = grip_point(u.valve_centre, u.turn_task.goal_handle_angle(), valve_shape().stem_length)
    row, col = view.cell(*goal)
    assert lines[row][col] == ("x" if task == "reach-valve" else "+")
    assert any(ch not in " ox+" for line in lines for ch in line)  # the links and the valve are drawn
    assert len(lines) == view.height and all(len(line) == view.width for line in lines)


def test_the_first_key_of_a_terminal_session_is_recorded_and_shown(tmp_path):
    """``record --keyboard terminal`` in a pseudo-terminal (as in tmux or over SSH): once the panel
    says it is ready, the first key press makes step 1 on the panel and the dataset's first frame."""
    import pty
    import select

    ansi = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]|\x1b[()][0-9A-Za-z]")
    pid, fd = pty.fork()
    if pid == 0:
        os.environ.update(MPLBACKEND="Agg", HF_HUB_OFFLINE="1", COLUMNS="200", LINES="50", TERM="xterm")
        os.execv(sys.executable, [sys.executable, str(REPO / "cli.py"), "record", "--task", "reach-valve", "--dataset",
                                  str(tmp_path / "ds"), "--episodes", "1", "--keyboard", "terminal", "--no-gui"])
    out = ""

    def wait_for(pattern: str, after: int = 0) -> None:
        nonlocal out
        deadline = time.monotonic() + 120
        while not re.search(pattern, ansi.sub("", out)[after:]):
            assert time.monotonic() < deadline, out[-2000:]
            if select.select([fd], [], [], 0.1)[0]:
                out += os.read(fd, 65536).decode(errors="ignore")

    try:
        wait_for(r"step\s+0\s+ready")
        mark = len(ansi.sub("", out))
        os.write(fd, b"u")
        wait_for(r"step\s+1\b", after=mark)
        os.write(fd, b"q")
        wait_for(r"recording session")
    finally:
        os.waitpid(pid, 0)
        os.close(fd)
    arrays = load_arrays(open_dataset(tmp_path / "ds"))
    np.testing.assert_allclose(arrays["action"], [[0.03, 0.0]], atol=1e-7)


@pytest.mark.skipif(shutil.which("Xvfb") is None or shutil.which("xdotool") is None,
                    reason="needs Xvfb and xdotool (Debian/Ubuntu: sudo apt install xvfb xdotool)")
def test_gui_key_source_in_a_real_pybullet_window(tmp_path):
    """The PyBullet GUI key source for real: a virtual X display, the record command with --gui,
    and key presses sent to the window as a person types them."""
    # Xvfb picks a free display itself (a fixed one may be held by a stale server) and names it on a pipe
    read_fd, write_fd = os.pipe()
    xvfb = subprocess.Popen(["Xvfb", "-displayfd", str(write_fd), "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
                            pass_fds=(write_fd,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write_fd)
    rec, log = None, tmp_path / "record.log"
    try:
        ready, _, _ = select.select([read_fd], [], [], 30)
        assert ready, "Xvfb did not start"
        display = ":" + os.read(read_fd, 64).decode().strip()
        # LP_NUM_THREADS: Mesa's software renderer on one thread, not one per core (it starves the rest)
        env = {**os.environ, "DISPLAY": display, "MPLBACKEND": "Agg", "HF_HUB_OFFLINE": "1", "LP_NUM_THREADS": "1"}
        with log.open("w") as out:  # a file, not a pipe: PyBullet's GUI talks a lot, and a full pipe blocks it
            rec = subprocess.Popen([sys.executable, str(REPO / "cli.py"), "record", "--task", "reach-valve",
                                    "--dataset", str(tmp_path / "ds"), "--episodes", "1", "--keyboard", "gui", "--gui",
                                    "--no-display"], env=env, stdout=out, stderr=subprocess.STDOUT,
                                   stdin=subprocess.DEVNULL)
        deadline, window = time.monotonic() + 60, ""
        while not window and time.monotonic() < deadline and rec.poll() is None:
            found = subprocess.run(["xdotool", "search", "--name", "Bullet"], env=env, capture_output=True, text=True,
                                   timeout=20)
            window = found.stdout.split()[0] if found.stdout.split() else ""
            time.sleep(0.5)
        assert window, log.read_text()[-3000:] if rec.poll() is not None else "no PyBullet window appeared"
        time.sleep(1.0)  # the window opens once the keys answer
        for key in ("u", "u", "i", "j", "k", "u", "i", "j", "q"):  # eight moves, typed as a person types
            subprocess.run(["xdotool", "windowfocus", "--sync", window, "key", key], env=env, check=True, timeout=20)
            time.sleep(0.4)
        assert rec.wait(timeout=60) == 0, log.read_text()[-3000:]
    finally:
        if rec is not None and rec.poll() is None:
            rec.kill()
            rec.wait()
        os.close(read_fd)
        xvfb.terminate()
        xvfb.wait(timeout=10)
    arrays = load_arrays(open_dataset(tmp_path / "ds"))
    up, down, bend, unbend = [0.03, 0], [-0.03, 0], [0, 0.03], [0, -0.03]
    np.testing.assert_allclose(arrays["action"], [up, up, bend, down, unbend, up, bend, down], atol=1e-7)
