"""SAC-CIRL's critic and policy pieces: SAC's losses (:mod:`.sac_losses`) on the learned Lagrangian reward.

The primal player of SGDA-CIRL (Algorithm 2) with neural function classes: the critic step is
``qvalue_v2_loss`` (soft TD on two Q networks with ``SoftUpdate`` targets, the continuous analogue
of eq. (2.14)-(2.17)), the policy step ``actor_loss`` (the soft policy improvement that NPG
approximates in the tabular case, eq. (2.10)), and the entropy temperature is fixed to the learner's
``beta`` (``sac.alpha``), the temperature of the maximum-entropy IRL objective, so the runs do not share a
learned temperature.

The reward a minibatch trains on is relabelled when it is sampled, since ``w`` and ``xi`` move
(:class:`LagrangianRelabel`): the replay buffer keeps positions, costs and terminations, never rewards.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict

from ..core.contracts import Critic

__all__ = ["ExpertTransitions", "LagrangianRelabel", "SACActorStep", "SACCritic", "TrueRewardRelabel"]

#: the keys a minibatch needs: SACLoss's and the relabelling's
MINIBATCH_KEYS = ("observation", "action", "cell", ("next", "observation"), ("next", "cell"),
                  ("next", "constraint_cost"), ("next", "terminated"), ("next", "done"), ("next", "env_reward"))


class ExpertTransitions:
    """The demonstrations' valid steps as a flat table of transitions ``[M]``, drawn ``[R, B_E]`` per run.

    A share ``sac.expert_fraction`` of every minibatch comes from here (the expert's transitions, relabelled
    with the current reward like the policy's): the critic learns the value of the expert's path from the
    start, as in SQIL and RLPD's symmetric sampling, while ``phi_pi`` stays the policy's own (the estimator
    reads only its episodes). Seeded by ``generator``.
    """

    def __init__(self, demos: TensorDict, generator: torch.Generator, action_repeat: int = 1, gamma: float = 1.0):
        if action_repeat > 1:
            demos = macro_steps(demos, int(action_repeat), float(gamma))
        valid = demos["mask"].bool() if "mask" in demos.keys() else torch.ones(demos.shape, dtype=torch.bool)
        flat = demos[valid]
        flat.set(("next", "env_reward"), flat["next", "reward"])
        self.data = flat.select(*MINIBATCH_KEYS, strict=False).contiguous()
        self.data["action"] = self.data["action"].to(torch.float32)
        self.generator = generator

    def sample(self, runs: int, n: int) -> TensorDict:
        idx = torch.randint(self.data.shape[0], (runs, n), generator=self.generator)
        return self.data[idx]


def macro_steps(demos: TensorDict, k: int, gamma: float) -> TensorDict:
    """10 Hz demonstrations ``[n, T]`` as env steps of ``k`` physics steps ``[n, ceil(T / k)]``: the state and
    action at the first step of each block, the next state at its last valid step, the cost and reward summed
    with ``gamma^j``, terminated/done if any step of the block is (what ``action_repeat = k`` makes of them)."""
    n, T = demos.shape
    M = -(-T // k)
    pad = M * k - T
    mask = demos["mask"].bool() if "mask" in demos.keys() else torch.ones(n, T, dtype=torch.bool)
    if pad:
        demos = torch.cat([demos, demos[:, -1:].expand(n, pad).clone()], dim=1)
        mask = torch.cat([mask, torch.zeros(n, pad, dtype=torch.bool)], dim=1)
    blocks = demos.reshape(n, M, k)
    m = mask.reshape(n, M, k)
    disc = (gamma ** torch.arange(k, dtype=torch.float64)) * m.to(torch.float64)             # [n, M, k]
    last = (m.long().cumsum(-1).argmax(-1)).clamp_min(0)                                     # last valid step
    nxt = blocks["next"]

    def pick(x: torch.Tensor) -> torch.Tensor:
        return x.gather(2, last.view(n, M, 1, *([1] * (x.ndim - 3))).expand(n, M, 1, *x.shape[3:])).squeeze(2)

    out = blocks[:, :, 0].clone()
    for key in nxt.keys():
        out["next", key] = pick(nxt[key])
    for key in ("reward", "constraint_cost"):
        out["next", key] = (disc.unsqueeze(-1) * nxt[key].to(torch.float64)).sum(2).to(nxt[key].dtype)
    for key in ("terminated", "done"):
        out["next", key] = (nxt[key] & m.unsqueeze(-1)).any(2)
    out["mask"] = m[..., 0]
    return out


class LagrangianRelabel:
    """``("next", "reward") = G r_w(s_t) - xi^T psi_t + 1[exit] gamma^k / (1 - gamma) r_w(s_{t+1})``, ``[R, B, 1]``.

    The per-step Lagrangian reward of eq. (2.3), ``r_w - xi^T psi``, for the minibatch ``[R, B]``: ``psi_t =
    c_t / dt`` with ``c_t`` the env's ``("next", "constraint_cost")`` (``dt`` seconds per step in a region, exit
    tail included), the region indicators the dual step on ``xi`` is normalised by (:mod:`.estimator`); the step that
    enters an exit carries the absorbing exit's tail of the learned reward (``shared/GUIDE.md``), as the
    env's true reward does. With ``k = action_repeat`` physics steps per env step (``gamma`` per ``dt``), the
    step's reward is held at its start state, ``G = sum_{j<k} gamma^j`` (1 for ``k = 1``), and the env's cost is
    already the step's discounted sum.
    """

    def __init__(self, features, reward, constraint, gamma: float, dt: float, action_repeat: int = 1):
        self.features, self.reward, self.constraint = features, reward, constraint
        g, k = float(gamma), int(action_repeat)
        self.inv_dt = 1.0 / float(dt)
        self.G = (1.0 - g ** k) / (1.0 - g)
        self.tail = g ** k / (1.0 - g)

    def __call__(self, td: TensorDict) -> TensorDict:
        w, xi = self.reward.w, self.constraint.xi                                        # [R, D], [R, K]
        pos, cell = td["observation"][..., :2], td.get("cell", None)
        r = self.G * self.features.reward(w, pos, cell)                                  # [R, B]
        cost = td["next", "constraint_cost"]                                             # [R, B, K]
        r = r - self.inv_dt * (cost * xi.to(cost.dtype).unsqueeze(1)).sum(-1)
        term = td["next", "terminated"].squeeze(-1)
        r_next = self.features.reward(w, td["next", "observation"][..., :2], td["next"].get("cell", None))
        r = r + term.to(r.dtype) * self.tail * r_next
        td.set(("next", "reward"), r.unsqueeze(-1).to(torch.float32))
        return td


class TrueRewardRelabel:
    """Plain SAC: the env's own reward (the baseline SAC-CIRL's overhead is measured against)."""

    def __call__(self, td: TensorDict) -> TensorDict:
        td.set(("next", "reward"), td["next", "env_reward"])
        return td


class SACCritic(Critic):
    """The critic of SAC-CIRL: the replay buffer, the relabelling and one Q step of ``SACLoss`` per iteration.

    :meth:`update` stores the collector's batch ``[R, N, T]`` (as ``N * T`` items of shape ``[R]``: each run
    keeps its own transitions, sampled at the same slots), samples ``[R, B]``, relabels it and takes one Adam
    step on ``qvalue_v2_loss``. The actor step (:class:`SACActorStep`) then reuses that minibatch, and the
    target critics follow by ``SoftUpdate``. Nothing is learned before ``warmup`` transitions per run.

    Args:
        loss: a ``sac.loss`` (:mod:`.sac_losses`: :class:`~.ensemble_loss.EnsembleSACLoss` or TorchRL's
            ``SACLoss`` with ``fixed_alpha=True``). replay: a TorchRL replay buffer.
        relabel: :class:`LagrangianRelabel` or :class:`TrueRewardRelabel`. lr_q, lr_actor: Adam steps.
        target: the target critics' update (``step()``). warmup: transitions per run before the first update.
        expert, expert_batch: :class:`ExpertTransitions` and how many of a minibatch come from it.
        q_params, actor_params: the parameters the two Adam optimisers step (``sac_losses.SACLossParts``).
    """

    needs_samples = True
    needs_autograd = True

    def __init__(self, loss, replay, relabel, lr_q: float, lr_actor: float, target, warmup: int, q_params,
                 actor_params, expert: ExpertTransitions | None = None, expert_batch: int = 0):
        self.loss, self.replay, self.relabel, self.target = loss, replay, relabel, target
        self.expert, self.expert_batch = expert, int(expert_batch) if expert is not None else 0
        self.q_params, self.actor_params = list(q_params), list(actor_params)
        self.q_optim = torch.optim.Adam(self.q_params, lr=lr_q, foreach=True)
        self.actor_optim = torch.optim.Adam(self.actor_params, lr=lr_actor, foreach=True)
        self.warmup = int(warmup)
        self.seen = 0
        self.minibatch: TensorDict | None = None

    def store(self, batch: TensorDict) -> None:
        """Append the collector's ``[R, N, T]`` batch as ``N * T`` items ``[R]``, the keys a minibatch reads alone."""
        R = batch.shape[0]
        items = batch.select(*MINIBATCH_KEYS, strict=False)
        if "env_reward" not in items["next"].keys():
            items.set(("next", "env_reward"), batch["next", "reward"])
        items = items.reshape(R, -1).transpose(0, 1).contiguous()                      # [N * T, R]
        self.replay.extend(items)
        self.seen += items.shape[0]

    def sample(self) -> TensorDict:
        """``[R, B]``: ``B - B_E`` policy transitions from the replay buffer, then ``B_E`` expert ones."""
        mb = self.replay.sample().transpose(0, 1)                                         # [R, B - B_E]
        mb = mb.select(*MINIBATCH_KEYS, strict=False)                    # (drops the buffer's own "index")
        if self.expert_batch:
            mb = torch.cat([mb.contiguous(), self.expert.sample(mb.shape[0], self.expert_batch)], dim=1)
        return mb.contiguous()

    def update(self, batch, expert=None) -> dict[str, Any]:
        self.store(batch)
        if self.seen < self.warmup:
            self.minibatch = None
            return {}
        mb = self.relabel(self.sample())
        with torch.enable_grad():
            loss_q, _ = self.loss.qvalue_v2_loss(mb)
            self.q_optim.zero_grad(set_to_none=True)
            loss_q.backward()
            self.q_optim.step()
        self.minibatch = mb
        return {"loss_critic": loss_q.detach()}

    def policy_q(self):
        raise TypeError("SAC-CIRL has no Q table: its policy step is SACLoss's actor term (SACActorStep)")

    def state_dict(self) -> dict[str, Any]:
        return {"loss": {k: v.detach().clone() for k, v in self.loss.state_dict().items()},
                "q_optim": self.q_optim.state_dict(), "actor_optim": self.actor_optim.state_dict(),
                "seen": self.seen}

    def load_state_dict(self, st: dict[str, Any]) -> None:
        self.loss.load_state_dict(st["loss"])
        self.q_optim.load_state_dict(st["q_optim"])
        self.actor_optim.load_state_dict(st["actor_optim"])
        self.seen = int(st.get("seen", 0))


class SACActorStep:
    """The policy update of SAC-CIRL: one Adam step on ``SACLoss.actor_loss`` over the critic's minibatch,
    ``E[alpha log pi(a|s) - min_j Q_j(s, a)]``, ``a ~ pi(.|s)`` reparametrised; then the targets' ``SoftUpdate``."""

    def __call__(self, policy, critic: SACCritic) -> dict[str, Any]:
        mb = critic.minibatch
        if mb is None:
            return {}
        with torch.enable_grad():
            loss_a, meta = critic.loss.actor_loss(mb)
            critic.actor_optim.zero_grad(set_to_none=True)
            loss_a.backward()
            critic.actor_optim.step()
        critic.target.step()
        return {"loss_actor": loss_a.detach(), "entropy": -meta["log_prob"].mean()}
