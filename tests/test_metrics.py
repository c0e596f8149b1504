import math

import numpy as np
import pytest
import torch

from cirl_rl.model import exact, metrics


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
    from cirl_rl.app.experiment import make_expert

    ex = make_expert(cmdp6, beta=0.1)
    shaped = cmdp6.r - torch.einsum("sak,k->sa", cmdp6.Psi.double(), ex.xi.double())
    r = torch.stack([shaped, cmdp6.r.double()])
    l1 = metrics.best_response_l1(cmdp6.P, cmdp6.nu0, r, ex.mu, cmdp6.gamma, 0.1)
    assert l1[0] < 1e-3 and l1[1] > 0.05, l1


# ------------------------------------------------------------------------------------------ EPIC
def _epic_by_hand(r1, r2, P, g):
    """Gleave et al. (2021), Def. 4.1-4.2, term by term with loops (uniform D_S, D_A; coverage U(S) U(A) P)."""
    import functools
    import itertools
    import math

    S, A = P.shape[0], P.shape[1]
    r1, r2, P = r1.tolist(), r2.tolist(), P.tolist()

    def R(r, s, a, s2):
        v = r[s][a]
        return v if isinstance(v, float) else v[s2]

    @functools.lru_cache(maxsize=None)
    def shift(rid, s, s2):  # E[gamma R(s', A, S') - R(s, A, S') - gamma R(S, A, S')], independent of a
        r, e = rs[rid], 0.0
        for A_, S_, S2 in itertools.product(range(A), range(S), range(S)):
            e += g * R(r, s2, A_, S2) - R(r, s, A_, S2) - g * R(r, S_, A_, S2)
        return e / (A * S * S)

    rs = {1: r1, 2: r2}

    def canon(r, s, a, s2):
        return R(r, s, a, s2) + shift(1 if r is r1 else 2, s, s2)

    xs, ys, ws = [], [], []
    for s, a, s2 in itertools.product(range(S), range(A), range(S)):
        xs.append(canon(r1, s, a, s2)), ys.append(canon(r2, s, a, s2)), ws.append(P[s][a][s2] / (S * A))
    mx, my = sum(w * x for w, x in zip(ws, xs)), sum(w * y for w, y in zip(ws, ys))
    cov = sum(w * (x - mx) * (y - my) for w, x, y in zip(ws, xs, ys))
    vx, vy = sum(w * (x - mx) ** 2 for w, x in zip(ws, xs)), sum(w * (y - my) ** 2 for w, y in zip(ws, ys))
    return math.sqrt((1 - cov / math.sqrt(vx * vy)) / 2)


def test_epic_equals_its_definition_and_ignores_shaping_and_scale(tiny_cmdp):
    from cirl_rl.model.metrics import epic_distance

    cm, g = tiny_cmdp, tiny_cmdp.gamma
    gen = torch.Generator().manual_seed(0)
    r = torch.randn(cm.n_states, cm.n_actions, generator=gen, dtype=torch.float64)
    r3 = torch.randn(cm.n_states, cm.n_actions, cm.n_states, generator=gen, dtype=torch.float64)
    assert float(epic_distance(r, cm.r, cm.P, g)) == pytest.approx(_epic_by_hand(r, cm.r, cm.P, g), abs=1e-12)
    assert float(epic_distance(r3, cm.r, cm.P, g)) == pytest.approx(_epic_by_hand(r3, cm.r, cm.P, g), abs=1e-12)
    phi = 5 * torch.randn(cm.n_states, generator=gen, dtype=torch.float64)
    shaped = 3.0 * (cm.r.unsqueeze(-1) + g * phi.view(1, 1, -1) - phi.view(-1, 1, 1)) + 7.0
    assert float(epic_distance(shaped, cm.r, cm.P, g)) < 1e-7                      # shaping, scale, shift: 0
    assert float(epic_distance(shaped, r, cm.P, g)) == pytest.approx(float(epic_distance(cm.r, r, cm.P, g)))
    assert float(epic_distance(-cm.r, cm.r, cm.P, g)) == pytest.approx(1.0)         # anti-correlated: 1
    batch = epic_distance(torch.stack([cm.r, r, -cm.r]), cm.r, cm.P, g)              # [*] batched
    assert batch.shape == (3,) and float(batch[0]) < 1e-7 and 0.2 < float(batch[1]) < 0.95
    assert torch.isnan(epic_distance(torch.zeros_like(cm.r), cm.r, cm.P, g))         # no correlation is defined
    # a batch of (s, a) rewards with as many runs as actions is still a batch when it says so
    four = torch.stack([cm.r, r, -cm.r, 2 * cm.r])
    assert four.shape[0] == cm.n_actions
    torch.testing.assert_close(epic_distance(four, cm.r, cm.P, g, sas=False)[:3], batch)
    # the (s, a) path's moments equal the full [*, S, A, S'] canonical tables'
    full = epic_distance(four.unsqueeze(-1).expand(*four.shape, cm.n_states), cm.r, cm.P, g, sas=True)
    torch.testing.assert_close(epic_distance(four, cm.r, cm.P, g, sas=False), full, rtol=0, atol=1e-12)


def test_time_to_accuracy_counts_an_undefined_value_as_not_reached():
    from cirl_rl.core.hooks import time_to_accuracy

    v = np.array([[np.nan, np.nan], [0.01, np.nan], [0.02, 0.01]])
    t = time_to_accuracy(v, np.array([0, 10, 20]), 0.05)
    assert t[0] == 10 and t[1] == 20
