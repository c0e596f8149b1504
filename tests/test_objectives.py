"""Losses, the NPG step and the dual steps: the equations, their signs, and their fixed points."""

import torch
from tensordict import TensorDict

from cirl_rl.core.dual import ConstraintDualStep, RewardDualStep
from cirl_rl.core.projections import project
from cirl_rl.model import exact
from cirl_rl.model.modules import LinearReward, TabularSoftQ
from cirl_rl.tabular.objectives import NPGStep, SoftQLoss


def test_npg_with_full_step_is_soft_policy_iteration(cmdp6):
    beta, g = 0.1, cmdp6.gamma
    step = NPGStep(eta=(1 - g) / beta, beta=beta, gamma=g)
    pi = torch.full((36, 4), 0.25, dtype=torch.float64)
    for _ in range(30):
        Q, _ = exact.soft_policy_evaluation(cmdp6.P, cmdp6.r, pi, g, beta)
        pi_npg = step(pi.log().unsqueeze(0), Q.unsqueeze(0)).exp()[0]
        torch.testing.assert_close(pi_npg, exact.softmax_policy(Q, beta))  # one SPI step
        pi = pi_npg
    ref = exact.soft_value_iteration(cmdp6.P, cmdp6.r, g, beta)
    torch.testing.assert_close(pi, ref.pi, atol=1e-9, rtol=0)


def test_npg_small_step_is_the_mirror_descent_formula():
    beta, g, eta = 0.1, 0.9, 0.05
    lp = torch.log_softmax(torch.randn(2, 5, 3, dtype=torch.float64), -1)
    Q = torch.randn(2, 5, 3, dtype=torch.float64)
    new = NPGStep(eta, beta, g)(lp, Q)
    ref = lp.exp() ** (1 - eta * beta / (1 - g)) * torch.exp(eta * Q / (1 - g))  # eq. (2.10)
    torch.testing.assert_close(new.exp(), ref / ref.sum(-1, keepdim=True))


def _batch(cmdp, pi, n, seed):
    """All-pairs transitions sampled from the model (one-step batch, uniform over (s, a))."""
    gen = torch.Generator().manual_seed(seed)
    S, A = cmdp.n_states, cmdp.n_actions
    s = torch.randint(0, S, (1, n), generator=gen)
    a = torch.randint(0, A, (1, n), generator=gen)
    s2 = torch.multinomial(cmdp.P[s[0], a[0]], 1, generator=gen).T
    return TensorDict({"observation": s, "action": a, ("next", "observation"): s2,
                       ("next", "terminated"): torch.zeros(1, n, 1, dtype=torch.bool)}, batch_size=[1, n])


def test_softq_closed_form_gradient_equals_autograd(cmdp6):
    q = TabularSoftQ(1, 36, 4)
    q.Q.data.normal_()
    lp = torch.log_softmax(torch.randn(1, 36, 4), -1)
    r = torch.randn(1, 36, 4)
    loss = SoftQLoss(q, lambda: lp, lambda: r, beta=0.1).make_value_estimator(gamma=0.9)
    td = _batch(cmdp6, lp.exp(), 500, 0)
    td.set(("next", "terminated"), torch.rand(1, 500, 1) < 0.2)
    loss(td)["loss_qvalue"].backward()
    g_auto = q.Q.grad.clone()
    loss.grad_(td)
    torch.testing.assert_close(q.Q.grad, g_auto)


import pytest  # noqa: E402


