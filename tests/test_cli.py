"""The command line's own texts."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import typer

from bc2rl.cli import app

REPO = Path(__file__).resolve().parent.parent


def _commands(group, prefix: str = ""):
    for name, cmd in group.commands.items():
        if hasattr(cmd, "commands"):  # a group (typer bundles its own click)
            yield from _commands(cmd, f"{prefix}{name} ")
        else:
            yield f"{prefix}{name}", cmd


def test_help_texts_survive_rich_markup():
    """Typer renders help through rich, which silently drops anything in square brackets that looks like a
    markup tag ("[default: ...]" printed as nothing): no command's or option's help may contain one."""
    root = typer.main.get_command(app)
    commands = list(_commands(root))
    assert {"record", "bc", "finetune", "train", "eval", "compare", "datasets info"} <= {n for n, _ in commands}
    tag = re.compile(r"\[[A-Za-z/][^\]]*\]")
    texts = [(name, "(the command)", cmd.help) for name, cmd in commands]
    texts += [(name, p.name, getattr(p, "help", None)) for name, cmd in commands for p in cmd.params]
    bad = [t for t in texts if t[2] and tag.search(t[2])]
    assert not bad, bad


def test_finetune_help_groups_its_options_by_purpose_the_common_ones_first():
    from bc2rl.cli.common import help_panels

    finetune = dict(_commands(typer.main.get_command(app)))["finetune"]
    panels = {}
    for p in finetune.params:
        panels.setdefault(getattr(p, "rich_help_panel", None), []).append(p.name)
    assert {"task", "init", "out", "timesteps", "env_kwargs", "seed"} <= set(panels[None])
    assert len(panels[None]) <= 12  # the common options fit on one screen
    assert "margin" in panels["Off-policy learning (dqn, sac)"] and "n_envs" in panels["Evaluation, checkpoints and parallelism"]
    with pytest.raises(TypeError, match="no option 'nope'"):
        help_panels({"x": ("nope",)})(lambda task: None)


def test_a_run_writes_its_settings_and_config_repeats_it_with_flags_over_it(expert_dataset, tmp_path, run_cli):
    import yaml

    data = expert_dataset("reach-valve", 3)
    first = tmp_path / "bc"
    r = run_cli("bc", "--dataset", str(data), "--task", "reach-valve", "--out", str(first), "--epochs", "1",
                "--eval-episodes", "1", "--hidden", "16,16")
    assert r.returncode == 0, r.stderr[-3000:]
    settings = yaml.safe_load((first / "config.yaml").read_text())
    assert settings["epochs"] == 1 and settings["hidden"] == "16,16" and settings["dataset"] == [str(data)]
    again = tmp_path / "again"
    r = run_cli("bc", "--config", str(first / "config.yaml"), "--out", str(again), "--seed", "3")
    assert r.returncode == 0, r.stderr[-3000:]
    meta = json.loads((again / "bc_meta.json").read_text())
    assert meta["config"]["epochs"] == 1 and meta["config"]["seed"] == 3  # the file's settings, the flag over them
    assert yaml.safe_load((again / "config.yaml").read_text()) == {**settings, "out": str(again), "seed": 3}
    (tmp_path / "bad.yaml").write_text("epochs: 1\nbogus: 3\n")
    r = run_cli("bc", "--config", str(tmp_path / "bad.yaml"), "--out", str(tmp_path / "never"))
    assert r.returncode == 2 and "bogus is no setting of `bc`" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "never").exists()


def test_experts_command_drives_imperfect_operators(run_cli):
    import os

    def run(*flags, in_process=True):  # in this process (cli.py's entry point) but for the first
        args = ["experts", "--episodes", "2", "--task", "reach-valve", *flags]
        if in_process:
            return run_cli(*args, env={"COLUMNS": "200"})
        return subprocess.run([sys.executable, str(REPO / "cli.py"), *args], capture_output=True, text=True,
                              env={**os.environ, "COLUMNS": "200"})

    ok = run("--style", "human", "--noise", "0.1", in_process=False)
    assert ok.returncode == 0 and "Expert, human, noise 0.1" in ok.stdout, ok.stderr
    bad = run("--style", "sloppy")
    assert bad.returncode == 2 and "unknown --style 'sloppy'" in bad.stderr and bad.stderr.strip().count("\n") == 0
    unreachable = run("--env-kwargs", '{"goal_tolerance": 1e-9}')  # the env options apply: no goal is ever close enough
    assert unreachable.returncode == 0 and "│ reach-valve │    0.0% │" in unreachable.stdout, unreachable.stdout
    assert "│ reach-valve │  100.0% │" in run().stdout
    bad = run("--env-kwargs", '{"valve_colour": "red"}')
    assert bad.returncode == 2 and "valve_colour" in bad.stderr and bad.stderr.strip().count("\n") == 0


def test_output_to_a_pipe_keeps_table_rows_whole(tmp_path):
    """`robot check | tee log`: rich would cut its tables at 80 columns when stdout is not a terminal."""
    import os

    from bc2rl.hardware.emulator import ServoBusEmulator

    env = {k: v for k, v in os.environ.items() if k != "COLUMNS"}
    with ServoBusEmulator([11, 12, 13, 14, 15], link=tmp_path / "bus"):
        run = subprocess.run([sys.executable, str(Path(__file__).parent.parent / "cli.py"), "robot", "check",
                              str(tmp_path / "bus")], capture_output=True, text=True, env=env, timeout=120)
    table = [line for line in run.stdout.splitlines() if "joint1" in line]
    assert table and "…" not in run.stdout, run.stdout


def test_robot_emulate_in_the_background_keeps_serving(tmp_path):
    """`robot emulate &` gets end-of-file on stdin: it goes on serving, and SIGTERM stops it cleanly."""
    import signal
    import time

    import dynamixel_sdk as dxl

    link = tmp_path / "omx"
    proc = subprocess.Popen([sys.executable, str(Path(__file__).parent.parent / "cli.py"), "robot", "emulate", "--link",
                             str(link)], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        deadline = time.monotonic() + 60
        while not link.exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
        time.sleep(1.0)  # past the end of stdin
        assert proc.poll() is None, proc.communicate()
        port = dxl.PortHandler(str(link))
        assert port.openPort()
        try:
            assert dxl.PacketHandler(2.0).ping(port, 11)[1] == dxl.COMM_SUCCESS
        finally:
            port.closePort()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0 and "stdin is closed" in out and "emulator stopped" in out, (out, err)
    assert "Traceback" not in err and not link.exists()


def test_finetune_ends_naming_the_file_to_evaluate_and_a_lost_best():
    from pathlib import Path

    from bc2rl.cli.learn import curve_verdict

    row = lambda steps, s, ret: {"env_steps": steps, "success_rate": s, "mean_return": ret}  # noqa: E731
    lost = curve_verdict([row(0, 0.8, 1.0), row(2000, 0.9, 2.0), row(4000, 0.7, 1.5)], Path("r/dqn.zip"), Path("r"))
    assert lost[0] == "curve (its own evaluation seeds): start 80%, best 90% at 2,000 env steps, last 70%"
    assert "20 points below" in lost[1] and "(90% at 2,000 env steps)" in lost[1]
    assert lost[-1] == "evaluate on held-out seeds: python cli.py eval r/dqn.zip"
    assert len(curve_verdict([row(0, 0.8, 1.0), row(2000, 0.8, 1.0)], Path("r/ppo.zip"), Path("r"))) == 2
