"""compare and pipeline end to end on tiny budgets."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

import bc2rl.rl.compare as compare_mod
from bc2rl.rl.compare import CompareConfig, run_compare

REPO = Path(__file__).resolve().parent.parent
TINY = dict(task="reach-valve", seeds=2, timesteps=256, demos=5, eval_freq=128, eval_episodes=4, workers=1)


@pytest.fixture(autouse=True)
def _small_ppo(monkeypatch):
    """Tiny rollouts so a 256-step run still has several evaluations and updates."""
    from bc2rl.rl import training

    small = {**training.PRESETS["default"], "n_steps": 64, "batch_size": 32, "n_epochs": 2}
    monkeypatch.setitem(training.PRESETS, "default", small)


def test_compare_writes_all_outputs_and_the_table_matches_results(tmp_path):
    out = tmp_path / "cmp"
    results = run_compare(CompareConfig(**TINY), out)
    for name in ("results.json", "results.md", "curves.png"):
        assert (out / name).stat().st_size > 0
    saved = json.loads((out / "results.json").read_text())
    assert saved["methods"] == json.loads(json.dumps(results["methods"]))
    table = (out / "results.md").read_text()
    for method, entry in saved["methods"].items():
        row = next(line for line in table.splitlines() if line.startswith(f"| {entry['label']} |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[3] == f"{entry['start_success']['mean']:.0%}"
        assert cells[4] == f"{entry['final_success']['mean']:.1%} ± {entry['final_success']['std']:.1%}"
        assert cells[5] == f"{entry['lowest_success']['mean']:.0%} / {entry['lowest_success']['min']:.0%}"
        for col, key in ((1, "steps_to_90"), (2, "steps_to_95")):
            s = entry[key]
            if s["reached"] == 0:
                assert cells[col] == "not reached"
            else:
                assert cells[col].startswith(f"{s['mean']:,.0f}")
        curves = [saved["curves"][str(k)][method]["curve"] for k in range(2)]
        finals = [c[-1]["success_rate"] for c in curves]
        assert entry["final_success"]["per_seed"] == finals
    bc = saved["methods"]["bc"]
    assert bc["steps_to_90"]["per_seed"] == [0.0 if s >= 0.9 else None for s in bc["final_success"]["per_seed"]]


def test_compare_resumes_without_rerunning_finished_seeds(tmp_path, monkeypatch):
    out = tmp_path / "cmp"
    cfg = CompareConfig(**TINY)
    run_compare(cfg, out)
    import shutil

    shutil.rmtree(out / "seed_1" / "bc_ppo_stab")  # as if interrupted during the last run of seed 1
    calls = []
    real = compare_mod.run_method

    def spy(method, cfg, seed, *a, **kw):
        folder = a[1]
        if not (folder / "done.json").exists():
            calls.append((seed, method))
        return real(method, cfg, seed, *a, **kw)

    monkeypatch.setattr(compare_mod, "run_method", spy)
    run_compare(cfg, out)
    assert calls == [(1, "bc_ppo_stab")]
    with pytest.raises(ValueError, match="other settings"):
        run_compare(CompareConfig(**{**TINY, "timesteps": 512}), out)
    calls.clear()  # more seeds: only the new seed runs, and the results cover all three
    three = run_compare(CompareConfig(**{**TINY, "seeds": 3}), out)
    assert sorted(set(calls)) == [(2, m) for m in sorted(compare_mod.METHODS)]
    assert len(three["methods"]["ppo"]["final_success"]["per_seed"]) == 3


def test_pipeline_end_to_end(tmp_path):
    out = tmp_path / "pipe"
    r = subprocess.run([sys.executable, str(REPO / "cli.py"), "pipeline", "--task", "reach-valve", "--out", str(out),
                        "--timesteps", "512", "--demos", "5", "--eval-episodes", "5", "--n-envs", "1"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    for stage in ("[1/5]", "[2/5]", "[3/5]", "[4/5]", "[5/5]"):
        assert stage in r.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["metrics"]) == {"bc", "finetune", "ppo"}
    assert (out / "curves.png").stat().st_size > 0
    for sub in ("dataset/meta/info.json", "bc/bc_policy.pth", "finetune/ppo.zip", "ppo/ppo.zip"):
        assert (out / sub).exists(), sub
    assert re.search(r"BC→PPO", r.stdout)
