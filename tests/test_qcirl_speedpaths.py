"""Q-CIRL's fused numpy steps (the training hot path) against autograd through the losses' forward:

* ``IQLearnLoss.step_`` on the fixed expert (``fix_expert``: merged items, exits as self-transition
  items, the constant tables precomputed once) equals ``Q_r - lr * grad`` of ``forward`` on the
  unmerged demonstrations, for every divergence / second term / targets / absorbing option;
* ``ConstraintQLoss.step_`` (two bincounts and table arithmetic) equals ``Q_Psi - lr * grad``;
* ``QCIRLCritic.update`` and ``policy_q`` in the trainer equal the same reference updates and
  ``Q_r - xi^T Q_Psi``.
"""

import pytest
import torch
from tensordict import TensorDict

from cirl_rl.app.experiment import make_expert, sample_demonstrations
from cirl_rl.app.registry import make_trainer
from cirl_rl.core.config import load_config
from cirl_rl.model.estimation import first_episode_mask
from cirl_rl.model.modules import TabularCostQ, TabularSoftQ
from cirl_rl.tabular.collectors import TabularCollector
from cirl_rl.tabular.objectives import ConstraintQLoss, IQLearnLoss

LR = 0.7


def _demos(cmdp, R, seed, n=40, T=25):
    """Whole expert first episodes (masked), from a random stochastic policy per run."""
    gen = torch.Generator().manual_seed(seed)
    S, A = cmdp.n_states, cmdp.n_actions
    pE = torch.softmax(2 * torch.randn(R, S, A, generator=gen), -1)
    demos = next(iter(TabularCollector(cmdp, pE, [R, n], frames_per_batch=T, max_steps=T, seed=seed)))
    demos.set("mask", first_episode_mask(demos))
    return demos


def _policy_batch(cmdp, R, seed):
    col = iter(TabularCollector(cmdp, torch.full((R, cmdp.n_states, cmdp.n_actions), 1.0 / cmdp.n_actions),
                                [R, 6], frames_per_batch=8, max_steps=20, seed=seed))
    next(col)
    return next(col)


def _tables(R, S, A, seed, dtype=torch.float64):
    gen = torch.Generator().manual_seed(seed)
    q = torch.randn(R, S, A, generator=gen, dtype=dtype)
    log_pi = torch.log_softmax(torch.randn(R, S, A, generator=gen, dtype=dtype), -1)
    return q, log_pi


def _iq(cmdp, Q, log_pi, **kw):
    q = TabularSoftQ(Q.shape[0], cmdp.n_states, cmdp.n_actions, dtype=Q.dtype)
    q.Q.data.copy_(Q)
    loss = IQLearnLoss(q, lambda: log_pi, 0.3, alpha=0.7, terminal=cmdp.terminal, **kw).make_value_estimator(gamma=0.8)
    return q, loss


def _autograd_step(q, loss, td, lr=LR):
    """``Q - lr * d loss_qvalue / d Q`` through ``forward`` (autograd); Q itself is left as it was."""
    q0 = q.Q.detach().clone()
    q.Q.grad = None
    loss(td)["loss_qvalue"].backward()
    out = q0 - lr * q.Q.grad
    q.Q.grad = None
    return out


@pytest.mark.parametrize("absorbing", ["self_loop", "zero"])
@pytest.mark.parametrize("use_targets", [True, False])
@pytest.mark.parametrize("second_term", ["value_expert", "v0", "v0_nu0", "value", "mixture"])
@pytest.mark.parametrize("divergence", ["chi2", "plain"])
def test_iq_fixed_expert_step_equals_autograd(tiny_cmdp, divergence, second_term, use_targets, absorbing):
    R, S, A = 3, tiny_cmdp.n_states, tiny_cmdp.n_actions
    demos = _demos(tiny_cmdp, R, 5)
    Q, log_pi = _tables(R, S, A, 1)
    kw = {"second_term": second_term}
    if second_term == "v0_nu0":
        kw = {"second_term": "v0", "nu0": torch.softmax(torch.arange(S, dtype=torch.float64), 0)}
    elif second_term == "mixture":
        kw = {"second_term": "value_expert", "mixture": True}
    q, loss = _iq(tiny_cmdp, Q, log_pi, divergence=divergence, use_targets=use_targets, absorbing=absorbing, **kw)
    extra = {"policy": _policy_batch(tiny_cmdp, R, 2)} if loss.needs_policy_batch else {}
    expected = _autograd_step(q, loss, TensorDict({"expert": demos, **extra}, batch_size=[R]))
    loss.fix_expert(demos)
    fixed_in = TensorDict(extra, batch_size=[R])
    # merging the demonstrations' identical transitions leaves the loss unchanged
    torch.testing.assert_close(loss(fixed_in)["loss_qvalue"],
                               loss(TensorDict({"expert": demos, **extra}, batch_size=[R]))["loss_qvalue"])
    fast = loss._fixed_grad(None, None) is not None
    assert fast == (not loss.needs_policy_batch)  # the fused plan serves every option without a policy batch
    loss.step_(None if not extra else fixed_in, LR)
    torch.testing.assert_close(q.Q.detach(), expected, rtol=1e-10, atol=1e-12)
    assert (q.Q.grad is None) == fast  # the fused step does not go through Q.grad


