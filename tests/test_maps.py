"""Success maps: cells, files, repeatability and refusals."""

import csv
from pathlib import Path

import pytest

from bc2rl.experiments.maps import Axis, MapError, cell_kwargs, run_map


def _rows(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


def test_a_2x2_map_writes_its_cells_and_repeats(tmp_path, run_cli):
    args = ["map", "expert", "--task", "reach-valve", "--x", "valve_x:-0.06:0.0:2", "--y", "handle_angle:-1.5:0.5:2",
            "--episodes-per-cell", "3", "--workers", "2"]
    r = run_cli(*args, "--out", str(tmp_path / "a"))
    assert r.returncode == 0, r.stderr
    rows = _rows(tmp_path / "a.csv")
    assert [(float(r["valve_x"]), float(r["handle_angle"])) for r in rows] == [(-0.06, -1.5), (-0.06, 0.5), (0.0, -1.5), (0.0, 0.5)]
    assert all(int(r["episodes"]) == 3 and float(r["ci_low"]) <= float(r["success_rate"]) <= float(r["ci_high"]) for r in rows)
    assert (tmp_path / "a.png").stat().st_size > 0
    # the one-process map, and the refusal
    assert run_cli(*args, "--out", str(tmp_path / "b"), "--workers", "1").returncode == 0
    assert (tmp_path / "a.csv").read_text() == (tmp_path / "b.csv").read_text()  # seeded: same cells, same CSV
    again = run_cli(*args, "--out", str(tmp_path / "a"))
    assert again.returncode == 2 and "already exists" in again.stderr


def test_a_one_axis_sweep_is_a_curve_and_pins_the_parameter(tmp_path):
    rows = run_map("expert", "push-valve", {}, [Axis.parse("friction:0.001:0.05:2")], 2, workers=1)
    assert [r["friction"] for r in rows] == [0.001, 0.05] and rows[0]["successes"] >= rows[1]["successes"]
    assert cell_kwargs({"valve_x_range": (-0.02, 0.02)}, {"valve_x": 0.01}) == {"valve_x_range": (0.01, 0.01)}


def test_a_size_sweep_sets_the_valve_size():
    from bc2rl.experiments.maps import training_range

    assert cell_kwargs({}, {"size_scale": 1.2, "handle_radius": 0.01}) == {"valve_scale": 1.2, "handle_radius": 0.01}
    assert training_range("reach-valve", "random", "size_scale") == (1.0, 1.0)
    rows = run_map("expert", "reach-valve", {}, [Axis.parse("size_scale:0.8:1.4:2")], 2, workers=1)
    assert [r["size_scale"] for r in rows] == [0.8, 1.4] and all(r["episodes"] == 2 for r in rows)


@pytest.mark.parametrize("axis,message", [("valve_x:0:1", "PARAM:LO:HI:N"), ("size:0:1:3", "unknown map parameter"),
                                          ("valve_x:a:1:3", "must be numbers"), ("valve_x:1:0:3", "HI above LO")])
def test_bad_axes_are_refused(axis, message, tmp_path, run_cli):
    with pytest.raises(MapError, match=message):
        Axis.parse(axis)
    r = run_cli("map", "expert", "--task", "reach-valve", "--x", axis, "--out", str(tmp_path / "m"))
    assert r.returncode == 2 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "m.csv").exists()


def test_a_trained_policy_maps_in_parallel_processes(expert_dataset, tmp_path, run_cli):
    """A BC policy, its cells in two processes (torch in forked workers would hang: they are spawned)."""
    from bc2rl.bc.trainer import BCConfig, run_bc

    run_bc(expert_dataset("push-valve", 3, variant="random"), "push-valve", tmp_path / "bc", BCConfig(epochs=2, eval_episodes=2))
    r = run_cli("map", str(tmp_path / "bc"), "--x", "valve_z:-0.02:0.02:2", "--episodes-per-cell", "2", "--workers", "2",
                "--out", str(tmp_path / "m"))
    assert r.returncode == 0, r.stderr
    assert [float(row["valve_z"]) for row in _rows(tmp_path / "m.csv")] == [-0.02, 0.02]
