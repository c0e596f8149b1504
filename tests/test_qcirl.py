"""Q-CIRL (Algorithm 3) in the one loop: it learns a tiny world with a known answer, swaps in from the config,
its state-only variant's reward ignores the action, and its pieces are the loop's shared ones."""

import numpy as np
import pytest
import torch
from learning_checks import assert_margins, q_cirl_tiny
from tensordict import TensorDict
from test_trainer import _trainer

from cirl_rl.core.config import ConfigError


def test_q_cirl_learns_tiny_world():
    """Q-CIRL's learning check (``learning_checks.q_cirl_tiny``): the expert's occupancy, its constraint kept, xi
    learned, the recovered reward makes the expert optimal; seeds 0-9 in ``bench/bench_seeds.py``."""
    assert_margins(q_cirl_tiny(0))


def test_loss_q_swaps_between_soft_td_and_iq_learn(tiny_setup, tmp_path):
    from cirl_rl.tabular.critics import TDCritic
    from cirl_rl.tabular.objectives import IQLearnLoss, SoftQLoss
    from cirl_rl.tabular.qcirl import QCIRLCritic

    sg = _trainer(tiny_setup, "sgda_cirl", ["max_iter=1"], tmp_path)
    assert isinstance(sg.critic, TDCritic) and isinstance(sg.critic.loss, SoftQLoss) and sg.reward is not None
    q = _trainer(tiny_setup, "sgda_cirl", ["max_iter=1", "algorithm=q", "loss.q=iq_learn", "dual.reward=none",
                                          "loss.constraint_q=td", "loss.q_kwargs.alpha=0.5"], tmp_path)
    assert isinstance(q.critic, QCIRLCritic) and isinstance(q.critic.iq, IQLearnLoss) and q.reward is None
    assert q.critic.iq.alpha == 0.5
    q.step()  # one Algorithm 3 iteration through the same loop
    assert q.critic.qvalue.Q.detach().abs().sum() > 0
    with pytest.raises(ConfigError, match="dual.reward"):
        _trainer(tiny_setup, "q_cirl_implicit", ["dual.reward=projected_gradient"], tmp_path)
    with pytest.raises(ConfigError, match=r"loss.q_kwargs.alpah.*did you mean 'loss.q_kwargs.alpha'"):
        _trainer(tiny_setup, "q_cirl_implicit", ["loss.q_kwargs.alpah=1"], tmp_path)
    with pytest.raises(ConfigError, match="loss.q_kwargs"):
        _trainer(tiny_setup, "q_cirl_implicit", ["loss.q_kwargs.second_term=v1"], tmp_path)


def test_state_only_variant_reward_ignores_the_action(tiny_setup, tmp_path):
    tr = _trainer(tiny_setup, "q_cirl_state_only", ["max_iter=300", "hooks.eval_every=100"], tmp_path).run()
    r = tr.output_reward()
    assert r.abs().sum() > 0  # it learned something
    torch.testing.assert_close(r, r[..., :1].expand_as(r), rtol=0, atol=0)
    assert tr.reward_is_state_only


def test_fixed_expert_expectations_equal_the_full_batch(tiny_setup):
    """IQLearnLoss.fix_expert merges identical transitions once: the same loss and gradient as feeding
    every demonstration each iteration."""
    from cirl_rl.model.modules import TabularSoftQ
    from cirl_rl.tabular.objectives import IQLearnLoss

    cmdp, expert, demos = tiny_setup
    R, S, A = 2, cmdp.n_states, cmdp.n_actions
    q = TabularSoftQ(R, S, A, dtype=torch.float64)
    q.Q.data.normal_(generator=torch.Generator().manual_seed(0))
    lp = torch.log_softmax(torch.randn(R, S, A, generator=torch.Generator().manual_seed(1), dtype=torch.float64), -1)
    for opts in ({}, {"second_term": "v0"}, {"absorbing": "zero"}, {"use_targets": False}):
        loss = IQLearnLoss(q, lambda: lp, 0.1, terminal=cmdp.terminal, **opts).make_value_estimator(gamma=cmdp.gamma)
        full = TensorDict({"expert": demos}, batch_size=[R])
        out_full = loss(full)["loss_qvalue"]
        loss.grad_(full)
        g_full = q.Q.grad.clone()
        loss.fix_expert(demos)
        empty = TensorDict({}, batch_size=[R])
        torch.testing.assert_close(loss(empty)["loss_qvalue"], out_full)
        loss.grad_(empty)
        torch.testing.assert_close(q.Q.grad, g_full)
        n_fixed = loss._fixed_expert[1]["sa"].shape[1]
        assert n_fixed < demos["mask"].sum() / R / 10  # merged: far fewer items than transitions
        loss.fix_expert(None)