def test_iq_fixed_expert_step_float32_and_repeated(tiny_cmdp):
    """float32 tables (the training dtype), several steps with pi re-read each time; and an "expert"
    entry in the input overrides the fixed expert (the generic path)."""
    R, S, A = 2, tiny_cmdp.n_states, tiny_cmdp.n_actions
    demos = _demos(tiny_cmdp, R, 7)
    Q, log_pi = _tables(R, S, A, 3, dtype=torch.float32)
    q, loss = _iq(tiny_cmdp, Q, log_pi)
    q_ref, ref = _iq(tiny_cmdp, Q, log_pi)
    loss.fix_expert(demos)
    td = TensorDict({"expert": demos}, batch_size=[R])
    for _ in range(5):
        expected = _autograd_step(q_ref, ref, td)
        loss.step_(None, LR)
        q_ref.Q.data.copy_(expected)
        log_pi.copy_(torch.log_softmax(q.Q.detach() / 0.3, -1))
        torch.testing.assert_close(q.Q.detach(), expected)
    assert q.Q.dtype == torch.float32
    other = _demos(tiny_cmdp, R, 11)
    expected = _autograd_step(q_ref, ref, TensorDict({"expert": other}, batch_size=[R]))
    loss.step_(TensorDict({"expert": other}, batch_size=[R]), LR)
    torch.testing.assert_close(q.Q.detach(), expected)


