"""Eq. (2.9) with the exit tail: consistent, and the L1 error shrinks like 1/sqrt(N)."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from cirl_rl import exact
from cirl_rl.estimation import empirical_occupancy, empirical_state_occupancy
from cirl_rl.experiment import sample_demonstrations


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
