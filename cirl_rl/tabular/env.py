"""``TabularEnv``: a TorchRL :class:`~torchrl.envs.EnvBase` that samples any :class:`~cirl_rl.model.cmdp.TabularCMDP`.

This is the simulator of the sampling side (``shared/GUIDE.md``): model-free algorithms see
``P`` only through it. Written from scratch in the style of ``torchrl/envs/custom/pendulum.py``:
the env is *stateless* -- the whole state is the ``observation`` (cell index) and the
``step_count`` carried by the tensordict -- so partial resets, ``Collector`` auto-reset and any
``batch_size`` (``[]``, ``[N]``, ``[R, N]``, ...) come for free.

Keys (TorchRL convention; per-env shapes, the env batch ``[*B]`` goes in front)::

    observation         int64   []    cell index s_t, Categorical(n=S)
    position            float32 [2]   metres, world frame (only with ``positions=True``)
    step_count          int64   [1]   steps taken in the episode (0 right after reset)
    constraint_cost     float32 [K]   ("next", ...) = psi(s_t, a_t) (+ exit tail, below); 0 after reset
    action              int64   []    action index a_t, Categorical(n=A)
    ("next", "reward")  float32 [1]   r(s_t, a_t) (+ exit tail, below)
    terminated / truncated / done  bool [1]

Termination and the exit tail (§3.4.3, the thesis's Gamma vector). An episode is *terminated*
on the transition that ENTERS an exit (a terminal state of the CMDP). In the CMDP the exit is
absorbing, so a trajectory that enters it at step ``t + 1`` keeps earning ``r(exit, .)`` forever.
The terminal transition therefore carries the discounted value of that tail::

    reward_t = r(s_t, a_t) + gamma / (1 - gamma) * mean_a r(s_{t+1}, a)      if s_{t+1} is an exit

and the same for ``constraint_cost`` with ``Psi``. Then ``sum_t gamma^t reward_t`` over an
episode equals the CMDP return ``sum_{t >= 0} gamma^t r(s_t, a_t)`` of the infinite trajectory
(eq. (2.1)), and likewise ``sum_t gamma^t constraint_cost_t`` is the discounted cumulative cost
that ``b`` bounds. ``mean_a`` is exact when ``r(exit, .)`` does not depend on the action (reward
class 0 and every shipped world; exits carry no constraint cost there, so
``constraint_cost = Psi(s_t, a_t)`` on them); otherwise it is the tail of a uniform policy at the
exit. *Truncated* is set when ``step_count`` reaches ``max_steps`` (never if ``max_steps`` is
None), independently of ``terminated`` (as ``StepCounter`` does); ``done = terminated | truncated``.

Sampling. ``s_0 ~ nu0`` and ``s_{t+1} ~ P[s_t, a_t, :]`` use the env's ``torch.Generator``
(:meth:`set_seed`), one uniform per env and a float64 cumulative table over each row's support
(``searchsorted`` for ``nu0``, compare-and-sum over at most ``M`` successors for ``P``; ``M = 4``
on the gridworlds), with every batch shape flattened internally.

Cost. ``_step`` is ~15 small tensor ops; ``EnvBase.step`` + ``step_mdp`` around it make a step
of ``env.rollout`` cost ~0.2 ms at batch 1, ~0.4 ms at batch 200 and ~1 ms at batch 4096 on a
2-core CPU (one torch thread), i.e. ~5k, ~0.5M and ~4M transitions/s; TorchRL's ``Collector``
adds ~10-25% (``bench/bench_env.py``). The fixed ~0.2 ms per step dominates up to a few hundred
envs: make batches wide, not steps many. :class:`~cirl_rl.tabular.collectors.TabularCollector` samples
the same process without ``EnvBase`` at ~7-14M transitions/s when only the samples are needed.

With ``torchrl.collectors.Collector``: ``Collector(env, policy, frames_per_batch=R * N * T,
auto_register_policy_transforms=False)`` for ``batch_size=[R, N]`` yields TensorDicts of batch
``[R, N, T]`` (time last, dim names ``[None, None, "time"]``) holding the keys above at the root
and under ``"next"`` plus ``("collector", "traj_ids")`` ``[R, N, T]`` int64; ``frames_per_batch``
counts the frames of all ``R * N`` envs together. The root ``done``/``terminated``/``truncated``
are always False there (done envs are reset before their next step) and the root
``constraint_cost`` is the previous step's (0 at an episode start). ``policy`` can be a
:class:`~cirl_rl.tabular.policy.TabularPolicy` (it needs no spec; give other TorchRL modules
``env.action_spec_unbatched``). Without ``auto_register_policy_transforms=False``, TorchRL 0.14
warns that an ``InitTracker`` is missing for any ``nn.Module`` policy (and from 0.15 would add an
``is_init`` key).

Examples:
    >>> from cirl_rl.model.cmdp import TabularCMDP
    >>> from cirl_rl.model.world import load_world
    >>> from torchrl.envs.utils import check_env_specs
    >>> env = TabularEnv(TabularCMDP.from_world(load_world("envs/gridworld_6x6.json")),
    ...                  batch_size=[3, 4], max_steps=50, seed=0)
    >>> check_env_specs(env)
    >>> td = env.rollout(10)
    >>> td["next", "observation"].shape
    torch.Size([3, 4, 10])
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data.tensor_specs import Bounded, Categorical, Composite, Unbounded
from torchrl.envs.common import EnvBase

from ..model.cmdp import TabularCMDP

__all__ = ["TabularEnv", "TransitionTables", "exit_tail", "transition_tables"]

_DT = torch.float64


def exit_tail(cmdp: TabularCMDP) -> tuple[torch.Tensor, torch.Tensor]:
    """Discounted value of staying in each exit forever, from the step after entering it.

    Returns:
        ``(r_tail[S], psi_tail[S, K])`` float64: ``gamma / (1 - gamma) * mean_a r(s, a)`` and
        ``gamma / (1 - gamma) * mean_a Psi(s, a, :)`` on terminal states, 0 elsewhere.
    """
    c = cmdp.gamma / (1.0 - cmdp.gamma)
    term = cmdp.terminal.to(_DT)
    r_tail = c * cmdp.r.mean(-1) * term
    psi_tail = c * cmdp.Psi.mean(1) * term.unsqueeze(-1)
    return r_tail, psi_tail


class TransitionTables:
    """``P[S, A, S']`` compressed to each row's support, with per-outcome reward, cost and termination.

    Row ``sa = s * A + a`` has at most ``M`` successors. Outcome ``k`` of row ``sa`` is the flat
    index ``j = sa * M + k``; everything a transition emits is a lookup at ``j``.

    Attributes:
        M: the largest support of a row of ``P``.
        succ: ``[S * A * M]`` int64 successor state of outcome ``j`` (padding repeats the row's
            last successor, so a rounding slip can never leave the support).
        prob: ``[S * A, M]`` float64 probability of each outcome (0 on padding).
        cdf: ``[S * A, M]`` float64 cumulative probabilities, with the row's last positive
            entry and the padding after it set to 2 so that ``(u >= cdf).sum(-1)`` for
            ``u in [0, 1)`` always lands on the support.
        reward: ``[S * A * M]`` float32 ``r(s, a)`` plus the exit tail if the outcome enters an exit.
        cost: ``[S * A * M, K]`` float32 ``Psi(s, a)`` plus the exit tail of ``Psi``.
        terminated: ``[S * A * M]`` bool, the outcome enters (or stays in) an exit.
        nu_states: ``[M0]`` int64 support of ``nu0``; ``nu_cdf``: ``[M0]`` float64 its cdf (last = 2).
    """

    def __init__(self, cmdp: TabularCMDP):
        P = cmdp.P.to(_DT)
        S, A, _ = P.shape
        rows = P.reshape(S * A, S)
        pos = rows > 0
        M = int(pos.sum(-1).max())
        # positive entries first, in increasing state order (stable sort on the 0/1 mask)
        order = torch.sort(pos.to(torch.int8), dim=-1, descending=True, stable=True).indices[:, :M]
        valid = pos.gather(1, order)
        prob = torch.where(valid, rows.gather(1, order), 0.0)
        n_valid = valid.sum(-1, keepdim=True)
        last = order.gather(1, n_valid - 1)
        succ = torch.where(valid, order, last)
        k = torch.arange(M).expand(S * A, M)
        cdf = prob.cumsum(-1).masked_fill(k >= n_valid - 1, 2.0)

        r_tail, psi_tail = exit_tail(cmdp)
        src = torch.arange(S).repeat_interleave(A).unsqueeze(-1).expand(S * A, M)  # s of row sa
        from_free = ~cmdp.terminal[src]  # the tail is paid once, on entering
        reward = cmdp.r.reshape(S * A, 1) + torch.where(from_free, r_tail[succ], 0.0)
        cost = (cmdp.Psi.reshape(S * A, 1, -1)
                + torch.where(from_free.unsqueeze(-1), psi_tail[succ], 0.0))

        self.S, self.A, self.K, self.M = S, A, cmdp.n_constraints, M
        self.succ = succ.reshape(-1).contiguous()
        self.prob = prob
        self.cdf = cdf
        self.reward = reward.reshape(-1).to(torch.float32)
        self.cost = cost.reshape(S * A * M, -1).to(torch.float32)
        self.terminated = cmdp.terminal[succ].reshape(-1)

        nu0 = cmdp.nu0.to(_DT)
        bad = cmdp.terminal & (nu0 > 0)
        if bad.any():
            raise ValueError(f"TabularEnv: nu0 puts mass on terminal state(s) {bad.nonzero().flatten().tolist()}; "
                             f"an episode cannot start inside an exit, so remove them from nu0 (world field 'nu0')")
        self.nu_states = (nu0 > 0).nonzero().flatten()
        nu_cdf = nu0[self.nu_states].cumsum(0)
        nu_cdf[-1] = 2.0
        self.nu_cdf = nu_cdf.contiguous()

    def sample_start(self, u: torch.Tensor) -> torch.Tensor:
        """``s_0 ~ nu0`` from uniforms ``u[*B]`` in [0, 1) (float64); returns int64 ``[*B]``."""
        return self.nu_states[torch.searchsorted(self.nu_cdf, u, right=True)]

    def sample_outcome(self, sa: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Flat outcome index ``j[B]`` of rows ``sa[B]`` from uniforms ``u[B]`` (float64)."""
        k = (u.unsqueeze(-1) >= self.cdf[sa]).sum(-1)
        return torch.add(k, sa, alpha=self.M)


def transition_tables(cmdp: TabularCMDP) -> TransitionTables:
    """Build the :class:`TransitionTables` of ``cmdp`` (cheap; done once per env/collector)."""
    return TransitionTables(cmdp)


class TabularEnv(EnvBase):
    """A batched, stateless TorchRL env over a :class:`~cirl_rl.model.cmdp.TabularCMDP`.

    Args:
        cmdp: the CMDP to sample (``P``, ``nu0``, ``r``, ``Psi``, ``gamma``, ``terminal``).
        batch_size: env batch ``[*B]``, e.g. ``[]``, ``[N]`` or ``[R, N]`` (``R`` runs by ``N``
            trajectories, the layout of ``shared/GUIDE.md``).
        max_steps: truncate when ``step_count`` reaches it (``None``: never; ``truncated`` is
            still declared and always False).
        positions: also emit ``"position"`` ``[*B, 2]`` float32 metres (needs ``cmdp.world``).
        seed: seed of the env's ``torch.Generator``; ``None`` draws one from torch's global RNG
            (so ``torch.manual_seed`` makes construction reproducible).
        device: torch device (CPU is the tested one).

    Raises:
        ValueError: if ``positions=True`` but the CMDP has no world, if ``max_steps < 1``, or if
            ``nu0`` puts mass on an exit.

    See the module docstring for keys, termination, the exit tail of the reward and the cost of
    a step.
    """

    batch_locked = True

    def __init__(self, cmdp: TabularCMDP, batch_size: Sequence[int] | torch.Size = (), *,
                 max_steps: int | None = None, positions: bool = False, seed: int | None = None,
                 device: torch.device | str | None = None):
        if max_steps is not None and int(max_steps) < 1:
            raise ValueError(f"TabularEnv: max_steps must be a positive integer or None, got {max_steps!r}")
        if positions and cmdp.world is None:
            raise ValueError("TabularEnv: positions=True needs a CMDP built from a World "
                             "(TabularCMDP.from_world); this one was built from arrays")
        super().__init__(device=device, batch_size=torch.Size(batch_size))
        self.cmdp = cmdp
        self.max_steps = None if max_steps is None else int(max_steps)
        self.positions = bool(positions)
        tab = TransitionTables(cmdp)
        dev = self.device
        self._succ = tab.succ.to(dev)
        self._cdf = tab.cdf.to(dev)
        self._reward = tab.reward.to(dev)
        self._cost = tab.cost.to(dev)
        self._term = tab.terminated.to(dev)
        self._nu_states = tab.nu_states.to(dev)
        self._nu_cdf = tab.nu_cdf.to(dev)
        self._M, self._A, self._K = tab.M, tab.A, tab.K
        self._pos = (torch.as_tensor(cmdp.world.state_positions(), dtype=torch.float32, device=dev)
                     if positions else None)
        self._make_spec()
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self.set_seed(seed)

    # ------------------------------------------------------------------ specs
    def _make_spec(self) -> None:
        B = self.batch_size
        S, A, K = self.cmdp.n_states, self.cmdp.n_actions, self.cmdp.n_constraints
        obs = {
            "observation": Categorical(n=S, shape=B, dtype=torch.int64),
            "step_count": (Unbounded(shape=(*B, 1), dtype=torch.int64) if self.max_steps is None else
                           Bounded(low=0, high=self.max_steps, shape=(*B, 1), dtype=torch.int64)),
            "constraint_cost": Unbounded(shape=(*B, K), dtype=torch.float32),
        }
        if self.positions:
            obs["position"] = Unbounded(shape=(*B, 2), dtype=torch.float32)
        self.observation_spec = Composite(obs, shape=B)
        self.action_spec = Categorical(n=A, shape=B, dtype=torch.int64)
        self.reward_spec = Unbounded(shape=(*B, 1), dtype=torch.float32)
        self.done_spec = Composite(
            done=Categorical(n=2, shape=(*B, 1), dtype=torch.bool),
            terminated=Categorical(n=2, shape=(*B, 1), dtype=torch.bool),
            truncated=Categorical(n=2, shape=(*B, 1), dtype=torch.bool),
            shape=B,
        )

    # ------------------------------------------------------------------ seeding
    def _set_seed(self, seed: int | None) -> None:
        rng = torch.Generator(device=self.device or "cpu")
        if seed is None:
            rng.seed()
        else:
            rng.manual_seed(int(seed))
        self.rng = rng

    # ------------------------------------------------------------------ dynamics
    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        # EnvBase merges the result with the input under the "_reset" mask (partial reset),
        # so drawing a fresh start for every env is correct and cheaper than masking.
        B = self.batch_size
        u = torch.rand(B, generator=self.rng, dtype=_DT, device=self.device)
        s = self._nu_states[torch.searchsorted(self._nu_cdf, u, right=True)]
        false = torch.zeros((*B, 1), dtype=torch.bool, device=self.device)
        out = {
            "observation": s,
            "step_count": torch.zeros((*B, 1), dtype=torch.int64, device=self.device),
            "constraint_cost": torch.zeros((*B, self._K), dtype=torch.float32, device=self.device),
            "done": false, "terminated": false.clone(), "truncated": false.clone(),
        }
        if self._pos is not None:
            out["position"] = self._pos[s]
        return TensorDict(out, batch_size=B, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        B = tensordict.batch_size
        s = tensordict.get("observation").reshape(-1)
        a = tensordict.get("action").reshape(-1)
        n = tensordict.get("step_count").reshape(-1) + 1
        u = torch.rand(s.shape, generator=self.rng, dtype=_DT, device=self.device)
        sa = torch.add(a, s, alpha=self._A)
        k = (u.unsqueeze(-1) >= self._cdf[sa]).sum(-1)
        j = torch.add(k, sa, alpha=self._M)
        s2 = self._succ[j]
        term = self._term[j]
        trunc = (n >= self.max_steps) if self.max_steps is not None else torch.zeros_like(term)
        out = {
            "observation": s2.view(B),
            "step_count": n.view(*B, 1),
            "constraint_cost": self._cost[j].view(*B, self._K),
            "reward": self._reward[j].view(*B, 1),
            "terminated": term.view(*B, 1),
            "truncated": trunc.view(*B, 1),
            "done": (term | trunc).view(*B, 1),
        }
        if self._pos is not None:
            out["position"] = self._pos[s2].view(*B, 2)
        return TensorDict(out, batch_size=B, device=self.device)