def test_iq_fix_expert_release_and_refix(tiny_cmdp):
    """fix_expert(None) drops the plan; fixing another set rebuilds it."""
    R, S, A = 2, tiny_cmdp.n_states, tiny_cmdp.n_actions
    Q, log_pi = _tables(R, S, A, 4)
    q, loss = _iq(tiny_cmdp, Q, log_pi)
    loss.fix_expert(_demos(tiny_cmdp, R, 1))
    assert loss._fixed_grad(None, None) is not None
    loss.fix_expert(None)
    assert loss._fixed_grad(None, None) is None
    with pytest.raises(ValueError, match="fix_expert"):
        loss.step_(None, LR)
    second = _demos(tiny_cmdp, R, 2)
    expected = _autograd_step(q, loss, TensorDict({"expert": second}, batch_size=[R]))
    loss.fix_expert(second).step_(None, LR)
    torch.testing.assert_close(q.Q.detach(), expected, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("mask", [False, True])
@pytest.mark.parametrize("normalise", ["batch", "visits"])
@pytest.mark.parametrize("declared", [True, False])
@pytest.mark.parametrize("K", [1, 2])
def test_constraint_q_step_equals_autograd(tiny_cmdp, K, declared, normalise, mask):
    R, S, A = 3, tiny_cmdp.n_states, tiny_cmdp.n_actions
    gen = torch.Generator().manual_seed(4)
    Psi = tiny_cmdp.Psi if K == 1 else torch.cat([tiny_cmdp.Psi, torch.rand(S, A, 1, generator=gen,
                                                                             dtype=torch.float64)], -1)
    q = TabularCostQ(R, S, A, K, dtype=torch.float64)
    q.Q.data.normal_(generator=gen)
    log_pi = torch.log_softmax(torch.randn(R, S, A, generator=gen, dtype=torch.float64), -1)
    loss = ConstraintQLoss(q, lambda: log_pi, Psi, normalise=normalise,
                           terminal=tiny_cmdp.terminal if declared else None).make_value_estimator(gamma=0.8)
    td = next(iter(TabularCollector(tiny_cmdp, log_pi.exp(), [R, 10], frames_per_batch=12, max_steps=12, seed=3)))
    if mask:
        td.set("mask", first_episode_mask(td))
    expected = _autograd_step(q, loss, td)
    loss.step_(td, LR)
    torch.testing.assert_close(q.Q.detach(), expected, rtol=1e-10, atol=1e-12)
    # grad_ (the same arithmetic, into Q.grad) returns the items' TD errors
    q.Q.data.copy_(expected)
    err = loss.grad_(td)
    _, y, _ = loss.targets(td)
    s, a = td.get("observation").reshape(R, -1), td.get("action").reshape(R, -1)
    torch.testing.assert_close(err, q.Q.detach().reshape(R, S * A, K).gather(
        1, (s * A + a).unsqueeze(-1).expand(-1, -1, K)) - y)


def test_constraint_q_step_float32(tiny_cmdp):
    R, S, A = 2, tiny_cmdp.n_states, tiny_cmdp.n_actions
    q = TabularCostQ(R, S, A, 1)
    q.Q.data.normal_(generator=torch.Generator().manual_seed(0))
    log_pi = torch.log_softmax(torch.randn(R, S, A, generator=torch.Generator().manual_seed(1)), -1)
    loss = ConstraintQLoss(q, lambda: log_pi, tiny_cmdp.Psi.float(), normalise="visits",
                           terminal=tiny_cmdp.terminal).make_value_estimator(gamma=0.8)
    td = next(iter(TabularCollector(tiny_cmdp, log_pi.exp(), [R, 24], frames_per_batch=10, max_steps=100, seed=5,
                                    minimal=True)))
    expected = _autograd_step(q, loss, td)
    loss.step_(td, LR)
    assert q.Q.dtype == torch.float32
    torch.testing.assert_close(q.Q.detach(), expected)


# ---------------------------------------------------------------- the critic in the trainer
QUIET = ["hooks.tensorboard=false", "hooks.progress=false", "hooks.checkpoint_every=0", "hooks.eval_every=1000000"]


@pytest.fixture(scope="module")
def q_trainer(tiny_cmdp, tmp_path_factory):
    expert = make_expert(tiny_cmdp, beta=0.1)
    demos = sample_demonstrations(tiny_cmdp, expert.pi, 300, horizon=40, seed=0, runs=2)
    cfg = load_config("q_cirl_implicit", ["runs=2", "world=tiny", "dtype=float64"] + QUIET)
    return make_trainer(cfg, tiny_cmdp, expert, demos, tmp_path_factory.mktemp("q"))


def test_qcirl_update_and_policy_q_equal_the_reference(q_trainer):
    """Ten trainer iterations; at each, the critic's fused update equals the autograd steps of both
    losses (Q_Psi on the policy batch with its exploring envs, Q_r on all demonstrations), and
    policy_q equals Q_r - xi^T Q_Psi (eq. (2.24))."""
    tr = q_trainer
    c = tr.critic
    demos = tr.expert_data.demos  # all demonstrations, as fixed in the loss
    assert c.full_expert and c.constraint_q is not None and not c.iq.needs_policy_batch
    R = tr.R
    for _ in range(10):
        tr.step()
        batch = tr.collector.next()
        q_psi = _autograd_step(c.cost_q, c.constraint_q, batch, c.eta["eta_qc"])
        q_r = _autograd_step(c.qvalue, c.iq, TensorDict({"expert": demos}, batch_size=[R]), c.eta["eta_q"])
        xi = c.constraint.xi.detach()
        c.update(batch, None)
        torch.testing.assert_close(c.cost_q.Q.detach(), q_psi, rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(c.qvalue.Q.detach(), q_r, rtol=1e-10, atol=1e-12)
        pq = c.policy_q()
        assert torch.equal(pq, c.cost_q.combined(c.qvalue.Q.detach(), xi))
        assert pq.data_ptr() not in (c.qvalue.Q.data_ptr(), c.cost_q.Q.data_ptr())  # a new tensor
