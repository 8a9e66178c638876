"""compare and pipeline end to end on tiny budgets."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

import bc2rl.experiments.compare as compare_mod
from bc2rl.datasets.lerobot_io import read_sidecar
from bc2rl.envs import get_task
from bc2rl.experiments.compare import CompareConfig, run_compare
from bc2rl.policy.evaluation import HELDOUT_SEED_BASE, demo_draw_seed

REPO = Path(__file__).resolve().parent.parent
TINY = dict(task="reach-valve", seeds=2, timesteps=256, demos=5, eval_freq=128, eval_episodes=4, heldout_episodes=6,
            workers=1)
#: For the tests of resuming, which check what runs and what is refused, not the tables: the least that
#: still trains (two rollouts of the small preset), evaluates and compares.
RESUMING = {**TINY, "timesteps": 128, "eval_episodes": 2, "heldout_episodes": 2}


pytestmark = pytest.mark.usefixtures("fast_bootstrap")


@pytest.fixture(autouse=True)
def _small_ppo(monkeypatch):
    """Tiny rollouts so a 256-step run still has several evaluations and updates."""
    from bc2rl.rl import training

    small = {**training.PRESETS["default"], "n_steps": 64, "batch_size": 32, "n_epochs": 2}
    monkeypatch.setitem(training.PRESETS, "default", small)


def _cells(table: str, label: str) -> list[str]:
    row = next(line for line in table.splitlines() if line.startswith(f"| {label} |"))
    return [c.strip() for c in row.strip("|").split("|")]


def test_compare_with_demo_options_writes_every_cell_from_results(tmp_path):
    """Noisy human-like demonstrations, 1-epoch BC, the warm start's preparations: every table cell
    is what results.json holds."""
    out = tmp_path / "cmp"
    cfg = CompareConfig(**TINY, demo_noise=0.3, demo_style="human", bc_epochs=1,
                        warm_start={"target_entropy": 0.5, "value_pretrain_epochs": 2},
                        stabilisers={"bc_reg_weight": 0.5, "bc_reg_steps": 128, "bc_reg_target": "demos",
                                     "bc_reg_loss": "mse"})
    results = run_compare(cfg, out)
    for name in ("results.json", "results.md", "curves.png"):
        assert (out / name).stat().st_size > 0
    saved = json.loads((out / "results.json").read_text())
    assert saved["methods"] == json.loads(json.dumps(results["methods"]))
    assert saved["config"]["demo_style"] == "human" and saved["config"]["bc_epochs"] == 1
    # each seed its own demonstrations, from its own draw of episode seeds
    for k in range(2):
        assert read_sidecar(out / f"seed_{k}" / "dataset")["source"] == {
            "source": "expert", "noise": 0.3, "style": "human", "seed": demo_draw_seed(k)}
    assert demo_draw_seed(1) >= demo_draw_seed(0) + TINY["demos"] and not (out / "dataset").exists()
    bc_data = [json.loads((out / f"seed_{k}" / "bc" / "bc_meta.json").read_text())["dataset"]["path"] for k in range(2)]
    assert bc_data == [str(out / f"seed_{k}" / "dataset") for k in range(2)]
    assert len(json.loads((out / "seed_0" / "bc" / "bc_meta.json").read_text())["epochs"]) == 1
    report = json.loads((out / "seed_0" / "bc_ppo" / "config.json").read_text())["warm_start_report"]
    assert report["entropy_after"] == pytest.approx(0.5, abs=1e-3) and "value_loss_after" in report
    assert saved["config"]["stabilisers"] == {"bc_reg_weight": 0.5, "bc_reg_steps": 128, "bc_reg_target": "demos"}
    run = json.loads((out / "seed_0" / "bc_ppo" / "config.json").read_text())["stabilisers"]
    assert run["bc_reg_target"] == "demos" and run["bc_reg_weight"] == 0.5
    scratch = json.loads((out / "seed_0" / "ppo" / "config.json").read_text())["stabilisers"]
    assert scratch["bc_reg_weight"] == 0 and scratch.get("bc_reg_target", "bc") == "bc"  # BC→PPO's only
    table = (out / "results.md").read_text()
    assert "5 human-like expert demonstrations with 30% random actions (each seed its own)" in table
    assert "BC for 1 epoch" in table
    for method, e in saved["methods"].items():
        cells = _cells(table, e["label"])
        for col, key in ((1, "steps_to_90"), (2, "steps_to_95")):
            s = e[key]
            assert cells[col] == "not reached" if s["reached"] == 0 else cells[col].startswith(f"{s['mean']:,.0f}")
        h = e["heldout"]
        assert cells[3] == f"{h['iqm']['iqm']:.1%} [{h['iqm']['ci95'][0]:.1%}, {h['iqm']['ci95'][1]:.1%}]"
        assert cells[4] == (f"{h['pooled']['rate']:.1%} [{h['pooled']['ci95'][0]:.1%}, {h['pooled']['ci95'][1]:.1%}] "
                            f"({h['pooled']['episodes']:,} episodes)")
        assert cells[5] == (f"{e['worst_drop_below_base']['max'] * 100:.0f} points" if method == "bc_ppo" else "–")
        assert cells[6] == f"{e['wall_time']['mean']:.0f}"
        finals = [saved["curves"][str(k)][method]["final"][h["mode"]]["success_rate"] for k in range(2)]
        assert h["per_seed"] == finals and h["pooled"]["episodes"] == 2 * TINY["heldout_episodes"]
        assert h["first_seed"] == HELDOUT_SEED_BASE
    p = saved["probability_of_improvement"]["bc_ppo>ppo"]
    assert f"{p['probability']:.2f} [{p['ci95'][0]:.2f}, {p['ci95'][1]:.2f}]" in table
    bc = saved["methods"]["bc"]
    bc_curve = [saved["curves"][str(k)]["bc"]["curve"][0]["success_rate"] for k in range(2)]
    assert bc["steps_to_90"]["per_seed"] == [0.0 if s >= 0.9 else None for s in bc_curve]


def test_compare_resumes_without_rerunning_finished_runs(tmp_path, monkeypatch):
    out = tmp_path / "cmp"
    cfg = CompareConfig(**RESUMING)
    run_compare(cfg, out)
    import shutil

    shutil.rmtree(out / "seed_1" / "bc_ppo")  # as if interrupted during the last run of seed 1
    calls = []
    real = compare_mod.run_method

    def spy(method, cfg, seed, *a, **kw):
        folder = a[1]
        if not (folder / "done.json").exists():
            calls.append((seed, method))
        return real(method, cfg, seed, *a, **kw)

    monkeypatch.setattr(compare_mod, "run_method", spy)
    run_compare(cfg, out)
    assert calls == [(1, "bc_ppo")]
    with pytest.raises(ValueError, match="other settings"):
        run_compare(CompareConfig(**{**RESUMING, "timesteps": 512}), out)
    with pytest.raises(ValueError, match="other settings"):
        run_compare(CompareConfig(**{**RESUMING, "demo_noise": 0.1}), out)
    calls.clear()  # more seeds: only the new seed runs, and the results cover all three
    three = run_compare(CompareConfig(**{**RESUMING, "seeds": 3}), out)
    assert sorted(set(calls)) == [(2, m) for m in sorted(compare_mod.DEFAULT_METHODS)]
    assert len(three["methods"]["ppo"]["heldout"]["per_seed"]) == 3
    # BC runs trained otherwise (here: as BC's defaults once did) are not resumed under today's BC
    meta_path = out / "seed_0" / "bc" / "bc_meta.json"
    meta = json.loads(meta_path.read_text())
    before = (out / "compare.json").read_text()
    for config, fix in (({"epochs": 7}, "pass --bc-epochs 7 to resume them"),  # BC's budget before: 1 val episode of 5
                        ({"epochs": 30, "min_val_episodes": None, "min_steps": None}, "pass another --out")):
        old = {k: v for k, v in {**meta["config"], **config}.items() if v is not None}
        meta_path.write_text(json.dumps({**meta, "config": old}))
        with pytest.raises(ValueError, match=r"holds BC runs trained otherwise \(at most \d+ epochs, not BC's default.*"
                           + re.escape(fix)):
            run_compare(CompareConfig(**{**RESUMING, "seeds": 3}), out)
        assert (out / "compare.json").read_text() == before
    meta_path.write_text(json.dumps({**meta, "config": {**meta["config"], "epochs": 7}}))
    calls.clear()
    run_compare(CompareConfig(**{**RESUMING, "seeds": 3, "bc_epochs": 7}), out)  # resumed: nothing re-runs
    assert calls == [] and json.loads((out / "compare.json").read_text())["bc_epochs"] == 7


def test_a_compare_from_before_per_seed_draws_resumes_as_the_fixed_draw_it_was(tmp_path):
    from bc2rl.experiments.compare import _config_record, check_resumable

    old = _config_record(CompareConfig(**TINY, demo_draw="fixed"))
    del old["demo_draw"]  # older compares did not record it: every seed shared one set
    (tmp_path / "compare.json").write_text(json.dumps(old))
    check_resumable(CompareConfig(**TINY, demo_draw="fixed"), tmp_path)
    with pytest.raises(ValueError, match=r"other settings \(demo_draw\)"):
        check_resumable(CompareConfig(**TINY), tmp_path)
    with pytest.raises(ValueError, match="unknown --demo-draw 'each'"):
        CompareConfig(**TINY, demo_draw="each")
    with pytest.raises(ValueError, match="--demo-draw fixed"):
        CompareConfig(**{**TINY, "demos": 1001})


def test_a_bc_term_no_run_uses_does_not_block_resuming(tmp_path):
    from bc2rl.experiments.compare import _config_record, check_resumable
    from bc2rl.rl.training import STABILISER_DEFAULTS

    old = CompareConfig(**{**TINY, "stabilisers": {**STABILISER_DEFAULTS, "bc_reg_weight": 1.0}})
    new = CompareConfig(**TINY)  # today's default weight
    assert old.stabilisers != new.stabilisers
    (tmp_path / "compare.json").write_text(json.dumps(_config_record(old)))

    def bc_run(seed, epochs, best, cap=None):
        meta = {"config": {"epochs": cap, "min_steps": 200}, "epochs": [{}] * epochs, "best_epoch": best}
        (tmp_path / f"seed_{seed}" / "bc").mkdir(parents=True, exist_ok=True)
        (tmp_path / f"seed_{seed}" / "bc" / "bc_meta.json").write_text(json.dumps(meta))

    for seed in range(new.seeds):
        bc_run(seed, 30, 24)
    check_resumable(new, tmp_path)  # every BC run finished: the term ran over none, its weight is moot
    bc_run(0, 1, 1, cap=1)  # cut short by --epochs 1: the term ran there, so its weight counts
    with pytest.raises(ValueError, match=r"other settings \(stabilisers: .*'bc_reg_weight': 1.0.* there"):
        check_resumable(new, tmp_path)
    bc_run(0, 30, 24)
    (tmp_path / "seed_1" / "bc" / "bc_meta.json").unlink()  # a seed still to train could be cut short
    with pytest.raises(ValueError, match="other settings"):
        check_resumable(new, tmp_path)
    bc_run(1, 30, 24)
    with pytest.raises(ValueError, match="other settings"):  # a term over every BC run counts
        check_resumable(CompareConfig(**{**TINY, "stabilisers": {**STABILISER_DEFAULTS, "bc_reg_when": "always"}}), tmp_path)


def test_scratch_only_compare_records_no_demonstrations(tmp_path, monkeypatch):
    out = tmp_path / "scratch"
    results = run_compare(CompareConfig(**{**RESUMING, "seeds": 1, "methods": ("ppo",)}), out)
    assert list(results["methods"]) == ["ppo"] and not (out / "dataset").exists()
    # settings no finished run used (demonstrations, the warm start) may differ when methods are added
    grown = {**RESUMING, "seeds": 1, "demos": 3, "warm_start": {"target_entropy": 0.0, "value_pretrain_epochs": 1}}
    more = run_compare(CompareConfig(**grown), out)
    assert set(more["methods"]) == {"ppo", "bc", "bc_ppo"}
    assert more["methods"]["ppo"]["heldout"] == results["methods"]["ppo"]["heldout"]  # reused, not rerun
    with pytest.raises(ValueError, match="other settings"):
        run_compare(CompareConfig(**{**RESUMING, "seeds": 1, "demos": 4}), out)
    # the runs' env options are checked as the runs got them: a variant whose defaults changed since
    # (here: as if observe_valve had been off by default) is refused with the flag that resumes it...
    with monkeypatch.context() as m:
        m.setitem(get_task("reach-valve").random_kwargs, "observe_valve", False)
        for record in (True, False):  # ... whether compare.json records them or (older compares) only the runs do
            if not record:
                saved = json.loads((out / "compare.json").read_text())
                del saved["env_options"]
                (out / "compare.json").write_text(json.dumps(saved))
            with pytest.raises(ValueError, match=re.escape("""pass --env-kwargs '{"observe_valve": true}'""")):
                run_compare(CompareConfig(**grown), out)
        again = run_compare(CompareConfig(**{**grown, "env_kwargs": {"observe_valve": True}}), out)
        assert again["methods"] == more["methods"]  # the same runs, resumed
    with pytest.raises(ValueError, match="add bc"):
        CompareConfig(**{**RESUMING, "methods": ("ppo", "bc_ppo")})
    with pytest.raises(ValueError, match="unknown methods"):
        CompareConfig(**{**RESUMING, "methods": ("ppo", "dqn")})
    # every PPO method takes the compare's PPO settings over the preset's; bad ones are refused before any run
    scheduled = CompareConfig(**{**RESUMING, "ppo": {"learning_rate_end": 0.0, "average_last": 0.5}})
    run = compare_mod.ppo_run_config(scheduled, 0, {}, None, {})
    assert run.ppo["learning_rate_end"] == 0.0 and run.ppo["average_last"] == 0.5 and run.ppo["n_steps"] == 64
    for bad, said in (({"average_last": 2.0}, "--ppo-kwargs: --average-last 2.0 is outside"),
                      ({"lr": 0.1}, "--ppo-kwargs: unknown hyper-parameters")):
        with pytest.raises(ValueError, match=said):
            CompareConfig(**{**RESUMING, "ppo": bad})


def _outcomes(summary: dict) -> str:
    """A pipeline's results without what measures the machine (timings), as JSON text: NaN (the
    rollout success rate before any training episode ended) equals NaN there."""
    from bc2rl.policy.evaluation import outcomes

    curves = {k: [{f: v for f, v in row.items() if f != "wall_time"} for row in c] for k, c in summary["curves"].items()}
    return json.dumps({"metrics": {k: outcomes(m) for k, m in summary["metrics"].items()}, "curves": curves},
                      sort_keys=True)


def test_pipeline_end_to_end_runs_its_stages_side_by_side_with_the_sequential_results(tmp_path, monkeypatch,
                                                                                      run_cli):
    """The CLI, in a process on two torch threads, runs BC→PPO and PPO from scratch (each then
    evaluated) and BC's evaluation in two processes on one torch thread each, and says so; running
    every stage one after the other on two threads (as the pipeline did before) gets the same results
    to the bit. (BC for one epoch: cheap on two threads, and BC→PPO then trains with the BC term too;
    one rollout of the default preset's 256 steps, and its update.)"""
    import torch as th

    from bc2rl.experiments.pipeline import run_pipeline

    monkeypatch.undo()  # as `python cli.py pipeline` runs: the real PPO preset and bootstrap, not this module's
    out = tmp_path / "pipe"
    before = th.get_num_threads()
    th.set_num_threads(2)
    try:
        r = run_cli("pipeline", "--task", "reach-valve", "--out", out, "--timesteps", "256", "--demos", "5",
                    "--eval-episodes", "3", "--n-envs", "1", "--bc-epochs", "1", "--workers", "2")
        assert r.returncode == 0, r.stderr[-3000:]
        sequential = run_pipeline("reach-valve", tmp_path / "seq", dataset=out / "dataset", timesteps=256,
                                  eval_episodes=3, n_envs=1, bc_epochs=1, workers=1, progress_bar=False)
    finally:
        th.set_num_threads(before)
    for stage in ("[1/5]", "[2/5]", "[3/5]", "[4/5]", "[5/5]"):
        assert stage in r.stdout
    text = " ".join(r.stdout.split())
    assert ("side by side: [3/5] and [4/5], each then evaluated, and BC's evaluation: 3 jobs on 2 local processes, "
            "1 torch thread each (the networks initialised on 2, as in this process)") in text
    assert all(f"done: {label} (" in text for label in ("BC→PPO", "PPO from scratch", "BC"))
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["metrics"]) == {"bc", "finetune", "ppo"}
    assert "timesteps: 256" in (out / "config.yaml").read_text()  # its settings, for --config to repeat it
    assert summary["parallel"]["processes"] == 2 and summary["parallel"]["init_threads"] == 2
    assert json.loads((out / "finetune" / "config.json").read_text())["warm_start_report"]["bc_term"].startswith("on:")
    assert (out / "curves.png").stat().st_size > 0
    for sub in ("dataset/meta/info.json", "bc/bc_policy.pth", "finetune/ppo.zip", "ppo/ppo.zip"):
        assert (out / sub).exists(), sub
    assert re.search(r"BC→PPO", r.stdout)
    assert sequential["parallel"] is None
    assert _outcomes(sequential) == _outcomes(summary)
    assert (tmp_path / "seq" / "curves.png").read_bytes() == (out / "curves.png").read_bytes()


