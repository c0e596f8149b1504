"""The recipes end to end on a tiny world: every output the guide promises is written and readable."""

import json
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "recipes"))


@pytest.fixture()
def tiny_file(tmp_path, tiny_world):
    p = tmp_path / "tiny.json"
    p.write_text(json.dumps(tiny_world.to_dict()))
    return p


@pytest.mark.parametrize("config", ["sgda_cirl", "gda_cirl"])
def test_recipe_writes_every_output(config, tiny_file, tmp_path):
    from sgda_cirl import main
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = tmp_path / "out"
    summary = main([f"world={tiny_file}", "runs=2", "max_iter=400", "hooks.eval_every=100", "hooks.log_every=100",
                    "expert.n_trajectories=300", "expert.horizon=40", f"output.dir={out}", "hooks.progress=false"],
                   default_config=config)
    for f in ("config.yaml", "checkpoint.pt", "summary.json", "reward_policy.png", "training_curves.png"):
        assert (out / f).stat().st_size > 0, f
    s = json.loads((out / "summary.json").read_text())
    assert s == json.loads(json.dumps(summary))
    for k in ("reward_gap", "occupancy_l1_exact_expert", "occupancy_l1_empirical_expert", "reward_distance",
              "constraint_violation", "iterations_to_convergence_pm5", "best_response_occupancy_l1",
              "iterations_to_convergence_pm5_empirical_expert"):
        assert len(s[k]["per_run"]) == 2 and "mean" in s[k] and "std" in s[k]
    assert s["reward_distance"]["measured_over"].startswith("state vector")
    assert s["time_per_iteration_s"]["per_run"] > 0
    ev = EventAccumulator(str(next((out / "tensorboard").glob("events.*")))).Reload()
    tags = ev.Tags()["scalars"]
    for tag in ("metrics/occupancy_l1", "metrics/w_norm", "metrics/xi", "metrics/reward_distance",
                "charts/iterations_per_second"):
        assert tag in tags, tag
    if config == "sgda_cirl":
        assert "losses/loss_qvalue" in tags and "train/grad_w_norm" in tags
    assert len(ev.Scalars("metrics/occupancy_l1")) == 4
    ck = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ck["config"]["world"] == str(tiny_file) and ck["state"]["iteration"] == 400


def test_recipe_resumes_a_checkpoint_bit_identically(tiny_file, tmp_path):
    from sgda_cirl import main

    from cirl_rl.core.config import ConfigError

    common = [f"world={tiny_file}", "runs=2", "hooks.eval_every=50", "expert.n_trajectories=200", "expert.horizon=40",
              "hooks.progress=false", "hooks.tensorboard=false", "output.figures=false"]
    main(common + ["max_iter=200", f"output.dir={tmp_path / 'full'}"])
    main(common + ["max_iter=100", f"output.dir={tmp_path / 'half'}"])
    half = tmp_path / "half" / "checkpoint.pt"
    main(common + ["max_iter=200", f"resume={half}", f"output.dir={tmp_path / 'resumed'}"])
    a = torch.load(tmp_path / "full" / "checkpoint.pt", weights_only=True)["state"]
    b = torch.load(tmp_path / "resumed" / "checkpoint.pt", weights_only=True)["state"]
    for k in ("Q", "policy_log_probs", "w", "xi", "policy_avg_probs", "w_avg"):
        assert torch.equal(a[k], b[k]), k
    assert torch.equal(a["history"]["occupancy_l1"], b["history"]["occupancy_l1"])
    with pytest.raises(ConfigError, match=r"another config \(optim.eta_w"):
        main(common + ["max_iter=200", "optim.eta_w=0.1", f"resume={half}", f"output.dir={tmp_path / 'x'}"])
    with pytest.raises(ConfigError, match="past max_iter"):
        main(common + ["max_iter=50", f"resume={half}", f"output.dir={tmp_path / 'y'}"])
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ConfigError, match="resume"):
        main(common + ["max_iter=200", f"resume={bad}", f"output.dir={tmp_path / 'z'}"])


def test_make_expert_recipe(tmp_path):
    from make_expert import main

    from cirl_rl.model.demos import load_demonstrations
    from cirl_rl.model.world import load_world

    out = main(["n=50", "horizon=30", f"out={tmp_path / 'e'}"])
    d = load_demonstrations(out / "demos.pt", load_world(ROOT / "envs" / "gridworld_6x6.json"))
    assert d.td.batch_size == torch.Size([50, 30]) and "pi" in d.expert
    assert (out / "expert.png").stat().st_size > 0
    meta = json.loads((out / "expert.json").read_text())
    assert meta["expected_costs"][0] <= meta["b"][0] + 1e-6
