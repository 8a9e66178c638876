"""Optuna sweeps: trials, resuming, the tables and the best command, refusals."""

import csv
import json
import re
import shlex

TINY = ["--task", "reach-valve", "--variant", "thesis", "--timesteps", "256", "--eval-freq", "128", "--eval-episodes",
        "3", "--heldout-episodes", "4"]


def test_a_sweep_resumes_writes_its_tables_and_a_command_that_runs(tmp_path, run_cli):
    out = tmp_path / "sweep"
    r = run_cli("sweep", *TINY, "--trials", "2", "--out", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    assert (out / "optuna.journal").exists()
    first = list(csv.DictReader((out / "trials.csv").open()))
    assert [row["trial"] for row in first] == ["0", "1"] and all(row["state"] == "COMPLETE" for row in first)
    r = run_cli("sweep", *TINY, "--trials", "3", "--out", str(out))  # one more trial, the first two kept
    assert r.returncode == 0, r.stderr[-2000:]
    rows = list(csv.DictReader((out / "trials.csv").open()))
    assert len(rows) == 3 and rows[:2] == first
    assert "trials: 3" in (out / "config.yaml").read_text()  # its settings, for --config to repeat it
    assert sorted(p.name for p in (out / "trials").iterdir()) == ["trial_0", "trial_1", "trial_2"]
    best = json.loads((out / "best.json").read_text())["best"]
    assert best["curve_auc"] == max(float(row["curve_auc"]) for row in rows)
    assert f"| {best['trial']} (best) |" in (out / "trials.md").read_text()
    cmd = shlex.split(best["command"])
    assert cmd[:3] == ["python", "cli.py", "train"] and repr(best["params"]["learning_rate"]) in cmd
    cmd[cmd.index("--out") + 1] = str(tmp_path / "best")
    rerun = run_cli(*cmd[2:])  # as `python cli.py ...` runs it
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    config = json.loads((tmp_path / "best" / "config.json").read_text())
    assert all(config["ppo"][k] == best["params"][k] for k in ("learning_rate", "ent_coef", "clip_range", "n_steps",
                                                                "n_epochs"))  # exactly the trial's
    assert (config["eval_freq"], config["eval_episodes"], config["torch_threads"]) == (128, 3, 1)  # the trial's curve


def test_a_residual_sweep_draws_the_residual_settings_and_its_command_reruns_them(tmp_path, run_cli):
    out = tmp_path / "sweep"
    r = run_cli("sweep", *TINY, "--residual", "expert", "--trials", "1", "--out", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    best = json.loads((out / "best.json").read_text())["best"]
    assert {"residual_temperature", "critic_warmup_steps"} <= set(best["params"]) and "residual_std" not in best["params"]
    md = (out / "trials.md").read_text()
    assert "residual PPO over the expert" in md and re.search(r"\| \d+\.\d% \[\d+\.\d%, \d+\.\d%\] \|", md)
    row = next(csv.DictReader((out / "trials.csv").open()))
    assert float(row["steps_to_90"]) == 0  # the expert's 100 % from the start
    cmd = shlex.split(best["command"])
    assert cmd[:5] == ["python", "cli.py", "finetune", "--task", "reach-valve"] and cmd[5:7] == ["--residual", "expert"]
    cmd[cmd.index("--out") + 1] = str(tmp_path / "best")
    rerun = run_cli(*cmd[2:])  # as `python cli.py ...` runs it
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    config = json.loads((tmp_path / "best" / "config.json").read_text())
    curve = [row["mean_return"] for row in csv.DictReader((tmp_path / "best" / "curve.csv").open())]
    assert curve == [row["mean_return"] for row in csv.DictReader((out / "trials" / "trial_0" / "curve.csv").open())]
    assert config["residual"]["temperature"] == best["params"]["residual_temperature"]
    assert config["stabilisers"]["critic_warmup_steps"] == best["params"]["critic_warmup_steps"]


def test_bad_sweeps_are_refused_in_one_line(tmp_path, run_cli):
    out = tmp_path / "sweep"
    assert run_cli("sweep", *TINY, "--trials", "1", "--out", str(out)).returncode == 0
    cases = [([*TINY[:-6], "--timesteps", "512", "--trials", "1", "--out", str(out)], "holds a sweep with other settings"),
             (["--task", "lift-valve", "--trials", "1", "--out", str(tmp_path / "x")], "unknown task 'lift-valve'"),
             ([*TINY, "--trials", "1", "--init", str(tmp_path), "--out", str(tmp_path / "y")], "is not a BC run"),
             ([*TINY, "--trials", "1", "--backend", "spark", "--out", str(tmp_path / "z")], "unknown backend"),
             ([*TINY, "--trials", "1", "--residual", "teacher", "--out", str(tmp_path / "r")], "unknown residual base"),
             ([*TINY, "--trials", "1", "--residual", "bc", "--out", str(tmp_path / "r")], "--residual bc needs --init")]
    for args, message in cases:
        r = run_cli("sweep", *args)
        assert r.returncode == 2 and message in r.stderr, r.stderr
        assert len([line for line in r.stderr.strip().splitlines() if line.startswith("error")]) == 1