@pytest.mark.parametrize("normalise", ["batch", "visits"])
@pytest.mark.parametrize("masked", [False, True])
def test_softq_numpy_hot_path_equals_autograd(cmdp6, normalise, masked):
    """With declared exits, grad_ runs on numpy views; it must equal autograd through forward."""
    R, S, A, n = 3, 36, 4, 400
    gen = torch.Generator().manual_seed(7)
    q = TabularSoftQ(R, S, A)
    q.Q.data.normal_(generator=gen)
    lp = torch.log_softmax(torch.randn(R, S, A, generator=gen), -1)
    r = torch.randn(R, S, A, generator=gen)
    loss = SoftQLoss(q, lambda: lp, lambda: r, beta=0.1, normalise=normalise).make_value_estimator(gamma=0.9)
    loss.set_terminal(cmdp6.terminal)
    s = torch.randint(0, S, (R, n), generator=gen)
    a = torch.randint(0, A, (R, n), generator=gen)
    s2 = torch.multinomial(cmdp6.P[s.flatten(), a.flatten()], 1, generator=gen).view(R, n)
    td = TensorDict({"observation": s, "action": a, ("next", "observation"): s2,
                     ("next", "terminated"): cmdp6.terminal[s2].unsqueeze(-1)}, batch_size=[R, n])
    if masked:
        td.set("mask", torch.rand(R, n, generator=gen) < 0.7)
    loss(td)["loss_qvalue"].backward()
    g_auto = q.Q.grad.clone()
    q.Q.grad = None
    loss.grad_(td)
    torch.testing.assert_close(q.Q.grad, g_auto)


