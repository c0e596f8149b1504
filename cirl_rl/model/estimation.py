"""Occupancy measures estimated from trajectories (eq. (2.9), with the exit tail of §3.4.3).

Works on any TorchRL-layout TensorDict ``[*R, N, T]`` (a ``Collector`` batch, a
``TabularCollector`` batch, or saved demonstrations) with the keys ``observation``, ``action``,
``step_count``, ``("next", "observation")`` and ``("next", "terminated")``, plus an optional
boolean ``mask`` (False on padding steps). The trailing two dims ``N, T`` are summed over; the
leading dims ``*R`` are runs and stay.

The estimator is the discounted empirical measure

``mu_hat(s, a) = 1/E * sum_{valid steps} (1 - gamma) gamma^t 1(s_t = s, a_t = a)
               + 1/E * sum_{exit entries} gamma^(t+1) pi_exit(a | s_{t+1}) 1(s_{t+1} = s)``

where ``t`` is the step's ``step_count`` inside its episode and ``E`` the number of episodes that
start (``step_count == 0``) inside the batch. The second term gives the whole remaining
discounted mass ``(1 - gamma) sum_{k > t} gamma^k = gamma^(t+1)`` to the exit the episode
entered, because exits are absorbing (thesis's Gamma vector, eq. (3.1)). On trajectories that
end at an exit this is unbiased for the exact ``mu`` of eq. (2.2); a trajectory truncated at
``T`` steps misses the mass ``gamma^T``, so use a horizon with ``gamma^T`` negligible when the
exact measure is the target, or compare estimates made with the same ``max_steps``.
Episodes split across batches (auto-reset streams) are handled as a renewal-reward ratio:
every step counts with its own ``step_count``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

__all__ = ["cloned_policy", "discount_weights", "empirical_occupancy", "empirical_state_occupancy", "first_episode_mask"]


_POW: dict = {}


def _gamma_pow(gamma: float, dtype: torch.dtype, n: int) -> torch.Tensor:
    """``gamma^k`` for ``k = 0 .. n`` (cached; indexing beats ``pow`` on the hot path)."""
    key = (gamma, dtype)
    tab = _POW.get(key)
    if tab is None or tab.numel() <= n:
        tab = torch.pow(torch.tensor(gamma, dtype=torch.float64), torch.arange(max(n + 1, 256), dtype=torch.float64))
        tab = _POW[key] = tab.to(dtype)
    return tab


def discount_weights(td: TensorDictBase, gamma: float, max_steps: int | None = None,
                     dtype: torch.dtype = torch.float64, step_bound: int | None = None, check: bool = True):
    """Per-step weights of the estimator, with the Gamma vector of eq. (3.1) on exit steps.

    ``step_bound`` promises that every ``step_count`` is below it (a collector's ``max_steps``),
    which spares the hot path a reduction over ``step_count``.

    Returns:
        ``(w_step, w_exit, valid, n_episodes)``: ``w_step[*R, N, T] = (1 - gamma) gamma^t`` on valid
        steps, ``w_exit[*R, N, T] = gamma^(t+1)`` on steps that enter an exit, the validity mask,
        and ``n_episodes[*R]``.
    """
    t = td.get("step_count")
    if t.shape[-1:] == (1,) and t.ndim == td.ndim + 1:
        t = t.squeeze(-1)
    valid = td.get("mask", None)
    if max_steps is not None:
        inside = t < max_steps
        valid = inside if valid is None else valid.reshape(t.shape).bool() & inside
    elif valid is not None:
        valid = valid.reshape(t.shape).bool()
    term = td.get(("next", "terminated")).reshape(t.shape)
    if step_bound is not None:
        g = torch.index_select(_gamma_pow(gamma, dtype, int(step_bound)), 0, t.reshape(-1)).view(t.shape)
    else:
        n = int(max_steps) if max_steps is not None else int(t.max()) + 1
        g = torch.index_select(_gamma_pow(gamma, dtype, n), 0, t.reshape(-1).clamp_max(n)).view(t.shape)
    if valid is None:
        w_step = (1 - gamma) * g
        w_exit = torch.where(term, gamma * g, 0.0)
        n_ep = (t == 0).flatten(-2).sum(-1)
    else:
        term = term & valid
        w_step = torch.where(valid, (1 - gamma) * g, 0.0)
        w_exit = torch.where(term, gamma * g, 0.0)
        n_ep = ((t == 0) & valid).flatten(-2).sum(-1)
    if check and not n_ep.all():
        raise ValueError("empirical_occupancy: a run has no episode start (step_count == 0) in the batch; "
                         "pass whole trajectories (reset at step_count 0), or normalise=False for streams")
    return w_step, w_exit, valid, n_ep  # valid is None when every step counts


def _scatter(idx: torch.Tensor, w: torch.Tensor, size: int) -> torch.Tensor:
    """``out[*R, size]`` with ``out[r, idx] += w`` over the trailing two dims."""
    lead = idx.shape[:-2]
    out = torch.zeros(*lead, size, dtype=w.dtype)
    return out.scatter_add_(-1, idx.flatten(-2).long(), w.flatten(-2))


def empirical_state_occupancy(td: TensorDictBase, n_states: int, gamma: float,
                              max_steps: int | None = None, dtype: torch.dtype = torch.float64,
                        step_bound: int | None = None) -> torch.Tensor:
    """Normalised state occupancy ``sigma_hat[*R, S]`` (eq. (2.9) summed over actions, exit tail included)."""
    w_step, w_exit, _, n_ep = discount_weights(td, gamma, max_steps, dtype)
    s = td.get("observation").reshape(w_step.shape)
    s2 = td.get(("next", "observation")).reshape(w_step.shape)
    sigma = _scatter(s, w_step, n_states) + _scatter(s2, w_exit, n_states)
    return sigma / n_ep.unsqueeze(-1)


def empirical_occupancy(td: TensorDictBase, n_states: int, n_actions: int, gamma: float,
                        exit_action_probs: torch.Tensor | None = None,
                        max_steps: int | None = None, dtype: torch.dtype = torch.float64,
                        step_bound: int | None = None, normalise: bool = True, envs: int | None = None,
                        weights: torch.Tensor | None = None):
    """Normalised state-action occupancy ``mu_hat[*R, S, A]`` from trajectories: eq. (2.9) on the
    demonstrations, eq. (2.18) on the policy's batch (the Monte Carlo dual gradient).

    Args:
        td: TensorDict ``[*R, N, T]`` in the TorchRL layout (see the module docstring).
        n_states, n_actions: sizes ``S, A``.
        gamma: discount.
        exit_action_probs: ``[S, A]`` or ``[*R, S, A]`` action distribution given to the exit tail
            mass; default uniform (the soft-optimal policy at an absorbing exit whose reward does not
            depend on the action).
        max_steps: count only the first ``max_steps`` steps of each episode, to compare estimates
            made from trajectories of different lengths on the same footing.

        dtype: float64 (default) for scoring, float32 on the training hot path.
        step_bound: a known bound on ``step_count`` (a collector's ``max_steps``); skips a reduction.
        normalise: False returns ``(sum, n_episodes[*R])``, the discounted visits before the division
            by the episode starts (for streams, whose batches may hold no start: the trainer divides
            by a running mean of the starts instead).
        envs: count only the first ``envs`` trajectories of each run (``td[..., :envs, :]``, e.g. the
            on-policy envs of a batch whose last ones explore), without slicing the TensorDict.
        weights: ``[*R, N]`` a weight per trajectory (the budget calibration's tilt,
            :mod:`~cirl_rl.model.calibration`); the estimate is the weighted mean over episodes.

    Returns:
        ``mu_hat[*R, S, A]``. Sums to 1 when every episode ends in an exit.
    """
    if step_bound is not None and max_steps is None and exit_action_probs is None and weights is None:
        return _occupancy_numpy(td, n_states, n_actions, gamma, int(step_bound), dtype, normalise, envs)
    if envs is not None:
        td = td[..., :envs, :]
    w_step, w_exit, valid, n_ep = discount_weights(td, gamma, max_steps, dtype, step_bound, check=normalise)
    if weights is not None:
        q = weights.to(dtype).unsqueeze(-1)
        w_step, w_exit = w_step * q, w_exit * q
        t = td.get("step_count").reshape(w_step.shape)
        starts = (t == 0) if valid is None else (t == 0) & valid
        n_ep = (starts.to(dtype) * q).sum((-1, -2))
    s = td.get("observation").reshape(w_step.shape).long()
    a = td.get("action").reshape(w_step.shape).long()
    s2 = td.get(("next", "observation")).reshape(w_step.shape)
    mu = _scatter(s * n_actions + a, w_step, n_states * n_actions).unflatten(-1, (n_states, n_actions))
    tail = _scatter(s2, w_exit, n_states)  # [*R, S]
    if exit_action_probs is None:
        mu = mu + tail.unsqueeze(-1) / n_actions
    else:
        mu = mu + tail.unsqueeze(-1) * torch.as_tensor(exit_action_probs, dtype=dtype)
    if not normalise:
        return mu, n_ep
    return mu / n_ep.reshape(*n_ep.shape, 1, 1).to(dtype)


_NP_POW: dict = {}


def _occupancy_numpy(td: TensorDictBase, S: int, A: int, gamma: float, step_bound: int,
                     dtype: torch.dtype, normalise: bool = True, envs: int | None = None):
    """:func:`empirical_occupancy` on numpy views (the training hot path: a collector batch whose
    ``step_count`` is below ``step_bound``). Same estimator, a third of the per-op overhead of
    torch on arrays of a few thousand entries (``bench/bench_sgda.py``); tested equal to the torch path."""
    import numpy as np

    key = (gamma, step_bound)
    tab = _NP_POW.get(key)
    if tab is None:
        g = gamma ** np.arange(step_bound + 1, dtype=np.float64)
        tab = _NP_POW[key] = ((1 - gamma) * g, gamma * g)
    bs = tuple(td.batch_size)
    lead = bs[:-2]
    nR = int(np.prod(lead)) if lead else 1
    n = bs[-2] if envs is None else min(int(envs), bs[-2])

    def rows(x):  # [*R, N, T(, 1)] -> [nR, n * T]: the first n trajectories of each run
        x = x.numpy().reshape(nR, bs[-2], -1)
        return (x if n == bs[-2] else x[:, :n]).reshape(nR, -1)

    t = rows(td.get("step_count"))
    s = rows(td.get("observation"))
    a = rows(td.get("action"))
    s2 = rows(td.get(("next", "observation")))
    term = rows(td.get(("next", "terminated")))
    w_step, w_exit = tab[0][t], tab[1][t]
    w_exit *= term
    start = t == 0
    m = td.get("mask", None)
    if m is not None:
        m = rows(m)
        w_step *= m
        w_exit *= m
        start &= m
    n_ep = start.sum(-1)
    if normalise and not n_ep.all():
        raise ValueError("empirical_occupancy: a run has no episode start (step_count == 0) in the batch; "
                         "pass whole trajectories (reset at step_count 0), or normalise=False for streams")
    row = np.arange(nR).reshape(nR, 1) * S
    mu = np.bincount(((row + s) * A + a).ravel(), w_step.ravel(), minlength=nR * S * A).reshape(nR, S, A)
    tail = np.bincount((row + s2).ravel(), w_exit.ravel(), minlength=nR * S).reshape(nR, S, 1)
    mu += tail / A
    if normalise:
        mu /= n_ep.reshape(nR, 1, 1)
    out = torch.from_numpy(mu).view(*lead, S, A)
    out = out if dtype == torch.float64 else out.to(dtype)
    return out if normalise else (out, torch.from_numpy(n_ep).view(lead))


def first_episode_mask(td: TensorDictBase) -> torch.Tensor:
    """``mask[*, T]``: True up to and including the step that ends each row's first episode."""
    done = td.get(("next", "done")).squeeze(-1)
    before = torch.cumsum(done.to(torch.int64), dim=-1) - done.to(torch.int64)
    return before == 0


def cloned_policy(td: TensorDictBase, n_states: int, n_actions: int, weights: torch.Tensor | None = None
                  ) -> torch.Tensor:
    """The expert's policy cloned by counting, ``pi_hat(a | s) = n(s, a) / n(s)``, ``[*R, S, A]`` float64.

    ``n`` counts the valid steps (``mask``, if present) of the demonstrations ``td[*R, N, T]``;
    states the demonstrations never visit get the uniform policy. ``pi_hat`` is the
    maximum-likelihood estimate of the expert's policy, so the occupancy of ``pi_hat`` under the
    true dynamics is the maximum-likelihood estimate of the expert's occupancy when the dynamics
    are known or can be simulated (the ``cloned`` dual target, see ``docs/equations.md``). It keeps
    the demonstrations' information about the expert's *actions* and drops their start-state and
    transition sampling noise, which eq. (2.9) carries into the dual target. ``weights[*R, N]``: a weight per
    trajectory on its counts (the budget calibration, :mod:`~cirl_rl.model.calibration`).
    """
    s = td.get("observation")
    a = td.get("action").reshape(s.shape)
    lead = s.shape[:-2]
    m = td.get("mask", None)
    ones = torch.ones(s.shape, dtype=torch.float64) if m is None else m.reshape(s.shape).to(torch.float64)
    if weights is not None:
        ones = ones * weights.to(torch.float64).unsqueeze(-1)
    idx = (s.long() * n_actions + a.long()).reshape(*lead, -1)
    n = torch.zeros(*lead, n_states * n_actions, dtype=torch.float64)
    n = n.scatter_add_(-1, idx, ones.reshape(*lead, -1)).unflatten(-1, (n_states, n_actions))
    ns = n.sum(-1, keepdim=True)
    return torch.where(ns > 0, n / torch.where(ns > 0, ns, 1.0), torch.full_like(n, 1.0 / n_actions))
