"""Q-CIRL's losses: IQ-Learn on Q_r (eq. (2.25)-(2.28)), TD on Q_Psi (eq. (2.29)-(2.31)), and the
recovered reward (eq. (2.23)): hand-computed values, closed-form gradients against autograd, fixed
points against linear solves, and a small learning check."""

import math

import pytest
import torch
from learning_checks import IQ_VARIANTS, assert_margins, iq_learn_imitates
from tensordict import TensorDict

from cirl_rl.model import exact
from cirl_rl.model.estimation import first_episode_mask
from cirl_rl.model.modules import TabularCostQ, TabularSoftQ
from cirl_rl.tabular.collectors import TabularCollector
from cirl_rl.tabular.objectives import ConstraintQLoss, IQLearnLoss, recovered_reward

# ---------------------------------------------------------------- a two-state MDP, by hand
# state 0: ordinary; state 1: absorbing exit. A = 2, gamma = 1/2, beta = 1/2, pi uniform.
G, BETA, ALPHA = 0.5, 0.5, 0.5
Q2 = torch.tensor([[[1.0, 2.0], [3.0, 5.0]]], dtype=torch.float64)
LOG_PI2 = torch.full((1, 2, 2), math.log(0.5), dtype=torch.float64)
V0 = 1.5 + BETA * math.log(2)   # mean Q(0, .) + beta log 2
V1 = 4.0 + BETA * math.log(2)


def _steps(rows, mask=None):
    """``[1, 1, T]`` batch from ``(s, a, s', terminated, step_count)`` tuples."""
    s, a, s2, d, t = (torch.tensor([[list(col)]]) for col in zip(*rows))
    td = TensorDict({"observation": s, "action": a, ("next", "observation"): s2,
                     ("next", "terminated"): d.bool().unsqueeze(-1), "step_count": t.unsqueeze(-1)},
                    batch_size=[1, 1, len(rows)])
    if mask is not None:
        td.set("mask", torch.tensor([[mask]]))
    return td


# expert: 0 -a1-> 0 -a0-> exit (terminated at t = 1), then one padding step (masked, step_count 0)
EXPERT2 = _steps([(0, 1, 0, 0, 0), (0, 0, 1, 1, 1), (1, 0, 1, 0, 0)], mask=[True, True, False])
# policy stream: the tail of an episode (t = 3, enters the exit) and the start of the next
POLICY2 = _steps([(0, 1, 1, 1, 3), (0, 0, 0, 0, 0)])


def _hand_loss(divergence, second_term, mixture, absorbing, nu0=None):
    """The loss of eq. (2.25)-(2.27) on EXPERT2/POLICY2, term by term."""
    q = Q2[0].tolist()
    loop = absorbing == "self_loop"
    V1_next = V1 if loop else 0.0       # V(s') after entering the exit
    # expert: one episode, weights (1 - g) g^t; exit mass g^2 = 1/4 spread over the 2 actions
    x_e = [q[0][1] - G * V0, q[0][0] - G * V1_next]
    w_e = [0.5, 0.25]
    x_exit = [q[1][0] - G * V1, q[1][1] - G * V1]
    m_e = 0.25 if loop else 0.0
    # policy: raw weights (1 - g) g^3 = 1/16 and (1 - g) = 1/2, exit mass g^4 = 1/16; self-normalised
    Z = 0.5 + 1 / 16 + (1 / 16 if loop else 0.0)
    x_p = [q[0][1] - G * V1_next, q[0][0] - G * V0]
    w_p = [1 / 16 / Z, 0.5 / Z]
    m_p = (1 / 16) / Z if loop else 0.0
    lin = w_e[0] * x_e[0] + w_e[1] * x_e[1] + m_e / 2 * (x_exit[0] + x_exit[1])
    sq_e = w_e[0] * x_e[0] ** 2 + w_e[1] * x_e[1] ** 2 + m_e / 2 * (x_exit[0] ** 2 + x_exit[1] ** 2)
    sq_p = w_p[0] * x_p[0] ** 2 + w_p[1] * x_p[1] ** 2 + m_p / 2 * (x_exit[0] ** 2 + x_exit[1] ** 2)
    pen = 0.0
    if divergence == "chi2":
        pen = ((sq_e + sq_p) / 2 if mixture else sq_e) / (4 * ALPHA)
    val_e = w_e[0] * (V0 - G * V0) + w_e[1] * (V0 - G * V1_next) + m_e * (1 - G) * V1
    val_p = w_p[0] * (V0 - G * V1_next) + w_p[1] * (V0 - G * V0) + m_p * (1 - G) * V1
    if second_term == "value_expert":
        second = val_e
    elif second_term == "value":
        second = (val_e + val_p) / 2
    else:
        second = (1 - G) * (V0 if nu0 is None else nu0[0] * V0 + nu0[1] * V1)
    return -lin + pen + second