def test_softq_td_converges_to_exact_soft_evaluation(tiny_cmdp):
    """Known answer: TD on model samples (no exits visited as source) reaches Q^pi of eq. (2.12)-(2.13)."""
    cm = tiny_cmdp
    S, A = cm.n_states, cm.n_actions
    pi = torch.softmax(torch.randn(S, A, dtype=torch.float64, generator=torch.Generator().manual_seed(1)), -1)
    r = torch.randn(S, A, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    r[cm.terminal] = 0.7  # exit reward, action independent
    q = TabularSoftQ(1, S, A, dtype=torch.float64)
    loss = SoftQLoss(q, lambda: pi.log().unsqueeze(0), lambda: r.unsqueeze(0), beta=0.1)
    loss.make_value_estimator(gamma=cm.gamma)
    opt = torch.optim.SGD(q.parameters(), lr=20.0)
    nonterm = torch.nonzero(~cm.terminal).flatten()
    for k in range(600):
        gen = torch.Generator().manual_seed(k)
        s = nonterm[torch.randint(0, len(nonterm), (1, 4000), generator=gen)]
        a = torch.randint(0, A, (1, 4000), generator=gen)
        s2 = torch.multinomial(cm.P[s[0], a[0]], 1, generator=gen).T
        td = TensorDict({"observation": s, "action": a, ("next", "observation"): s2,
                         ("next", "terminated"): cm.terminal[s2].unsqueeze(-1)}, batch_size=[1, 4000])
        loss.grad_(td)
        opt.step()
    Q_exact, _ = exact.soft_policy_evaluation(cm.P, r, pi, cm.gamma, 0.1)
    err = (q.Q.detach()[0, nonterm] - Q_exact[nonterm]).abs().max().item()
    assert err < 0.05, err


def _phi_c(cmdp, mu):
    """The tabular expectations the dual steps consume: ``Phi^T mu`` (one-hot states) and ``Psi^T mu``."""
    S, A = cmdp.n_states, cmdp.n_actions
    return mu.sum(-1), mu.reshape(mu.shape[0], S * A) @ cmdp.Psi.float().reshape(S * A, -1)


@pytest.mark.parametrize("projection", ["l1_ball", "l2_ball", "none"])
def test_dual_steps_numpy_hot_path_equals_torch(cmdp6, projection):
    """The dual steps on expectations alone: the numpy path (no autograd) equals the torch one."""
    gen = torch.Generator().manual_seed(3)
    phi_E = torch.rand(3, 36, generator=torch.Generator().manual_seed(0)) / 36
    budget = cmdp6.budget.float()
    w_s, w_f, xi_s, xi_f = torch.zeros(3, 36), torch.zeros(3, 36), torch.zeros(3, 1), torch.zeros(3, 1)
    for _ in range(5):
        mu = torch.softmax(torch.randn(3, 36 * 4, generator=gen), -1).view(3, 36, 4)
        phi, c = _phi_c(cmdp6, mu)
        with torch.enable_grad():  # the torch path
            out_s = RewardDualStep(0.5, projection=projection, radius=0.3)(w_s, phi, phi_E)
            out_s.update(ConstraintDualStep(2.0)(xi_s, c, budget))
        with torch.no_grad():
            out_f = RewardDualStep(0.5, projection=projection, radius=0.3)(w_f, phi, phi_E)
            out_f.update(ConstraintDualStep(2.0)(xi_f, c, budget))
        torch.testing.assert_close(w_f, w_s)
        torch.testing.assert_close(xi_f, xi_s)
        for k in out_s:
            torch.testing.assert_close(out_f[k], out_s[k])
    assert (xi_f > 0).any() and w_f.abs().sum() > 0


@pytest.mark.parametrize("grad", [False, True])
def test_reward_step_moves_towards_expert_features(grad):
    """w <- w - eta (phi_pi - phi_E) (eq. (2.21)): up where the expert's expectation is larger."""
    phi_E = torch.zeros(2, 10)
    phi_E[:, 5] = 1.0          # the expert's features: all on 5
    phi_pi = torch.zeros(2, 10)
    phi_pi[:, 7] = 1.0         # the policy's on 7
    w = torch.zeros(2, 10)
    with torch.set_grad_enabled(grad):
        out = RewardDualStep(eta=0.1, projection="none")(w, phi_pi, phi_E)
    torch.testing.assert_close(out["grad_w"], phi_pi - phi_E)
    assert torch.allclose(w[:, 5], torch.tensor(0.1)) and torch.allclose(w[:, 7], torch.tensor(-0.1))
    assert (w[:, [s for s in range(10) if s not in (5, 7)]] == 0).all()


def test_dual_steps_take_one_step_size_per_run():
    """eta may be [R]: each run steps with its own (the sweep's per-run hyperparameters)."""
    w, xi = torch.zeros(3, 2), torch.zeros(3, 1)
    eta = torch.tensor([0.1, 1.0, 2.0])
    RewardDualStep(eta, projection="none")(w, torch.tensor([[1.0, 0.0]] * 3), torch.zeros(3, 2))
    torch.testing.assert_close(w[:, 0], -eta)
    ConstraintDualStep(eta)(xi, c_pi=torch.full((3, 1), 0.5), budget=torch.tensor([0.0]))
    torch.testing.assert_close(xi[:, 0], 0.5 * eta)


def test_weight_decay_shrinks_w_before_the_step():
    w = torch.ones(1, 2)
    RewardDualStep(0.5, projection="none", weight_decay=0.2)(w, torch.zeros(1, 2), torch.zeros(1, 2))
    torch.testing.assert_close(w, torch.full((1, 2), 0.9))


def test_projection_is_applied():
    w = torch.zeros(2, 36)
    RewardDualStep(eta=1.0, projection="l2_ball", radius=1.5)(w, torch.zeros(2, 36), torch.ones(2, 36) * 10)
    assert torch.allclose(w.norm(dim=-1), torch.tensor(1.5))
    RewardDualStep(eta=1.0, projection="l1_ball", radius=2.0)(w, torch.zeros(2, 36), torch.ones(2, 36) * 10)
    assert torch.allclose(w.abs().sum(-1), torch.tensor(2.0), atol=1e-5)


def test_constraint_step_grows_xi_while_violated(cmdp6):
    xi, budget = torch.zeros(2, 1), cmdp6.budget.float()
    step = ConstraintDualStep(eta=1.0)
    violating = torch.zeros(2, 36, 4)
    violating[:, cmdp6.world.state_index(2, 1)] = 0.25  # all mass in a constrained cell
    for k in range(3):
        before = xi.clone()
        step(xi, _phi_c(cmdp6, violating)[1], budget)
        assert (xi > before).all()
    # a feasible occupancy lowers xi, and the projection keeps it >= 0
    safe = torch.zeros(2, 36, 4)
    safe[:, 0] = 0.25
    for _ in range(700):  # slack (1 - gamma) b = 5e-3 per step against xi ~ 3
        step(xi, _phi_c(cmdp6, safe)[1], budget)
    assert (xi == 0).all()


def test_shaped_reward_and_projection_registry():
    x = torch.tensor([[3.0, -4.0]])
    assert torch.allclose(project(x, "l2_ball", 1.0).norm(), torch.tensor(1.0))
    assert torch.equal(project(x, "none", 1.0), x)


@pytest.mark.parametrize("features", ["states", "states_unconstrained", "state_actions"])
def test_linear_reward_numpy_ops_equal_the_module(cmdp6, features):
    from cirl_rl.model.features import make_features

    rw = LinearReward(make_features(features, cmdp6), runs=3, dtype=torch.float64)
    rw.w.data.normal_(generator=torch.Generator().manual_seed(0))
    table, expectation = rw.numpy_ops()
    w = rw.w.detach()
    np_r = table(w.numpy())
    torch.testing.assert_close(torch.from_numpy(np_r).view(3, 36, 4), rw())
    mu = torch.softmax(torch.randn(3, 144, dtype=torch.float64), -1)
    torch.testing.assert_close(torch.from_numpy(expectation(mu.numpy())), rw.feature_expectation(mu.view(3, 36, 4)))


def test_exact_soft_q_evaluation_is_the_linear_solve(cmdp6):
    """Algorithm 1's Q step (ExactSoftQEvaluation, with or without the trainer's factored system) sets
    Q to the soft Q^pi of eq. (2.12)-(2.13) for the current reward, per run."""
    from cirl_rl.tabular.objectives import ExactSoftQEvaluation

    g, beta, R = cmdp6.gamma, 0.1, 2
    q = TabularSoftQ(R, 36, 4, dtype=torch.float64)
    gen = torch.Generator().manual_seed(0)
    log_pi = torch.log_softmax(torch.randn(R, 36, 4, generator=gen, dtype=torch.float64), -1)
    r = torch.randn(R, 36, 4, generator=gen, dtype=torch.float64)
    step = ExactSoftQEvaluation(q, lambda: log_pi, lambda: r, beta, cmdp6)
    step.step()
    for k in range(R):
        Q_ref, _ = exact.soft_policy_evaluation(cmdp6.P, r[k], log_pi[k].exp(), g, beta)
        torch.testing.assert_close(q.Q.detach()[k], Q_ref, rtol=1e-10, atol=1e-10)
    q.Q.data.zero_()
    step.step(exact.PolicySystem(cmdp6.P.double(), log_pi.exp(), g))  # the trainer's path
    Q_ref, _ = exact.soft_policy_evaluation(cmdp6.P, r[1], log_pi[1].exp(), g, beta)
    torch.testing.assert_close(q.Q.detach()[1], Q_ref, rtol=1e-10, atol=1e-10)


# ------------------------------------------------------------------------------------------ PID dual steps
def test_pid_steps_with_zero_gains_are_the_plain_steps():
    from cirl_rl.core.dual import PIDConstraintStep, PIDRewardStep

    g = torch.Generator().manual_seed(0)
    w_a, w_b = torch.zeros(2, 5, dtype=torch.float64), torch.zeros(2, 5, dtype=torch.float64)
    xi_a, xi_b = torch.zeros(2, 1, dtype=torch.float64), torch.zeros(2, 1, dtype=torch.float64)
    plain_w, pid_w = RewardDualStep(0.3, projection="l1_ball", radius=1.0), PIDRewardStep(0.3, "l1_ball", 1.0)
    plain_x, pid_x = ConstraintDualStep(0.7), PIDConstraintStep(0.7)
    budget = torch.tensor([0.2], dtype=torch.float64)
    for _ in range(20):
        phi, phi_E = torch.rand(2, 5, generator=g, dtype=torch.float64), torch.rand(2, 5, generator=g,
                                                                                      dtype=torch.float64)
        c = torch.rand(2, 1, generator=g, dtype=torch.float64) * 0.4
        plain_w(w_a, phi, phi_E), pid_w(w_b, phi, phi_E)
        plain_x(xi_a, c, budget), pid_x(xi_b, c, budget)
    torch.testing.assert_close(w_a, w_b, rtol=0, atol=1e-15)
    torch.testing.assert_close(xi_a, xi_b, rtol=0, atol=1e-15)
    assert w_a.abs().sum() > 0 and xi_a.sum() > 0                                    # the steps moved


def test_pid_constraint_step_does_not_wind_up():
    """A cost over the budget for 50 steps, then under it: the integral-only xi keeps what it wound up; with the
    proportional term carrying part of the answer, xi falls back as soon as the cost does (Stooke et al. 2020)."""
    from cirl_rl.core.dual import PIDConstraintStep

    budget = torch.tensor([0.1])
    plain, pid = torch.zeros(1, 1), torch.zeros(1, 1)
    s_plain, s_pid = ConstraintDualStep(0.1), PIDConstraintStep(0.02, kp=2.0)
    for t in range(80):
        c = torch.tensor([[0.3 if t < 50 else 0.1]])
        s_plain(plain, c, budget), s_pid(pid, c, budget)
        if t == 49:
            assert pid.item() == pytest.approx(0.02 * 0.2 * 50 + 2.0 * 0.2)          # integral + proportional
    assert plain.item() == pytest.approx(0.1 * 0.2 * 50)                             # wound up, stays at 1.0
    assert pid.item() == pytest.approx(0.02 * 0.2 * 50) and pid.item() < plain.item() / 4
    with pytest.raises(ValueError, match="kp must be >= 0"):
        PIDConstraintStep(0.1, kp=-1)
    capped = torch.zeros(1, 1)
    s = PIDConstraintStep(1.0, kp=1.0, xi_max=0.5)
    for _ in range(10):
        s(capped, torch.tensor([[1.0]]), budget)
    assert capped.item() == pytest.approx(0.5) and s.integral.item() == pytest.approx(0.5)


def test_pid_reward_step_answers_the_error_at_once_and_resumes():
    from cirl_rl.core.dual import PIDRewardStep

    w = torch.zeros(1, 2)
    step = PIDRewardStep(0.1, projection="none", kp=1.0)
    step(w, torch.tensor([[0.2, 0.8]]), torch.tensor([[0.6, 0.4]]))
    torch.testing.assert_close(w, torch.tensor([[0.44, -0.44]]))                      # I - eta e - kp e
    step(w, torch.tensor([[0.6, 0.4]]), torch.tensor([[0.6, 0.4]]))                   # error gone: w = I
    torch.testing.assert_close(w, torch.tensor([[0.04, -0.04]]))
    again = PIDRewardStep(0.1, projection="none", kp=1.0)
    again.load_state_dict(step.state_dict())
    w2 = w.clone()
    for s, ww in ((step, w), (again, w2)):
        s(ww, torch.tensor([[0.5, 0.5]]), torch.tensor([[0.6, 0.4]]))
    torch.testing.assert_close(w, w2)


@pytest.mark.parametrize("kind", ["projected_gradient", "pid"])
def test_constraint_step_start_holds_xi_then_ascends_and_resumes(kind):
    """``dual.constraint_kwargs.start``: xi stays put for the first ``start`` steps, then takes the plain step;
    the count travels in the step's state, so a resumed run holds for the rest of the steps only."""
    from cirl_rl.core.dual import DUAL_CONSTRAINT_STEPS

    cls = DUAL_CONSTRAINT_STEPS[kind]
    budget, c = torch.tensor([0.1]), torch.tensor([[0.3]])
    held, ref = torch.zeros(1, 1), torch.zeros(1, 1)
    s_held, s_ref = cls(0.5, start=3), cls(0.5)
    for _ in range(3):
        out = s_held(held, c, budget)
        torch.testing.assert_close(out["constraint_slack"], budget - c)
    assert held.item() == 0.0
    resumed = cls(0.5, start=3)
    resumed.load_state_dict(s_held.state_dict())
    again = held.clone()
    for s, x in ((s_held, held), (s_ref, ref), (resumed, again)):
        s(x, c, budget)
    assert held.item() == pytest.approx(0.5 * 0.2) and held.item() == ref.item() == again.item()
    fresh = cls(0.5, start=3)
    fresh.load_state_dict({})                                  # a checkpoint before the count: no hold left
    x = torch.zeros(1, 1)
    fresh(x, c, budget)
    assert x.item() == pytest.approx(0.1)
    with pytest.raises(ValueError, match="start"):
        cls(0.5, start=-1)
