"""Scores of a learned reward and policy, as in the thesis's Table 4.2 (§4.1.4). Batched over ``[*]``.

All occupancies are normalised (eq. (2.2)); constraint values are in occupancy units,
``Psi^T mu`` against the budget ``(1 - gamma) b``.
"""

from __future__ import annotations

import torch

from .exact import as64, constraint_values, occupancy, soft_policy_iteration

__all__ = ["best_response_l1", "canonical_reward", "constraint_violation", "epic_distance", "occupancy_l1",
           "reward_distance", "reward_gap", "state_reward"]


def reward_gap(mu_pi, mu_E, r_E) -> torch.Tensor:
    """``E_{mu^pi}[r_E] - E_{mu_E}[r_E] = r_E^T (mu^pi - mu_E)``, ``[*]``.

    Args:
        mu_pi: ``[*, S, A]`` occupancy of the learned policy. mu_E: ``[S, A]`` or ``[*, S, A]`` expert's.
        r_E: ``[S, A]`` the expert's (true) reward.
    """
    return ((as64(mu_pi) - as64(mu_E)) * as64(r_E)).sum((-1, -2))


def occupancy_l1(mu_pi, mu_E) -> torch.Tensor:
    """``||mu^pi - mu_E||_1`` over all state-action pairs, ``[*]``."""
    return (as64(mu_pi) - as64(mu_E)).abs().sum((-1, -2))


def state_reward(r) -> torch.Tensor:
    """A state reward ``[*, S]`` from ``[*, S, A]`` by averaging over actions (exact for state-only rewards)."""
    return as64(r).mean(-1)


def reward_distance(r, r_E) -> torch.Tensor:
    """Reward distance up to a constant: ``min_k ||r - (r_E + k 1)||_2``, ``[*]``.

    The minimiser is ``k = mean(r - r_E)``, so this is the norm of the centred difference. Pass
    ``[*, S]`` state vectors (for state-only reward features, as the thesis's Figs. 4.3 and 4.6
    show rewards) or ``[*, S, A]`` state-action vectors; the trailing dims are flattened.
    """
    r, r_E = as64(r), as64(r_E)
    nd = r_E.ndim
    d = (r - r_E).flatten(-nd)
    return (d - d.mean(-1, keepdim=True)).norm(dim=-1)


def constraint_violation(mu_pi, Psi, b, gamma: float) -> torch.Tensor:
    """``max_k (Psi_k^T mu^pi - (1 - gamma) b_k)_+``, ``[*]`` (0 when there are no constraints)."""
    c = constraint_values(mu_pi, Psi) - (1 - gamma) * as64(b)
    if c.shape[-1] == 0:
        return torch.zeros(c.shape[:-1], dtype=torch.float64)
    return c.clamp_min(0).max(-1).values


def best_response_l1(P, nu0, r, mu_E, gamma: float, beta: float) -> torch.Tensor:
    """``||mu(pi*_r) - mu_E||_1``, ``[*]``: how far the soft-optimal policy of the learned Lagrangian
    reward ``r = Phi w - Psi xi`` (eq. (2.3); ``pi*`` by eq. (2.5)-(2.7)) is from the expert.

    This is the IRL criterion itself: 0 iff the expert is soft-optimal for what was learned. The
    learned *policy* can match ``mu_E`` while this stays large, when the policy is not the best
    response to the learned reward (a stale critic, ``docs/equations.md``).

    Args:
        P: ``[S, A, S']``. nu0: ``[S]``. r: ``[*, S, A]`` the learned shaped reward.
        mu_E: ``[S, A]`` or ``[*, S, A]``. gamma, beta: discount and the learner's temperature.
    """
    pi = soft_policy_iteration(P, r, gamma, beta).pi
    return occupancy_l1(occupancy(P, nu0, pi, gamma), mu_E)


def _reads_as_sas(r: torch.Tensor, S: int, A: int) -> bool:
    """Whether ``r`` reads as a reward of ``(s, a, s')``: trailing dims ``(S, A, S)``, and not a lone ``[S, A]``-shaped
    3-D batch (``sas=None`` in :func:`canonical_reward` and :func:`epic_distance`)."""
    return r.ndim >= 3 and tuple(r.shape[-3:]) == (S, A, S) and not (r.ndim == 3 and tuple(r.shape[-2:]) == (S, A))


def canonical_reward(r, gamma: float, n_states: int, n_actions: int, sas: bool | None = None) -> torch.Tensor:
    """EPIC's canonically shaped reward (Gleave et al., 2021, "Quantifying Differences in Reward Functions", Def. 4.1)
    with uniform ``D_S`` and ``D_A``, ``[*, S, A, S']``::

        C(R)(s, a, s') = R(s, a, s') + E[gamma R(s', A, S') - R(s, A, S') - gamma R(S, A, S')],  S, S' ~ U(S), A ~ U(A)

    ``C(R + gamma Phi(s') - Phi(s)) = C(R)`` for every potential ``Phi``: the shaping that IRL cannot identify
    (``docs/results.md``: the recovered reward is ``beta log pi + xi Psi + Phi - gamma P Phi``) is removed.
    ``r``: ``[*, S, A]`` (a reward of ``(s, a)``, ``sas=False``) or ``[*, S, A, S']`` (``sas=True``). ``None`` reads
    the shape, ``(s, a, s')`` when the trailing dims are ``(S, A, S)``; a batch ``[R, S, A]`` with ``R = S`` and
    ``A = S`` would be read so, so callers with batches pass ``sas`` (the library's do).
    """
    r = as64(r)
    S, A = int(n_states), int(n_actions)
    if sas is None:
        sas = _reads_as_sas(r, S, A)
    if not sas:
        if tuple(r.shape[-2:]) != (S, A):
            raise ValueError(f"canonical_reward: a reward of (s, a) must be [*, {S}, {A}], got {list(r.shape)}")
        r = r.unsqueeze(-1).expand(*r.shape, S)                              # R(s, a) for every s'
    elif tuple(r.shape[-3:]) != (S, A, S):
        raise ValueError(f"canonical_reward: a reward of (s, a, s') must be [*, {S}, {A}, {S}], got {list(r.shape)}")
    m = r.mean((-2, -1))                                                     # [*, S]: E_{A, S'} R(s, A, S')
    g = float(gamma)
    return r + g * m[..., None, None, :] - m[..., :, None, None] - g * m.mean(-1)[..., None, None, None]


