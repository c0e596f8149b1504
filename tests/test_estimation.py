"""Eq. (2.9) with the exit tail: consistent, and the L1 error shrinks like 1/sqrt(N)."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from cirl_rl.app.experiment import sample_demonstrations
from cirl_rl.model import exact
from cirl_rl.model.estimation import empirical_occupancy, empirical_state_occupancy


def _exact_soft(cmdp, beta=0.1):
    pi = exact.soft_value_iteration(cmdp.P, cmdp.r, cmdp.gamma, beta).pi
    return pi, exact.occupancy(cmdp.P, cmdp.nu0, pi, cmdp.gamma)


def test_hand_computed_trajectory():
    # one episode: s=0 -a1-> s=1 -a0-> exit 2 ; gamma 0.5, A = 2
    td = TensorDict({
        "observation": torch.tensor([[0, 1, 2]]), "action": torch.tensor([[1, 0, 0]]),
        "step_count": torch.tensor([[[0], [1], [2]]]),
        "mask": torch.tensor([[True, True, False]]),
        ("next", "observation"): torch.tensor([[1, 2, 2]]),
        ("next", "terminated"): torch.tensor([[[False], [True], [False]]]),
    }, batch_size=[1, 3])
    mu = empirical_occupancy(td, 3, 2, gamma=0.5)
    expected = torch.zeros(3, 2, dtype=torch.float64)
    expected[0, 1] = 0.5          # (1 - g) g^0
    expected[1, 0] = 0.25         # (1 - g) g^1
    expected[2, :] = 0.25 / 2     # tail g^2 split over the actions at the exit
    torch.testing.assert_close(mu, expected)
    assert mu.sum().item() == pytest.approx(1.0)
    torch.testing.assert_close(empirical_state_occupancy(td, 3, 0.5), expected.sum(-1))


def test_max_steps_truncates_like_a_shorter_horizon():
    td = TensorDict({
        "observation": torch.tensor([[0, 1, 1]]), "action": torch.tensor([[0, 0, 0]]),
        "step_count": torch.tensor([[[0], [1], [2]]]),
        ("next", "observation"): torch.tensor([[1, 1, 2]]),
        ("next", "terminated"): torch.tensor([[[False], [False], [True]]]),
    }, batch_size=[1, 3])
    mu = empirical_occupancy(td, 3, 1, gamma=0.5, max_steps=2)
    torch.testing.assert_close(mu[:, 0], torch.tensor([0.5, 0.25, 0.0], dtype=torch.float64))


def test_consistency_one_over_sqrt_n(cmdp6):
    """Mean L1 error at N and 16 N: ratio close to 4 (1/sqrt(N)); both far above the truncation bias."""
    pi, mu = _exact_soft(cmdp6)
    errs = {}
    for n in (250, 4000):
        e = []
        for seed in range(6):
            td = sample_demonstrations(cmdp6, pi, n, horizon=120, seed=seed)
            e.append((empirical_occupancy(td, 36, 4, cmdp6.gamma) - mu).abs().sum().item())
        errs[n] = float(np.mean(e))
    ratio = errs[250] / errs[4000]
    assert 2.8 < ratio < 5.5, (errs, ratio)
    assert errs[4000] < 0.05


def test_runs_dimension(cmdp6):
    pi, mu = _exact_soft(cmdp6)
    td = sample_demonstrations(cmdp6, pi, 500, horizon=60, seed=3, runs=3)
    assert td.batch_size == torch.Size([3, 500, 60])
    m = empirical_occupancy(td, 36, 4, cmdp6.gamma)
    assert m.shape == (3, 36, 4)
    # runs are different samples but each estimates the same measure
    assert not torch.equal(m[0], m[1])
    assert ((m - mu).abs().sum((-1, -2)) < 0.2).all()


# ----------------------------------------------------------------------------- the cloned dual target
def test_cloned_policy_counts_valid_steps_and_is_uniform_where_unvisited():
    from cirl_rl.model.estimation import cloned_policy

    td = TensorDict({
        "observation": torch.tensor([[0, 0, 0, 1]]), "action": torch.tensor([[1, 1, 0, 0]]),
        "mask": torch.tensor([[True, True, True, False]]),   # the last step is padding
    }, batch_size=[1, 4])
    pi = cloned_policy(td, n_states=3, n_actions=2)
    torch.testing.assert_close(pi, torch.tensor([[1 / 3, 2 / 3], [0.5, 0.5], [0.5, 0.5]], dtype=torch.float64))


def test_simulated_occupancy_is_consistent(cmdp6):
    from cirl_rl.tabular.collectors import simulated_occupancy

    pi, mu = _exact_soft(cmdp6)
    est = simulated_occupancy(cmdp6, pi.expand(2, -1, -1), n_transitions=400_000, max_steps=100, seed=3, n_envs=500)
    assert est.shape == (2, cmdp6.n_states, cmdp6.n_actions)
    l1 = (est - mu).abs().sum((-1, -2))
    assert (l1 < 0.02).all(), l1                # 400k transitions: ~0.005
    assert not torch.equal(est[0], est[1])      # the runs are sampled independently


def test_cloned_target_is_closer_to_the_expert_than_eq_2_9(cmdp6):
    """The cloned target keeps the action information and drops the start and transition noise:
    with 1000 demonstrations per run it is nearer the exact expert occupancy than eq. (2.9)."""
    from cirl_rl.model.estimation import cloned_policy

    pi, mu = _exact_soft(cmdp6)
    demos = sample_demonstrations(cmdp6, pi, 1000, horizon=100, seed=5, runs=6)
    emp = empirical_occupancy(demos, cmdp6.n_states, cmdp6.n_actions, cmdp6.gamma)
    cloned = exact.occupancy(cmdp6.P, cmdp6.nu0, cloned_policy(demos, cmdp6.n_states, cmdp6.n_actions), cmdp6.gamma)
    e_emp, e_cl = (emp - mu).abs().sum((-1, -2)), (cloned - mu).abs().sum((-1, -2))
    assert e_cl.mean() < 0.5 * e_emp.mean(), (e_cl, e_emp)


@pytest.mark.parametrize("masked", [False, True])
def test_numpy_hot_path_equals_the_torch_estimator(cmdp6, masked):
    """``step_bound`` selects the numpy path the trainer uses; it must equal the general one."""
    from cirl_rl.tabular.collectors import TabularCollector

    pi, _ = _exact_soft(cmdp6, beta=1.0)
    col = TabularCollector(cmdp6, pi.expand(3, -1, -1).clone(), batch_size=[3, 30], frames_per_batch=10,
                           max_steps=25, seed=2, minimal=True)
    for _ in range(4):  # streams: later batches start mid-episode
        td = col.next()
        if masked:
            td.set("mask", torch.rand(td.batch_size, generator=torch.Generator().manual_seed(1)) < 0.8)
            td["step_count"][..., 0, :] = 0  # every run keeps an episode start
            td["mask"][..., 0] = True
        fast = empirical_occupancy(td, cmdp6.n_states, cmdp6.n_actions, cmdp6.gamma, step_bound=25)
        ref = empirical_occupancy(td, cmdp6.n_states, cmdp6.n_actions, cmdp6.gamma)
        torch.testing.assert_close(fast, ref)
        f32 = empirical_occupancy(td, cmdp6.n_states, cmdp6.n_actions, cmdp6.gamma, step_bound=25,
                                  dtype=torch.float32)
        assert f32.dtype == torch.float32


def test_unnormalised_estimate_returns_sums_and_starts(cmdp6):
    pi, _ = _exact_soft(cmdp6, beta=1.0)
    demos = sample_demonstrations(cmdp6, pi, 50, horizon=40, seed=1, runs=2)
    mu = empirical_occupancy(demos, cmdp6.n_states, cmdp6.n_actions, cmdp6.gamma)
    total, n = empirical_occupancy(demos, cmdp6.n_states, cmdp6.n_actions, cmdp6.gamma, normalise=False)
    assert n.tolist() == [50, 50]
    torch.testing.assert_close(total / n.view(2, 1, 1), mu)