def test_the_learned_reward_can_be_written_into_the_batch_for_a_stock_torchrl_loss(tiny_setup, tmp_path):
    """collector.write_reward puts r_w - xi^T psi into ("next", "reward"); TorchRL's TD(0) estimator reads it."""
    from torchrl.objectives.value import TD0Estimator

    tr = _trainer(tiny_setup, "sgda_cirl", ["max_iter=5", "collector.write_reward=true"], tmp_path)
    for _ in range(4):
        tr.step()
    table = tr.parts.state.shaped_reward().detach().clone()  # the reward the next step relabels with
    tr.step()
    batch = tr.last_batch
    s, a = batch["observation"], batch["action"]
    R = table.shape[0]
    want = torch.stack([table[r][s[r], a[r]] for r in range(R)])
    # a step into an exit also carries the exit's discounted tail (absorbing exits, eq. (3.1))
    g = tr.cmdp.gamma
    s2, term = batch["next", "observation"], batch["next", "terminated"].squeeze(-1)
    tail = torch.stack([table[r].max(-1).values[s2[r]] for r in range(R)]) * g / (1 - g)
    assert term.any()
    want = torch.where(term, want + tail, want)
    assert batch["next", "reward"].shape == (*s.shape, 1)
    assert not torch.allclose(want, torch.zeros_like(want))
    torch.testing.assert_close(batch["next", "reward"], want.unsqueeze(-1).to(batch["next", "reward"].dtype))
    # a stock TorchRL value estimator consumes the relabelled batch: TD(0) advantages r + gamma V(s') - V(s)
    Q = tr.critic.qvalue.Q.detach()
    td = batch.clone()
    for sub in (td, td.get("next")):
        obs = sub["observation"]
        sub.set("state_value", torch.stack([Q[r].max(-1).values[obs[r]] for r in range(R)]).unsqueeze(-1))
    adv = TD0Estimator(gamma=tr.cmdp.gamma, value_network=None)(td)["advantage"]
    done = td["next", "done"].to(adv.dtype)
    want_adv = td["next", "reward"] + tr.cmdp.gamma * (1 - done) * td["next", "state_value"] - td["state_value"]
    torch.testing.assert_close(adv, want_adv)


def test_a_third_learner_from_stock_torchrl_parts(tiny_setup, tmp_path):
    """docs/extending.md's worked example: loss.q=dqn is TorchRL's DQNLoss over the tabular Q, on the reward the
    loop writes into the batch; the same trainer, dual steps and estimator learn the tiny world."""
    from torchrl.objectives import DQNLoss

    from cirl_rl.tabular.stock_critic import StockLossCritic

    with pytest.raises(ConfigError, match="collector.write_reward"):
        _trainer(tiny_setup, "sgda_cirl", ["loss.q=dqn"], tmp_path)
    tr = _trainer(tiny_setup, "sgda_cirl", ["max_iter=3000", "hooks.eval_every=1000", "loss.q=dqn",
                                            "collector.write_reward=true", "optim.eta_q=5"], tmp_path).run()
    assert isinstance(tr.critic, StockLossCritic) and isinstance(tr.critic.loss, DQNLoss)
    l1 = tr.history["occupancy_l1"][-1]
    assert (l1 < 0.15).all(), l1  # uniform: > 0.5
    assert (tr.history["constraint_violation"][-1] < 5e-3).all()


def test_q_cirl_checkpoint_resumes_bit_identically(tiny_setup, tmp_path):
    ov = ["max_iter=60", "hooks.eval_every=30"]
    full = _trainer(tiny_setup, "q_cirl_implicit", ov, tmp_path / "a").run()
    half = _trainer(tiny_setup, "q_cirl_implicit", ["max_iter=30", "hooks.eval_every=30"], tmp_path / "b").run()
    resumed = _trainer(tiny_setup, "q_cirl_implicit", ov, tmp_path / "c")
    resumed.load_state_dict(half.state_dict())
    resumed.run()
    for a, b in ((full.critic.qvalue.Q, resumed.critic.qvalue.Q), (full.critic.cost_q.Q, resumed.critic.cost_q.Q),
                 (full.policy.log_probs, resumed.policy.log_probs), (full.constraint.xi, resumed.constraint.xi)):
        assert torch.equal(a.detach(), b.detach())
    np.testing.assert_array_equal(np.stack(full.history["occupancy_l1"]), np.stack(resumed.history["occupancy_l1"]))


