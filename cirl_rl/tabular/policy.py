"""``TabularPolicy``: a softmax policy table ``pi[*R, S, A]`` held in log space, as a TensorDict module.

The policy every tabular algorithm hands to the sampling side: soft value iteration writes
``log pi = (Q - V) / beta`` (eq. (2.5)) into it, :class:`~cirl_rl.tabular.env.TabularEnv` via
TorchRL's ``Collector`` or :class:`~cirl_rl.tabular.collectors.TabularCollector` samples from it.

Run dimensions. ``log_probs`` has shape ``[*R, S, A]``; a tensordict with batch ``[*R, *N]``
(e.g. an env with ``batch_size=[R, N]``) is served by run ``r`` in its leading dims and the
remaining dims ``*N`` broadcast. ``R = []`` (a ``[S, A]`` table) is one policy shared by all envs.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> pi = TabularPolicy.uniform(R=3, S=36, A=4)
    >>> td = TensorDict({"observation": torch.zeros(3, 20, dtype=torch.int64)}, batch_size=[3, 20])
    >>> pi(td)["action"].shape
    torch.Size([3, 20])
    >>> pi.probs().shape
    torch.Size([3, 36, 4])
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, TensorDictModuleBase
from tensordict.nn.probabilistic import interaction_type

__all__ = ["TablePolicyState", "TablePolicyUpdate", "TabularPolicy"]

_GREEDY_TYPES = (InteractionType.MODE, InteractionType.DETERMINISTIC, InteractionType.MEAN,
                 InteractionType.MEDIAN)


def _normalise(log_probs: torch.Tensor) -> torch.Tensor:
    lp = torch.as_tensor(log_probs)
    if not lp.is_floating_point():
        lp = lp.to(torch.get_default_dtype())
    if lp.ndim < 2:
        raise ValueError(f"TabularPolicy: log_probs must have shape [*R, S, A], got {tuple(lp.shape)}")
    if torch.isnan(lp).any():
        raise ValueError("TabularPolicy: log_probs contains NaN; pass finite log-probabilities "
                         "(-inf for impossible actions)")
    z = torch.logsumexp(lp, dim=-1, keepdim=True)
    if not torch.isfinite(z).all():
        bad = (~torch.isfinite(z)).nonzero()[0].tolist()[:-1]
        raise ValueError(f"TabularPolicy: row {bad} of log_probs has no finite entry (or +inf); every state needs "
                         f"at least one action with finite log-probability")
    return (lp - z).detach()


class TabularPolicy(TensorDictModuleBase):
    """Tabular stochastic policy ``pi(a | s)`` with optional run dims, sampled from log-probabilities.

    ``explore_eps``/``explore_envs`` make the last envs of a batch act with ``(1 - eps) pi + eps / A``:
    the exploring trajectories the Q step of eq. (2.17) also reads (``docs/equations.md``).

    Args:
        log_probs: ``[*R, S, A]`` log-probabilities (normalised on the way in; ``-inf`` marks an
            impossible action). Its dtype is kept (float32 or float64).
        deterministic: if True, act greedily (``argmax_a pi(a|s)``). The policy is also greedy
            inside ``tensordict.nn.set_interaction_type`` / torchrl ``set_exploration_type`` with
            ``MODE``, ``DETERMINISTIC``, ``MEAN`` or ``MEDIAN``.
        return_log_prob: also write ``log pi(a_t | s_t)`` under ``log_prob_key``.
        log_prob_key: where to write it. The default ``"action_log_prob"`` is what TorchRL 0.14
            losses read (e.g. ``PPOLoss.tensor_keys.sample_log_prob`` resolves to it); pass
            ``"sample_log_prob"`` for the older name.
        observation_key: the state-index key read (``"observation"``).
        action_key: the action-index key written (``"action"``).
        generator: optional ``torch.Generator`` for the action draws (default: torch's global RNG).
        explore_eps: exploration of the *behaviour*: exploring envs act with
            ``(1 - eps) pi + eps / A`` (the distribution of TorchRL's ``EGreedyModule`` at that
            ``eps``), while ``log_probs`` stays the target policy ``pi``. 0: off. A float, or one
            value per run ``[R]`` (a list, array or tensor; held as a float64 array).
        explore_envs: which envs explore: the last ``explore_envs`` along the tensordict's last
            batch dim (``None``: all). SGDA-CIRL feeds them to the Q step only, so the critic
            sees every action while the occupancy estimates stay on-policy.

    Attributes:
        log_probs: the ``[*R, S, A]`` normalised table (a buffer: in ``state_dict``, moves with ``.to``).
        in_keys / out_keys: ``[observation_key]`` / ``[action_key]`` (+ ``log_prob_key``).

    Raises:
        ValueError: on NaN or all ``-inf`` rows, or when the tensordict's leading batch dims do
            not match the run dims ``R`` (the message says how to fix it).
    """

    def __init__(self, log_probs: torch.Tensor, *, deterministic: bool = False, return_log_prob: bool = False,
                 log_prob_key: str = "action_log_prob", observation_key: str = "observation",
                 action_key: str = "action", generator: torch.Generator | None = None,
                 explore_eps: float = 0.0, explore_envs: int | None = None):
        super().__init__()
        eps = np.asarray(explore_eps.detach().cpu() if torch.is_tensor(explore_eps) else explore_eps, dtype=np.float64)
        if eps.ndim > 1 or not ((eps >= 0.0) & (eps <= 1.0)).all():
            raise ValueError(f"TabularPolicy: explore_eps must be in [0, 1] (a float or one value per run), "
                             f"got {explore_eps}")
        if explore_envs is not None and int(explore_envs) < 0:
            raise ValueError(f"TabularPolicy: explore_envs must be >= 0 or None (all envs), got {explore_envs}")
        self.explore_eps = float(eps) if eps.ndim == 0 else eps
        self.explore_envs = None if explore_envs is None else int(explore_envs)
        self.register_buffer("log_probs", _normalise(log_probs))
        self.deterministic = bool(deterministic)
        self.return_log_prob = bool(return_log_prob)
        self.log_prob_key = log_prob_key
        self.observation_key = observation_key
        self.action_key = action_key
        self.generator = generator
        self.in_keys = [observation_key]
        self.out_keys = [action_key] + ([log_prob_key] if return_log_prob else [])

    # ------------------------------------------------------------------ constructors
    @classmethod
    def uniform(cls, R: int | Sequence[int] | None = None, S: int = 1, A: int = 1, *,
                dtype: torch.dtype = torch.float32, **kwargs) -> TabularPolicy:
        """The uniform policy, ``log_probs[*R, S, A] = -log A``; ``R=None`` (or ``()``) for no run dims."""
        R = () if R is None else ((R,) if isinstance(R, int) else tuple(R))
        return cls(torch.full((*R, S, A), -torch.log(torch.tensor(float(A))).item(), dtype=dtype), **kwargs)

    @classmethod
    def from_probs(cls, probs: torch.Tensor, **kwargs) -> TabularPolicy:
        """From probabilities ``pi[*R, S, A]`` (rows renormalised; zeros become ``-inf``)."""
        p = torch.as_tensor(probs)
        if (p < 0).any():
            raise ValueError("TabularPolicy.from_probs: probs has negative entries; pass probabilities >= 0")
        return cls(torch.log(p if p.is_floating_point() else p.to(torch.get_default_dtype())), **kwargs)

    # ------------------------------------------------------------------ table access
    @property
    def run_shape(self) -> torch.Size:
        """The run dims ``R`` (``torch.Size([])`` for a shared policy)."""
        return self.log_probs.shape[:-2]

    @property
    def n_states(self) -> int:
        return self.log_probs.shape[-2]

    @property
    def n_actions(self) -> int:
        return self.log_probs.shape[-1]

    def probs(self) -> torch.Tensor:
        """``pi[*R, S, A] = exp(log_probs)``."""
        return self.log_probs.exp()

    def set_log_probs(self, log_probs: torch.Tensor) -> TabularPolicy:
        """Replace the table (normalised; the run dims may change). Returns ``self``."""
        self.log_probs = _normalise(log_probs).to(self.log_probs.device)
        return self

    def set_probs(self, probs: torch.Tensor) -> TabularPolicy:
        """Replace the table from probabilities ``[*R, S, A]``. Returns ``self``."""
        return self.set_log_probs(torch.log(torch.as_tensor(probs)))

    # ------------------------------------------------------------------ acting
    def _rows(self, obs: torch.Tensor) -> torch.Tensor:
        """``log pi(. | obs)`` with shape ``[*obs.shape, A]``."""
        R = self.run_shape
        if obs.shape[: len(R)] != R:
            raise ValueError(
                f"TabularPolicy: log_probs has run dims R={list(R)} but the tensordict batch is "
                f"{list(obs.shape)}; its leading dims must equal R (build the env with "
                f"batch_size=[{', '.join(map(str, R))}, N]) or use a [S, A] policy shared by all envs")
        S, A = self.log_probs.shape[-2:]
        lp = self.log_probs.reshape(-1, S, A)
        o = obs.reshape(lp.shape[0], -1)
        run = torch.arange(lp.shape[0], device=o.device).unsqueeze(-1)
        return lp[run, o].reshape(*obs.shape, A)

    def behaviour_probs(self, probs):
        """The exploring behaviour ``(1 - eps) pi + eps / A`` of target probabilities ``probs[..., A]`` (a tensor
        or a numpy array). With one ``eps`` per run, ``probs`` has the run dim in front, ``[R, ..., A]``."""
        eps = self.explore_eps
        if isinstance(eps, float):
            return probs * (1.0 - eps) + eps / probs.shape[-1]
        shape = (-1,) + (1,) * (probs.ndim - 1)
        keep, add = (1.0 - eps).reshape(shape), (eps / probs.shape[-1]).reshape(shape)  # float64, as the scalar's
        if torch.is_tensor(probs):
            keep, add = (torch.from_numpy(x).to(probs.dtype).to(probs.device) for x in (keep, add))
        else:
            keep, add = keep.astype(probs.dtype, copy=False), add.astype(probs.dtype, copy=False)
        return probs * keep + add

    def explores(self) -> bool:
        """True if some envs act with the exploring behaviour (``explore_eps > 0``, not greedy)."""
        return bool(np.any(self.explore_eps > 0)) and self.explore_envs != 0 and not self.is_greedy()

    def _explore_rows(self, rows: torch.Tensor) -> torch.Tensor:
        """``log`` of the behaviour rows: the exploring envs (trailing ``explore_envs`` of the last
        batch dim, all if None) mixed with the uniform, the others ``pi`` itself."""
        mixed = self.behaviour_probs(rows.exp()).log()
        n = self.explore_envs
        if n is None or rows.ndim < 2 or n >= rows.shape[-2]:
            return mixed
        env = torch.arange(rows.shape[-2], device=rows.device) >= rows.shape[-2] - n
        return torch.where(env.unsqueeze(-1), mixed, rows)

    def is_greedy(self) -> bool:
        """True if actions are argmax (``deterministic`` or a greedy interaction type is set)."""
        return self.deterministic or interaction_type() in _GREEDY_TYPES

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Read ``observation[*B]``, write ``action[*B]`` (int64) and optionally its log-probability."""
        obs = tensordict.get(self.observation_key)
        if obs.dtype not in (torch.int64, torch.int32, torch.int16, torch.uint8):
            raise TypeError(f"TabularPolicy: '{self.observation_key}' must hold integer state indices, got {obs.dtype}")
        rows = self._rows(obs.long())
        if self.explores():
            rows = self._explore_rows(rows)
        if self.is_greedy():
            a = rows.argmax(-1)
        else:
            # inverse cdf: one float64 uniform per env, compare with the first A - 1 cumulative sums
            cdf = rows.to(torch.float64).exp().cumsum(-1)[..., :-1]
            u = torch.rand(obs.shape, generator=self.generator, dtype=torch.float64, device=obs.device)
            a = (u.unsqueeze(-1) >= cdf).sum(-1)
        tensordict.set(self.action_key, a)
        if self.return_log_prob:  # the behaviour's log-probability (the target's where no env explores)
            tensordict.set(self.log_prob_key, rows.gather(-1, a.unsqueeze(-1)).squeeze(-1))
        return tensordict

    def extra_repr(self) -> str:
        return (f"R={list(self.run_shape)}, S={self.n_states}, A={self.n_actions}, dtype={self.log_probs.dtype}, "
                f"deterministic={self.deterministic}"
                + (f", explore_eps={np.round(self.explore_eps, 6).tolist()}, explore_envs={self.explore_envs}"
                   if np.any(self.explore_eps) else ""))


class TablePolicyUpdate:
    """The tabular policy update: ``log pi <- step(log pi, critic.policy_q())``, NPG (eq. (2.10), (2.20)) or
    soft policy iteration (eq. (2.5), (2.24)) on the critic's soft Q, in place. ``step`` is the policy step of
    ``loss.policy`` (its ``set_eta`` is the schedule's entry point for ``eta_pi``)."""

    def __init__(self, step):
        self.step = step

    def __call__(self, policy, critic) -> dict:
        log_pi = policy.log_probs
        log_pi.copy_(self.step(log_pi, critic.policy_q()))
        return {}


class TablePolicyState:
    """A tabular policy in a checkpoint (``kind: "table"``): ``policy_log_probs[R, S, A]``, the critic's ``Q`` and
    the averaged ``policy_avg_probs``, where :func:`cirl_rl.model.checkpoint.load_checkpoint` and the robot read them."""

    kind = "table"

    def save(self, policy, critic, averager) -> dict:
        return {"Q": critic.policy_q().clone(), "policy_log_probs": policy.log_probs.detach().clone(),
                "policy_avg_probs": averager.avg["policy"].clone()}

    def load(self, policy, st: dict) -> None:
        policy.log_probs.copy_(st["policy_log_probs"])