def _iq2(**kw):
    q = TabularSoftQ(1, 2, 2, dtype=torch.float64)
    q.Q.data.copy_(Q2)
    return q, IQLearnLoss(q, lambda: LOG_PI2, BETA, alpha=ALPHA, **kw).make_value_estimator(gamma=G)


@pytest.mark.parametrize("absorbing", ["self_loop", "zero"])
@pytest.mark.parametrize("use_targets", [True, False])
@pytest.mark.parametrize("mixture", [False, True])
@pytest.mark.parametrize("second_term", ["value_expert", "value", "v0"])
@pytest.mark.parametrize("divergence", ["chi2", "plain"])
def test_iq_loss_equals_hand_computed_value(divergence, second_term, mixture, use_targets, absorbing):
    _, loss = _iq2(divergence=divergence, second_term=second_term, mixture=mixture, use_targets=use_targets,
                   absorbing=absorbing)
    td = TensorDict({"expert": EXPERT2, "policy": POLICY2}, batch_size=[1])
    out = loss(td)
    expected = _hand_loss(divergence, second_term, mixture, absorbing)
    assert out["loss_qvalue"].item() == pytest.approx(expected, abs=1e-12)


def test_iq_loss_v0_with_exact_nu0_and_terminal_lookup():
    nu0 = torch.tensor([0.3, 0.7], dtype=torch.float64)
    _, loss = _iq2(second_term="v0", nu0=nu0, terminal=torch.tensor([False, True]))
    td = EXPERT2.clone()
    td.set(("next", "terminated"), torch.zeros_like(td.get(("next", "terminated"))))  # ignored: terminal[S] rules
    out = loss(TensorDict({"expert": td}, batch_size=[1]))
    assert out["loss_qvalue"].item() == pytest.approx(_hand_loss("chi2", "v0", False, "self_loop", nu0.tolist()))


def test_iq_gradient_by_hand_with_and_without_targets():
    """plain, v0, zero: loss = -(1/2 (Q01 - g V0) + 1/4 Q00) + (1 - g) V0 with dV0/dQ(0, .) = pi(.|0) = 1/2."""
    for use_targets, v_next in ((True, 0.0), (False, 0.5 * G)):
        q, loss = _iq2(divergence="plain", second_term="v0", absorbing="zero", use_targets=use_targets)
        loss.grad_(TensorDict({"expert": EXPERT2}, batch_size=[1]))
        d_v0 = (1 - G) + v_next          # the V(s_0) term, and -1/2 * (-g V0) when V(s') carries gradient
        expected = torch.tensor([[[-0.25 + d_v0 / 2, -0.5 + d_v0 / 2], [0.0, 0.0]]], dtype=torch.float64)
        torch.testing.assert_close(q.Q.grad, expected)


def test_iq_needs_an_expert_episode_start():
    _, loss = _iq2()
    td = EXPERT2.clone()
    td.set("step_count", td.get("step_count") + 5)
    with pytest.raises(ValueError, match="episode start"):
        loss(TensorDict({"expert": td}, batch_size=[1]))