def test_time_to_accuracy_is_the_first_evaluation_after_which_a_run_stays_below():
    from cirl_rl.core.hooks import time_to_accuracy

    steps = np.array([0, 10, 20, 30, 40])
    values = np.array([[1.0, 1.0, 1.0], [0.1, 0.1, 1.0], [0.3, 0.1, 1.0], [0.1, 0.1, 0.1], [0.1, 0.05, 0.5]])
    got = time_to_accuracy(values, steps, 0.2)
    assert got[0] == 30 and got[1] == 10 and np.isnan(got[2])  # run 0 came back above; run 2 ends above


def test_summary_reports_the_zero_reward_ceiling_and_time_to_accuracy(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    out = tmp_path / "q"
    subprocess.run([sys.executable, str(root / "recipes" / "q_cirl.py"), "runs=2", "max_iter=2000", "hooks.eval_every=250",
                    "hooks.progress=false", "hooks.tensorboard=false", "output.figures=false", f"output.dir={out}"],
                   check=True, cwd=root, capture_output=True)
    s = json.loads((out / "summary.json").read_text())
    assert s["algorithm"] == "Q-CIRL"
    assert abs(s["reward_distance_zero_reward"]["value"] - 1.3744) < 1e-3  # the 6x6 world's all-zero reward, r[S]
    assert abs(s["reward_distance_state_action"]["zero_reward"] - 2.7487) < 1e-3  # and over (s, a)
    # the default's reward is of the state alone (a reward head on state features): scored as a state vector
    assert s["reward_distance_state_vector"]["mean"] == s["reward_distance"]["mean"]
    t = s["iterations_to_occupancy_l1"]
    assert t["target"] == 0.058 and t["runs_reached"] == 2 and all(x is not None and x <= 2000 for x in t["per_run"])
    # the shaping-invariant distance beside it, with what its values mean on this world
    e = s["epic"]
    assert 0.6 < e["random_reward"] < 0.8 and e["true_reward_shaped"] < 1e-6 and 0 <= e["mean"] <= 1
    assert s["iterations_to_epic"]["target"] == 0.05 and "epic" in s["iterations_to_accuracy"]["rule"].lower()
    assert s["iterations_to_reward_distance"]["target"] == 0.4048                   # the thesis's, state vector


def test_time_to_accuracy_is_stated_in_the_space_of_the_distance(tiny_setup, tmp_path):
    """A state-only reward is scored as a state vector: its reward-distance target is the thesis's state-vector
    value (SGDA-CIRL's 0.4048), not Q-CIRL's (s, a) value 2.687 it would pass at once."""
    from cirl_rl.app.experiment import summarise

    tr = _trainer(tiny_setup, "q_cirl", ["config=q_cirl_state_only", "max_iter=20", "hooks.eval_every=10"],
                  tmp_path).run()
    assert tr.reward_is_state_only
    assert summarise(tr)["iterations_to_reward_distance"]["target"] == 0.4048


@pytest.mark.parametrize("config, argv, key", [
    ("q_cirl_implicit", ["loss.q_kwargs.alpah=1"], "loss.q_kwargs.alpha"),
    ("sgda_cirl", ["loss.q=dqn"], "collector.write_reward"),
    ("sgda_cirl", ["optim.eta_pi=50"], "optim.eta_pi"),
    ("q_cirl_implicit", ["loss.q=soft_td", "dual.reward=projected_gradient"], "loss.q_kwargs.divergence"),
    ("q_cirl", ["config=q_cirl_state_only", "dual.reward_kwargs.divergnce=plain"], "dual.reward_kwargs.divergence"),
    ("sgda_cirl", ["dual.constraint=pid", "dual.constraint_kwargs.kpp=1"], "dual.constraint_kwargs.kp"),
    ("sgda_cirl", ["dual.reward=pid", "dual.reward_kwargs.kd=x"], "dual.reward_kwargs.kd"),
])
def test_piece_errors_answer_before_the_lp_and_the_expert(config, argv, key, capsys):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "recipes"))
    from sgda_cirl import main

    from cirl_rl.app.experiment import run_cli

    with pytest.raises(SystemExit) as e:
        run_cli(lambda a: main(a, default_config=config), argv)
    assert e.value.code == 2
    out, err = capsys.readouterr()
    assert key in err and "Traceback" not in err
    assert "LP sanity check" not in out  # nothing was solved or sampled before the error
