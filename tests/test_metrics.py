import math

import torch

from cirl_rl import exact, metrics


def test_reward_distance_is_up_to_a_constant():
    rE = torch.tensor([0.0, 1.0, 0.0, 2.0], dtype=torch.float64)
    assert metrics.reward_distance(rE + 3.5, rE).item() < 1e-12
    d = metrics.reward_distance(torch.zeros(4, dtype=torch.float64), rE)
    centred = rE - rE.mean()
    assert math.isclose(d.item(), centred.norm().item(), rel_tol=1e-12)
    batch = torch.stack([rE, rE + 1, torch.zeros(4, dtype=torch.float64)])
    torch.testing.assert_close(metrics.reward_distance(batch, rE), torch.tensor([0.0, 0.0, d.item()], dtype=torch.float64))


def test_occupancy_metrics_and_violation(cmdp6):
    sol = exact.soft_value_iteration(cmdp6.P, cmdp6.r, cmdp6.gamma, 0.1)
    mu = exact.occupancy(cmdp6.P, cmdp6.nu0, sol.pi, cmdp6.gamma)
    uni = exact.occupancy(cmdp6.P, cmdp6.nu0, torch.full((36, 4), 0.25), cmdp6.gamma)
    assert metrics.occupancy_l1(mu, mu).item() == 0
    assert 0 < metrics.occupancy_l1(uni, mu).item() <= 2
    assert metrics.reward_gap(mu, mu, cmdp6.r).item() == 0
    assert metrics.reward_gap(uni, mu, cmdp6.r).item() < 0  # the soft-optimal policy collects more reward
    # the unconstrained soft-optimal policy cuts through the constraint: violation = Psi^T mu - (1-g) b
    v = metrics.constraint_violation(mu, cmdp6.Psi, cmdp6.b, cmdp6.gamma)
    expected = ((mu * cmdp6.Psi[..., 0]).sum() - (1 - cmdp6.gamma) * cmdp6.b[0]).clamp_min(0)
    assert v.item() > 0 and math.isclose(v.item(), expected.item(), rel_tol=1e-12)
    both = metrics.constraint_violation(torch.stack([mu, mu]), cmdp6.Psi, cmdp6.b * 0 + 100, cmdp6.gamma)
    assert torch.equal(both, torch.zeros(2, dtype=torch.float64))


def test_best_response_l1_is_zero_for_the_expert_and_not_for_a_wrong_reward(cmdp6):
    """The expert's own Lagrangian reward r_E - Psi xi_E has the expert as its soft-optimal policy;
    a reward that ignores the constraint (xi = 0) does not."""
    from cirl_rl.experiment import make_expert

    ex = make_expert(cmdp6, beta=0.1)
    shaped = cmdp6.r - torch.einsum("sak,k->sa", cmdp6.Psi.double(), ex.xi.double())
    r = torch.stack([shaped, cmdp6.r.double()])
    l1 = metrics.best_response_l1(cmdp6.P, cmdp6.nu0, r, ex.mu, cmdp6.gamma, 0.1)
    assert l1[0] < 1e-3 and l1[1] > 0.05, l1