def test_iq_set_keys_renames_the_batches():
    _, loss = _iq2(divergence="plain", second_term="v0", absorbing="zero")
    loss.set_keys(expert="demos")
    out = loss(TensorDict({"demos": EXPERT2}, batch_size=[1]))
    assert out["loss_qvalue"].item() == pytest.approx(_hand_loss("plain", "v0", False, "zero"))


def test_iq_rejects_unknown_options():
    q = TabularSoftQ(1, 2, 2)
    for kw in ({"divergence": "kl"}, {"second_term": "v1"}, {"absorbing": "drop"}, {"alpha": 0.0}):
        with pytest.raises(ValueError, match="IQLearnLoss"):
            IQLearnLoss(q, lambda: LOG_PI2, BETA, **kw)


# ---------------------------------------------------------------- sampled batches on the tiny world
def _batches(cmdp, R, seed, dtype=torch.float64):
    """Expert demos (whole first episodes, masked) and a policy stream, from two random policies."""
    gen = torch.Generator().manual_seed(seed)
    S, A = cmdp.n_states, cmdp.n_actions
    pE = torch.softmax(2 * torch.randn(R, S, A, generator=gen), -1)
    demos = next(iter(TabularCollector(cmdp, pE, [R, 12], frames_per_batch=15, max_steps=15, seed=seed)))
    demos.set("mask", first_episode_mask(demos))
    col = TabularCollector(cmdp, torch.full((R, S, A), 1.0 / A), [R, 6], frames_per_batch=8, max_steps=20,
                           seed=seed + 1)
    it = iter(col)
    next(it)
    policy = next(it)  # a stream batch: episodes started in the previous batch
    q = torch.randn(R, S, A, generator=gen, dtype=dtype)
    log_pi = torch.log_softmax(torch.randn(R, S, A, generator=gen, dtype=dtype), -1)
    return TensorDict({"expert": demos, "policy": policy}, batch_size=[R]), q, log_pi


@pytest.mark.parametrize("absorbing", ["self_loop", "zero"])
@pytest.mark.parametrize("use_targets", [True, False])
@pytest.mark.parametrize("mixture", [False, True])
@pytest.mark.parametrize("second_term", ["value_expert", "value", "v0"])
@pytest.mark.parametrize("divergence", ["chi2", "plain"])
def test_iq_closed_form_gradient_equals_autograd(tiny_cmdp, divergence, second_term, mixture, use_targets,
                                                 absorbing):
    td, Q, log_pi = _batches(tiny_cmdp, 3, 5)
    q = TabularSoftQ(3, tiny_cmdp.n_states, tiny_cmdp.n_actions, dtype=torch.float64)
    q.Q.data.copy_(Q)
    loss = IQLearnLoss(q, lambda: log_pi, 0.3, divergence=divergence, alpha=0.7, second_term=second_term,
                       mixture=mixture, use_targets=use_targets, absorbing=absorbing,
                       terminal=tiny_cmdp.terminal if use_targets else None).make_value_estimator(gamma=0.8)
    loss(td)["loss_qvalue"].backward()
    g_auto = q.Q.grad.clone()
    q.Q.grad = None
    loss.grad_(td)
    torch.testing.assert_close(q.Q.grad, g_auto, rtol=1e-10, atol=1e-12)


def test_iq_leaves_the_batches_untouched(tiny_cmdp):
    """grad_ works on numpy views of the batch: it must not write into them (the buffer reuses them)."""
    td, Q, log_pi = _batches(tiny_cmdp, 2, 2)
    before = td.clone()
    q = TabularSoftQ(2, tiny_cmdp.n_states, tiny_cmdp.n_actions, dtype=torch.float64)
    q.Q.data.copy_(Q)
    for kw in ({"second_term": "value", "mixture": True}, {"absorbing": "zero", "second_term": "v0"}):
        loss = IQLearnLoss(q, lambda: log_pi, 0.3, terminal=tiny_cmdp.terminal, **kw).make_value_estimator(gamma=0.8)
        loss.grad_(td)
        loss(td)
    assert (td == before).all()