def test_compare_cli_refuses_bad_options_in_one_line(tmp_path, run_cli):
    for i, (flags, says) in enumerate(((["--methods", "ppo,bc_ppo"], "add bc to --methods"),
                        (["--env-kwargs", '{"observe_vale": false}'], 'unknown env option "observe_vale"'),
                        (["--env-kwargs", "[1]"], "must be a JSON object"),
                        (["--demo-style", "sloppy"], "unknown --demo-style 'sloppy'"),
                        (["--bc-reg-loss", "l1"], "unknown BC term 'l1'"),
                        (["--bc-reg-target", "expert"], "unknown BC term target 'expert'"),
                        (["--actor-lr-scale", "2"], "learning-rate scale must be in (0, 1]"),
                        (["--methods", ","], "--methods names no method"),
                        (["--bc-class-weighting", "focal"], "unknown --bc-class-weighting 'focal'"),
                        (["--ppo-kwargs", "[0.5]"], "--ppo-kwargs must be a JSON object, e.g."))):
        args = ["compare", "--task", "reach-valve", "--out", str(tmp_path / "c"), *flags]
        # the first through cli.py in a process of its own, the rest in this one (the same entry point)
        r = subprocess.run([sys.executable, str(REPO / "cli.py"), *args], capture_output=True, text=True) if i == 0 \
            else run_cli(*args)
        assert r.returncode == 2 and says in r.stderr and r.stderr.strip().count("\n") == 0, r.stderr
        assert not (tmp_path / "c").exists()