def epic_distance(r, r_ref, P, gamma: float, sas: bool | None = None) -> torch.Tensor:
    """EPIC pseudometric (Gleave et al., 2021, Def. 4.2) between rewards ``r`` and ``r_ref``, ``[*]`` in ``[0, 1]``.

    The Pearson distance ``sqrt((1 - rho) / 2)`` of the canonical rewards (:func:`canonical_reward`) over the
    coverage distribution ``s ~ U(S)``, ``a ~ U(A)``, ``s' ~ P(.|s, a)`` (the exact model, uniform coverage). It is
    invariant to potential shaping and to positive scaling (the true reward, shaped by any ``Phi`` and scaled,
    scores 0; a random reward about 0.7), where the thesis's distance (:func:`reward_distance`) is neither: a
    recovered reward that differs from ``r_E`` by a potential is at distance 0 here, however far in L2.
    A reward whose canonical form is constant (the zero reward) has no correlation: NaN.

    Args:
        r: ``[*, S, A]``, or ``[*, S, A, S']`` with ``sas=True`` (``canonical_reward`` for the inference).
        r_ref: ``[S, A]`` or ``[S, A, S']`` (read alone). P: ``[S, A, S']``. gamma: the discount.
    """
    P = as64(P)
    S, A = P.shape[0], P.shape[1]
    r, r_ref = as64(r), as64(r_ref)
    if sas is None:
        sas = _reads_as_sas(r, S, A)
    if not sas and r_ref.ndim == 2:
        return _epic_state_action(r, r_ref, P, float(gamma))
    w = P / (S * A)                                                          # coverage weights, sum 1
    x, y = canonical_reward(r, gamma, S, A, sas), canonical_reward(r_ref, gamma, S, A, r_ref.ndim == 3)
    x, y = torch.broadcast_tensors(x, y)

    def centred(z):
        return z - (w * z).sum((-3, -2, -1), keepdim=True)

    x, y = centred(x), centred(y)
    cov = (w * x * y).sum((-3, -2, -1))
    var = (w * x * x).sum((-3, -2, -1)) * (w * y * y).sum((-3, -2, -1))
    tiny = 1e-24 * (1.0 + (w * x.abs()).sum((-3, -2, -1)) * (w * y.abs()).sum((-3, -2, -1))) ** 2
    rho = torch.where(var > tiny, cov / var.clamp_min(1e-300).sqrt(), torch.full_like(cov, float("nan")))
    return ((1.0 - rho.clamp(-1.0, 1.0)) / 2.0).sqrt()


def _epic_state_action(r: torch.Tensor, r_ref: torch.Tensor, P: torch.Tensor, g: float) -> torch.Tensor:
    """:func:`epic_distance` for rewards of ``(s, a)`` without the ``[*, S, A, S']`` tables (the lab maze's are 80 MB
    for 10 runs). Their canonical form is ``u(s, a) + gamma m(s')`` (a constant dropped), ``m(s) = mean_a R(s, a)``,
    ``u = R - m(s)``; under the coverage ``U(S) U(A) P`` every moment is a mean over ``(s, a)`` of ``u`` and of ``P``
    applied to ``m``: ``E[x y] = E[u u'] + gamma E[u (P m')] + gamma E[u' (P m)] + gamma^2 E[P (m m')]``."""
    S, A = P.shape[0], P.shape[1]
    Pf = P.reshape(S * A, S)

    def parts(x):
        m = x.mean(-1)                                                       # [*, S]
        return (x - m.unsqueeze(-1)).flatten(-2), m                          # u [*, S A], m [*, S]

    def apply(z):                                                            # (P z)(s, a), [*, S A]
        return z @ Pf.T

    u, m = parts(r)
    u2, m2 = parts(r_ref)
    Pm, Pm2 = apply(m), apply(m2)
    ex, ey = u.mean(-1) + g * Pm.mean(-1), u2.mean(-1) + g * Pm2.mean(-1)

    def second(a, Pb, b, Pa, mb, ma):
        return (a * b).mean(-1) + g * (a * Pb).mean(-1) + g * (b * Pa).mean(-1) + g * g * apply(ma * mb).mean(-1)

    cov = second(u, Pm2, u2, Pm, m2, m) - ex * ey
    vx = second(u, Pm, u, Pm, m, m) - ex * ex
    vy = second(u2, Pm2, u2, Pm2, m2, m2) - ey * ey
    var = (vx * vy).clamp_min(0.0)
    scale = (u.abs().mean(-1) + g * m.abs().mean(-1)) * (u2.abs().mean(-1) + g * m2.abs().mean(-1))
    rho = torch.where(var > 1e-24 * (1.0 + scale) ** 2, cov / var.clamp_min(1e-300).sqrt(),
                      torch.full_like(cov, float("nan")))
    return ((1.0 - rho.clamp(-1.0, 1.0)) / 2.0).sqrt()