def test_iq_closed_form_gradient_float32(tiny_cmdp):
    td, Q, log_pi = _batches(tiny_cmdp, 2, 9, dtype=torch.float32)
    q = TabularSoftQ(2, tiny_cmdp.n_states, tiny_cmdp.n_actions)
    q.Q.data.copy_(Q)
    loss = IQLearnLoss(q, lambda: log_pi, 0.1, second_term="value", mixture=True).make_value_estimator(gamma=0.8)
    loss(td)["loss_qvalue"].backward()
    g_auto = q.Q.grad.clone()
    loss.grad_(td)
    assert q.Q.grad.dtype == torch.float32
    torch.testing.assert_close(q.Q.grad, g_auto)


def test_iq_runs_are_independent(tiny_cmdp):
    """loss_qvalue sums the runs: changing run 1's Q leaves run 0's gradient alone."""
    td, Q, log_pi = _batches(tiny_cmdp, 2, 3)
    q = TabularSoftQ(2, tiny_cmdp.n_states, tiny_cmdp.n_actions, dtype=torch.float64)
    loss = IQLearnLoss(q, lambda: log_pi, 0.3, second_term="value").make_value_estimator(gamma=0.8)
    q.Q.data.copy_(Q)
    loss.grad_(td)
    g0 = q.Q.grad[0].clone()
    q.Q.data[1] += 3.0
    loss.grad_(td)
    torch.testing.assert_close(q.Q.grad[0], g0)


def test_self_loop_value_expert_telescopes_to_v0(tiny_cmdp):
    """On whole trajectories that end in exits, E_{mu_E}[V(s) - gamma V(s')] with the exit's self-loop
    mass is (1 - gamma) E[V(s_0)] over the expert's starts: the continuation mass is exactly what is needed."""
    R, S, A = 2, tiny_cmdp.n_states, tiny_cmdp.n_actions
    gen = torch.Generator().manual_seed(1)
    pE = exact.soft_value_iteration(tiny_cmdp.P, tiny_cmdp.r, tiny_cmdp.gamma, 0.5).pi.expand(R, S, A)  # stochastic
    demos = next(iter(TabularCollector(tiny_cmdp, pE, [R, 30], frames_per_batch=200, max_steps=200, seed=2)))
    demos.set("mask", first_episode_mask(demos))
    ended = (demos.get(("next", "terminated")).squeeze(-1) & demos.get("mask")).any(-1)
    assert ended.all()  # every first episode reached the exit within 200 steps
    td = TensorDict({"expert": demos}, batch_size=[R])
    q = TabularSoftQ(R, S, A, dtype=torch.float64)
    q.Q.data.normal_(generator=gen)
    log_pi = torch.log_softmax(torch.randn(R, S, A, generator=gen, dtype=torch.float64), -1)
    out = {t: IQLearnLoss(q, lambda: log_pi, 0.2, divergence="plain", second_term=t, use_targets=False)
           .make_value_estimator(gamma=tiny_cmdp.gamma)(td) for t in ("value_expert", "v0")}
    assert out["value_expert"]["loss_value"].item() == pytest.approx(out["v0"]["loss_value"].item(), rel=1e-9)
    # the expectations are over a distribution: per run, the step weights and the exit mass sum to 1;
    # "zero" drops the exit mass gamma^(t+1)
    for absorbing, total in (("self_loop", 1.0), ("zero", None)):
        W = IQLearnLoss(q, lambda: log_pi, 0.2, absorbing=absorbing).make_value_estimator(
            gamma=tiny_cmdp.gamma).weights(td)
        mass = torch.as_tensor(W["wl"].sum(1) + (0 if W["Dl"] is None else W["Dl"].sum(1)))
        if total is None:
            assert (mass < 1 - 1e-3).all()
        else:
            torch.testing.assert_close(mass, torch.ones(R, dtype=torch.float64))


