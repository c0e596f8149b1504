"""The one command: a checkpoint's policy rolled out on the simulated Jetbot in the lab maze."""

import importlib.util
import json
from pathlib import Path

import pytest

from cirl_rl.model.demos import load_demonstrations

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def recipe():
    spec = importlib.util.spec_from_file_location("robot_rollout", ROOT / "recipes" / "robot_rollout.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_rollout_recipe_writes_trajectory_figure_and_summary(recipe, expert_file, world, tmp_path, greedy_path,
                                                             expert_pi, capsys):
    out = tmp_path / "run"
    rc = recipe.main(["--checkpoint", str(expert_file), "--world", str(ROOT / "envs" / "lab_maze.json"),
                      "--start", "7", "8", "--out", str(out)])
    assert rc == 0
    assert "exit after 13 steps" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["bag", "config.json", "path.png", "summary.json",
                                                     "trajectory.pt"]
    s = json.loads((out / "summary.json").read_text())
    assert s["outcome"] == "exit" and s["steps"] == 13
    assert s["model"] == "lab" and s["max_travel_after_stop_m"] == 0.0 and s["entered_constrained_cells"] == []
    assert s["bag"]["counts"]["goal"] == 13 and (out / "bag" / "metadata.yaml").exists()
    d = load_demonstrations(out / "trajectory.pt", world)
    assert d.td["observation"][0].tolist() + [int(d.td["next", "observation"][0, -1])] == \
        greedy_path(world, expert_pi, (7, 8))
    assert (out / "path.png").read_bytes()[:4] == b"\x89PNG"
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["rollout"]["mode"] == "mpc" and cfg["options"]["start"] == [7, 8]


def test_rollout_recipe_with_faults_and_wheels(recipe, expert_file, tmp_path):
    out = tmp_path / "run"
    rc = recipe.main(["--checkpoint", str(expert_file), "--start", "13", "15", "--out", str(out), "--mode", "wheels",
                      "--drop", "0.2", "--jitter", "0.1", "--sample", "--seed", "3"])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["outcome"] in ("exit", "stopped", "step_limit") and s["pose_messages"]["dropped"] > 0


def test_rollout_recipe_refuses_bad_input_with_one_sentence(recipe, expert_file, tmp_path, capsys):
    rc = recipe.main(["--checkpoint", str(expert_file), "--world", str(ROOT / "envs" / "gridworld_6x6.json"),
                      "--start", "1", "1", "--out", str(tmp_path / "a")])
    err = capsys.readouterr().err
    assert rc == 2 and "trained in world" in err and "gridworld_6x6" in err
    rc = recipe.main(["--checkpoint", str(expert_file), "--start", "40", "1", "--out", str(tmp_path / "b")])
    assert rc == 2 and "outside the 16x31 grid" in capsys.readouterr().err
    rc = recipe.main(["--checkpoint", str(tmp_path / "missing.pt"), "--start", "1", "1", "--out", str(tmp_path / "c")])
    assert rc == 2 and "no such" in capsys.readouterr().err


def test_recipe_summary_reports_the_travel_after_a_stop(recipe, expert_file, tmp_path):
    """A stale-pose stop mid-move on the lab model: the summary says how far the robot went after it."""
    out = tmp_path / "faulty"
    rc = recipe.main(["--checkpoint", str(expert_file), "--start", "7", "8", "--out", str(out), "--drop", "0.45",
                      "--jitter", "0.1", "--seed", "3", "--max-pose-age", "0.25", "--no-bag"])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["outcome"] == "stopped" and s["stop"]["reason"] == "stale_pose", s["stop"]
    assert 0.0 <= s["max_travel_after_stop_m"] <= 0.05 and s["entered_constrained_cells"] == []
    assert "bag" not in {p.name for p in out.iterdir()}