# ---------------------------------------------------------------- recovered reward, eq. (2.23)
def test_recovered_reward_inverts_soft_evaluation(tiny_cmdp):
    g, beta = tiny_cmdp.gamma, 0.3
    gen = torch.Generator().manual_seed(0)
    r = torch.randn(2, tiny_cmdp.n_states, tiny_cmdp.n_actions, generator=gen, dtype=torch.float64)
    pi = torch.softmax(torch.randn(2, tiny_cmdp.n_states, tiny_cmdp.n_actions, generator=gen,
                                   dtype=torch.float64), -1)
    Q, _ = exact.soft_policy_evaluation(tiny_cmdp.P, r, pi, g, beta)
    torch.testing.assert_close(recovered_reward(Q, pi.log(), beta, g, P=tiny_cmdp.P), r)


def test_recovered_reward_from_samples(tiny_cmdp):
    """From sampled transitions: close to r on pairs visited often, NaN on pairs never visited, exits by self-loop."""
    S, A, g, beta = tiny_cmdp.n_states, tiny_cmdp.n_actions, tiny_cmdp.gamma, 0.3
    r = tiny_cmdp.r.unsqueeze(0)
    pi = torch.full((1, S, A), 1.0 / A, dtype=torch.float64)
    Q, _ = exact.soft_policy_evaluation(tiny_cmdp.P, r, pi, g, beta)
    td = next(iter(TabularCollector(tiny_cmdp, pi, [1, 400], frames_per_batch=20, max_steps=20, seed=0)))
    rec = recovered_reward(Q, pi.log(), beta, g, transitions=td, terminal=tiny_cmdp.terminal)
    visited = torch.zeros(S * A, dtype=torch.bool)
    visited[(td.get("observation") * A + td.get("action")).flatten()] = True
    visited = visited.view(1, S, A) | tiny_cmdp.terminal.view(1, S, 1)
    assert torch.isnan(rec[~visited]).all() and not torch.isnan(rec[visited]).any()
    torch.testing.assert_close(rec[visited], r[visited], atol=0.1, rtol=0)
    torch.testing.assert_close(rec[0, tiny_cmdp.terminal], r[0, tiny_cmdp.terminal])  # exact: no samples needed
    unseen = TensorDict({"observation": torch.tensor([[0]]), "action": torch.tensor([[0]]),
                         ("next", "observation"): torch.tensor([[1]])}, batch_size=[1, 1])
    assert torch.isnan(recovered_reward(Q, pi.log(), beta, g, transitions=unseen)[0, 2]).all()


# ---------------------------------------------------------------- constraint Q, eq. (2.29)-(2.31)
def _exact_cost_q(cmdp, pi):
    """``Q_Psi = Psi + gamma P V_Psi``, ``V_Psi = pi Q_Psi``: one linear solve per constraint."""
    g = cmdp.gamma
    S = cmdp.n_states
    Psi_pi = torch.einsum("rsa,sak->rsk", pi, cmdp.Psi)
    V = torch.linalg.solve(torch.eye(S, dtype=torch.float64) - g * exact.policy_transition(cmdp.P, pi), Psi_pi)
    return cmdp.Psi + g * torch.einsum("sat,rtk->rsak", cmdp.P, V)


@pytest.mark.parametrize("normalise", ["batch", "visits"])
@pytest.mark.parametrize("declared", [True, False])
def test_constraint_q_closed_form_gradient_equals_autograd(tiny_cmdp, normalise, declared):
    R, S, A = 3, tiny_cmdp.n_states, tiny_cmdp.n_actions
    gen = torch.Generator().manual_seed(4)
    Psi = torch.cat([tiny_cmdp.Psi, torch.rand(S, A, 1, generator=gen, dtype=torch.float64)], -1)  # K = 2
    q = TabularCostQ(R, S, A, 2, dtype=torch.float64)
    q.Q.data.normal_(generator=gen)
    log_pi = torch.log_softmax(torch.randn(R, S, A, generator=gen, dtype=torch.float64), -1)
    loss = ConstraintQLoss(q, lambda: log_pi, Psi, normalise=normalise,
                           terminal=tiny_cmdp.terminal if declared else None).make_value_estimator(gamma=0.8)
    td = next(iter(TabularCollector(tiny_cmdp, log_pi.exp(), [R, 10], frames_per_batch=12, max_steps=12, seed=3)))
    td.set("mask", first_episode_mask(td))
    loss(td)["loss_qvalue"].backward()
    g_auto = q.Q.grad.clone()
    q.Q.grad = None
    loss.grad_(td)
    torch.testing.assert_close(q.Q.grad, g_auto, rtol=1e-10, atol=1e-12)


def test_constraint_q_target_by_hand():
    """Two states, state 1 an exit: y(0, a, exit) = Psi(0, a) + gamma sum_a pi(a|1) Psi(1, a) / (1 - gamma)."""
    q = TabularCostQ(1, 2, 2, 1, dtype=torch.float64)
    q.Q.data[0, 0, 1, 0] = 1.0
    Psi = torch.tensor([[[0.5], [0.0]], [[1.0], [3.0]]], dtype=torch.float64)
    pi = torch.tensor([[[0.5, 0.5], [0.25, 0.75]]], dtype=torch.float64)
    loss = ConstraintQLoss(q, lambda: pi.log(), Psi, terminal=torch.tensor([False, True])).make_value_estimator(
        gamma=0.5)
    td = TensorDict({"observation": torch.tensor([[0, 0]]), "action": torch.tensor([[0, 1]]),
                     ("next", "observation"): torch.tensor([[1, 0]])}, batch_size=[1, 2])
    y_exit = 0.5 + 0.5 * (0.25 * 1.0 + 0.75 * 3.0) / 0.5      # 3.0
    y_loop = 0.0 + 0.5 * (0.5 * 0.0 + 0.5 * 1.0)               # V_Psi(0) = 0.5
    expected = 0.5 * ((0.0 - y_exit) ** 2 + (1.0 - y_loop) ** 2) / 2
    assert loss(td)["loss_qvalue"].item() == pytest.approx(expected)


def test_constraint_q_td_reaches_the_exact_constraint_q(tiny_cmdp):
    """Off-policy TD: uniform behaviour, a fixed non-uniform target pi; Q_Psi -> the linear solve."""
    R, S, A = 2, tiny_cmdp.n_states, tiny_cmdp.n_actions
    gen = torch.Generator().manual_seed(0)
    pi = torch.softmax(2 * torch.randn(R, S, A, generator=gen, dtype=torch.float64), -1)
    q = TabularCostQ(R, S, A, 1, dtype=torch.float64)
    loss = ConstraintQLoss(q, lambda: pi.log(), tiny_cmdp.Psi, normalise="visits",
                           terminal=tiny_cmdp.terminal).make_value_estimator(gamma=tiny_cmdp.gamma)
    col = TabularCollector(tiny_cmdp, torch.full((R, S, A), 1.0 / A), [R, 50], frames_per_batch=10, max_steps=30,
                           seed=0, minimal=True)
    for k, td in zip(range(1500), col):
        loss.grad_(td)
        with torch.no_grad():
            q.Q -= 10.0 / (k + 10) * q.Q.grad
    target = _exact_cost_q(tiny_cmdp, pi)
    live = ~tiny_cmdp.terminal  # exits are never left, so Q_Psi(exit, .) is not sampled (nor needed)
    assert target[:, live].abs().max() > 0.5  # the test is not trivial
    torch.testing.assert_close(q.Q.detach()[:, live], target[:, live], atol=0.03, rtol=0)


# ---------------------------------------------------------------- learning: the policy imitates the expert
@pytest.mark.parametrize("variant", list(IQ_VARIANTS))
def test_iq_learn_imitates_the_expert(variant):
    """``learning_checks.iq_learn_imitates``: 300 closed-form steps bring the policy within 0.06 (L1) of the expert's
    occupancy (the sampled expert occupancy itself is ~0.08 away, the uniform start ~0.7); seeds 0-9 in
    ``bench/bench_seeds.py``."""
    assert_margins(iq_learn_imitates(0, variant))
