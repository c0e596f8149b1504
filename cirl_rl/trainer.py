"""The CIRL training loop: Algorithm 1 (GDA-CIRL) and Algorithm 2 (SGDA-CIRL), pieces from the config.

One iteration, in the order of Algorithm 2 (Algorithm 1 replaces sampling by exact quantities):

1. the current policy samples ``collector.batch_size`` trajectories of ``collector.frames_per_batch``
   steps per run (``TabularCollector`` or TorchRL ``Collector``; skipped when nothing needs samples),
   plus ``collector.explore_batch`` exploring ones for the Q step alone (``docs/equations.md``).
   Episodes are truncated at ``collector.max_steps``; when that is longer than a batch, the envs
   carry on across iterations (TorchRL's auto-reset streams) and the estimators count every step
   with its own ``step_count``;
2. ``r <- Phi w - Psi xi``;
3. the Q step: one SGD step on :class:`~cirl_rl.objectives.SoftQLoss` (eq. (2.17), (2.19)) or
   exact evaluation (:class:`~cirl_rl.objectives.ExactSoftQEvaluation`, Algorithm 1);
4. the policy step: NPG (eq. (2.10), (2.20));
5. the dual steps on ``w`` and ``xi`` with the policy's occupancy: sampled (eq. (2.18), (2.21))
   or exact (eq. (2.11));
6. hooks: evaluation, TensorBoard, checkpoint, early stop, progress.

Every tensor carries the run dimension ``R`` in front.
"""

from __future__ import annotations

import inspect
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from . import exact
from .cmdp import TabularCMDP
from .collectors import collector_state, load_collector_state
from .config import Config, ConfigError
from .estimation import cloned_policy, empirical_occupancy
from .features import make_features
from .hooks import DUAL_CONSTRAINT_STEPS, DUAL_REWARD_STEPS, HOOKS, Hook
from .modules import ConstraintTerm, LinearReward, TabularSoftQ
from .objectives import Q_STEPS, make_policy_step
from .policy import TabularPolicy

__all__ = ["CHECKPOINT_FORMAT", "CIRLTrainer", "ExpertInfo"]

CHECKPOINT_FORMAT = "cirl_rl.checkpoint/1"


@dataclass
class ExpertInfo:
    """The exact expert used for scoring: reward ``r[S, A]``, policy ``pi[S, A]``, occupancy ``mu[S, A]``."""

    r: torch.Tensor
    pi: torch.Tensor
    mu: torch.Tensor
    xi: torch.Tensor | None = None


class StepSchedule:
    """Step-size decay ``f(t)`` applied to the steps named in ``optim.decay``.

    * ``constant``: ``f = 1``;
    * ``inverse_sqrt``: ``f = 1 / sqrt(1 + t / t0)``;
    * ``inverse``: ``f = 1 / (1 + t / t0)`` (Robbins-Monro: the noise of the stochastic dual steps
      averages out while the steps still sum to infinity).
    """

    KINDS = ("constant", "inverse_sqrt", "inverse")
    KEYS = ("eta_w", "eta_xi", "eta_pi", "eta_q")

    def __init__(self, kind: str = "constant", t0: float = 10_000, keys=("eta_w", "eta_xi")):
        if kind not in self.KINDS:
            raise ConfigError(f"config key 'optim.schedule': unknown {kind!r}; choose one of {list(self.KINDS)}")
        bad = [k for k in keys if k not in self.KEYS]
        if bad:
            raise ConfigError(f"config key 'optim.decay': unknown step {bad[0]!r}; choose from {list(self.KEYS)}")
        if t0 <= 0:
            raise ConfigError(f"config key 'optim.schedule_t0' must be > 0, got {t0}")
        self.kind, self.t0, self.keys = kind, float(t0), tuple(keys)

    @classmethod
    def from_config(cls, optim) -> StepSchedule:
        return cls(optim.get("schedule", "constant"), float(optim.get("schedule_t0", 10_000)),
                   tuple(optim.get("decay", ["eta_w", "eta_xi"]) or ()))

    def __call__(self, t: int) -> float:
        if self.kind == "inverse_sqrt":
            return (1.0 + t / self.t0) ** -0.5
        if self.kind == "inverse":
            return 1.0 / (1.0 + t / self.t0)
        return 1.0


def make_trajectory_buffer(trajectories, batch_size: int = 20):
    """A ``TensorDictReplayBuffer`` holding whole trajectories ``[M, T]`` (``sample()`` gives ``[batch, T]``)."""
    import logging

    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    logging.getLogger("torchrl").setLevel(logging.WARNING)  # no "Initialized LazyTensorStorage" line
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(trajectories.batch_size[0]), batch_size=batch_size)
    rb.extend(trajectories)
    return rb


def _dtype(name: str) -> torch.dtype:
    dtypes = {"float32": torch.float32, "float64": torch.float64}
    if name not in dtypes:
        raise ConfigError(f"config key 'dtype': {name!r}; choose one of {sorted(dtypes)}")
    return dtypes[name]


@contextmanager
def _config_errors(key: str, by_word: dict[str, str] | None = None):
    """Re-raise a ``ValueError`` of a piece the config builds as a :class:`ConfigError` naming ``key``
    (or ``by_word[w]`` when the message mentions ``w``); the recipes print a ConfigError as one line,
    without a traceback."""
    try:
        yield
    except ConfigError:
        raise
    except ValueError as e:
        msg = str(e)
        key = next((k for w, k in (by_word or {}).items() if w in msg), key)
        raise ConfigError(msg if msg.startswith(key) or f"'{key}'" in msg else f"config key '{key}': {msg}") from None


def _check_numbers(cfg: Config) -> None:
    """The numeric keys whose bad values would otherwise fail deep inside a step (or silently)."""
    def need(key: str, ok, what: str):
        node = cfg
        for part in key.split("."):
            node = node.get(part) if hasattr(node, "get") else None
        if node is not None and not ok(node):
            raise ConfigError(f"config key '{key}' must be {what}, got {node!r}")

    for key in ("hooks.eval_every", "hooks.log_every", "collector.batch_size", "collector.max_steps"):
        need(key, lambda v: int(v) >= 1, "an integer >= 1")
    need("collector.frames_per_batch", lambda v: int(v) >= 1, "an integer >= 1 (or null: max_steps)")
    for key in ("hooks.checkpoint_every", "collector.explore_batch"):
        need(key, lambda v: int(v) >= 0, "an integer >= 0 (0: off)")
    need("hooks.early_stop_patience", lambda v: int(v) >= 2, "an integer >= 2")
    for key in ("optim.eta_q", "optim.eta_pi"):
        need(key, lambda v: float(v) > 0, "> 0")
    for key in ("optim.eta_w", "optim.eta_xi", "optim.weight_decay_w", "hooks.early_stop_tol"):
        need(key, lambda v: float(v) >= 0, ">= 0")
    need("beta", lambda v: float(v) > 0, "> 0 (the learner's temperature)")
    need("max_iter", lambda v: int(v) >= 0, "an integer >= 0")


class CIRLTrainer:
    """Trains ``R`` independent runs of GDA-CIRL or SGDA-CIRL as one set of tensors.

    Args:
        cfg: the resolved config (see ``recipes/configs/sgda_cirl.yaml``).
        cmdp: the CMDP (its ``P`` is used only by exact pieces and by evaluation).
        expert: the exact expert (for metrics).
        demos: expert demonstrations, a TensorDict ``[R, N, T]`` (one set per run) or ``[N, T]``
            (shared by all runs).
        output_dir: where hooks write.
        hooks: extra :class:`~cirl_rl.hooks.Hook` objects, after those the config names.
    """

    name = "cirl"
    STARTS_RATE = 0.02  # EMA rate of the episode starts per batch (a window of ~50 iterations)

    def __init__(self, cfg: Config, cmdp: TabularCMDP, expert: ExpertInfo, demos, output_dir: str | Path,
                 hooks: list[Hook] | None = None):
        self.cfg, self.cmdp, self.expert = cfg, cmdp, expert
        self.output_dir = Path(output_dir)
        self.name = str(cfg.get("algorithm", "cirl")).upper() + "-CIRL"
        R, S, A = int(cfg.runs), cmdp.n_states, cmdp.n_actions
        _check_numbers(cfg)
        if R < 1:
            raise ConfigError(f"config key 'runs' must be >= 1, got {R}")
        self.R = R
        self.max_iter = int(cfg.max_iter)
        self.iteration = 0
        self.history: dict[str, list] = {}
        self.last_eval = None
        self.stop_reason = "max_iter reached"
        dt = _dtype(cfg.get("dtype", "float32"))
        self.dtype = dt
        beta, gamma = float(cfg.beta), cmdp.gamma
        self.beta = beta

        # modules -------------------------------------------------------------
        self.feature_class = cfg.reward.features
        with _config_errors("reward.features"):
            self.reward = LinearReward(make_features(self.feature_class, cmdp), R, dtype=dt)
        self.constraint = ConstraintTerm(cmdp.Psi, R, dtype=dt)
        self.qvalue = TabularSoftQ(R, S, A, dtype=dt)
        with torch.no_grad():  # an optimistic start makes every action worth trying once
            self.qvalue.Q.fill_(float(cfg.loss.get("q_init", 0.0)))
        self.budget = cmdp.budget.to(dt)

        # expert targets --------------------------------------------------------
        self.max_steps = int(cfg.collector.max_steps)
        if demos.batch_dims == 2:
            demos = demos.unsqueeze(0).expand(R, *demos.batch_size)
        if demos.batch_size[0] != R:
            raise ConfigError(f"demonstrations have {demos.batch_size[0]} runs but config 'runs' is {R}; "
                              f"pass one set per run or a single [N, T] set")
        # the expert demonstrations sit in a TorchRL replay buffer of whole trajectories ([R * N] items of
        # [T] steps); the dual target is estimated from its storage, and sample() serves batches of them
        self.expert_buffer = make_trajectory_buffer(demos.reshape(-1, demos.batch_size[-1]))
        demos = self.expert_buffer[:].reshape(demos.batch_size)
        self.occupancy_source = cfg.get("occupancy", "sampled" if cfg.algorithm == "sgda" else "exact")
        if self.occupancy_source not in ("sampled", "exact"):
            raise ConfigError(f"config key 'occupancy': {self.occupancy_source!r}; choose 'sampled' or 'exact'")
        self.expert_mu_full = empirical_occupancy(demos, S, A, gamma)                             # [R, S, A]
        self.expert_target = cfg.expert.get("target", "empirical")
        self.expert_mu_matched = self._expert_target(demos)                                       # [R, S, A]
        self.expert_features = self.reward.feature_expectation(self.expert_mu_matched.to(dt))      # [R, D]

        # steps -----------------------------------------------------------------
        q_name = cfg.loss.q
        if q_name not in Q_STEPS:
            raise ConfigError(f"config key 'loss.q': unknown Q step {q_name!r}; choose one of {sorted(Q_STEPS)}")
        q_cls = Q_STEPS[q_name]
        if hasattr(q_cls, "step"):  # model-based: exact evaluation through the model (Algorithm 1)
            self.q_step = q_cls(self.qvalue, self._log_pi, self.shaped_reward, beta, cmdp)
            self.q_optim = None
        else:  # a TD loss on sampled transitions (docs/extending.md, "A new Q loss")
            options = {"normalise": cfg.loss.get("q_normalise", "batch")}
            params = inspect.signature(q_cls).parameters
            if not any(p.kind is p.VAR_KEYWORD for p in params.values()):
                options = {k: v for k, v in options.items() if k in params}
            with _config_errors("loss.q_normalise"):
                self.q_step = q_cls(self.qvalue, self._log_pi, self.shaped_reward, beta, **options)
            self.q_step.make_value_estimator(gamma=gamma)
            if hasattr(self.q_step, "set_terminal"):
                self.q_step.set_terminal(cmdp.terminal)
            self.q_optim = torch.optim.SGD(self.qvalue.parameters(), lr=float(cfg.optim.eta_q))
        self._td_critic = self.q_optim is not None  # the Q step learns from samples
        with _config_errors("loss.policy"):
            self.policy_step = make_policy_step(cfg.loss.policy, float(cfg.optim.eta_pi), beta, gamma)
        for key, reg in (("dual.reward", DUAL_REWARD_STEPS), ("dual.constraint", DUAL_CONSTRAINT_STEPS)):
            name = cfg.dual[key.split(".")[1]]
            if name not in reg:
                raise ConfigError(f"config key '{key}': unknown dual step {name!r}; choose one of {sorted(reg)}")
        with _config_errors("projection.kind", {"radius": "projection.radius"}):
            self.reward_step = DUAL_REWARD_STEPS[cfg.dual.reward](
                float(cfg.optim.eta_w), projection=cfg.projection.kind, radius=float(cfg.projection.radius)) \
                if cfg.dual.reward != "none" else DUAL_REWARD_STEPS["none"]()
        with _config_errors("dual.constraint"):
            self.constraint_step = DUAL_CONSTRAINT_STEPS[cfg.dual.constraint](float(cfg.optim.eta_xi))
        with _config_errors("optim.schedule"):
            self._schedule = StepSchedule.from_config(cfg.optim)
        if cfg.loss.policy == "soft_policy_iteration" and self._schedule.kind != "constant" \
                and "eta_pi" in self._schedule.keys:
            raise ConfigError("config key 'optim.decay' names eta_pi, but loss.policy=soft_policy_iteration has "
                              "no step size (eta = (1-gamma)/beta); drop eta_pi from optim.decay or use loss.policy=npg")
        self._base_eta = {"eta_w": float(cfg.optim.eta_w), "eta_xi": float(cfg.optim.eta_xi),
                          "eta_pi": float(cfg.optim.eta_pi), "eta_q": float(cfg.optim.eta_q)}
        self.weight_decay_w = float(cfg.optim.get("weight_decay_w", 0.0))
        self.needs_samples = self.occupancy_source == "sampled" or self._td_critic
        # exploring envs for the critic: collector.explore_batch extra trajectories per run act with
        # (1 - eps) pi + eps / A; only the TD Q step reads them (its target averages over pi, so it is
        # off-policy correct), the occupancy estimates of the dual steps read the on-policy envs alone
        self.explore_batch = int(cfg.collector.get("explore_batch", 0) or 0) if self._td_critic else 0
        eps = float(cfg.collector.get("explore_eps", 0.0) or 0.0)
        if self.explore_batch < 0 or not 0.0 <= eps <= 1.0:
            raise ConfigError(f"config keys 'collector.explore_batch' ({self.explore_batch}) and 'collector.explore_eps' "
                              f"({eps}): need explore_batch >= 0 and 0 <= explore_eps <= 1")
        if self.explore_batch and eps == 0.0:
            raise ConfigError("config key 'collector.explore_eps' is 0 but 'collector.explore_batch' is "
                              f"{self.explore_batch}: set explore_eps in (0, 1] or explore_batch=0")
        # the policy's own generator for its action draws (TorchRL's Collector samples through it), seeded
        # from the config: a run does not depend on torch's global RNG, and a checkpoint resumes it
        self._action_rng = torch.Generator().manual_seed(int(cfg.seed) + 7727)
        self.policy = TabularPolicy.uniform(R, S, A, dtype=dt, explore_eps=eps if self.explore_batch else 0.0,
                                            explore_envs=self.explore_batch, generator=self._action_rng)
        self.collector = self._make_collector() if self.needs_samples else None
        self.hooks: list[Hook] = self._make_hooks() + list(hooks or [])
        # iterate averaging (Polyak-Ruppert): an EMA of the policy probabilities and of w, reported
        # and saved as the result when average > 0 (the last iterate keeps training)
        self.average = float(cfg.get("average", 0.0))
        if not 0.0 <= self.average < 1.0:
            raise ConfigError(f"config key 'average' must be in [0, 1) (EMA rate; 0 = off), got {self.average}")
        self.average_follows_schedule = bool(cfg.get("average_follows_schedule", True))
        # polynomial-decay averaging: the running mean weighs iterate t by ~ t^k (k = 0: uniform)
        self.average_power = float(cfg.get("average_power", 0.0))
        if self.average_power < 0:
            raise ConfigError(f"config key 'average_power' must be >= 0 (0: plain running mean), got {self.average_power}")
        self.pi_avg = self.policy.probs().clone()
        self.w_avg = self.reward.w.detach().clone()
        self._P, self._nu0 = cmdp.P.to(dt), cmdp.nu0.to(dt)
        self._autograd = bool(cfg.loss.get("autograd", False))
        self._S, self._A, self._gamma = S, A, gamma
        # the hot path runs on numpy views of the tensors (CPU): Phi as broadcasts or a matmul
        # (LinearReward.numpy_ops), Psi as a dense [K, S*A] matrix (K is a handful of constraints)
        on_cpu = self._numpy = self.reward.Phi.device.type == "cpu"
        self._PsiT = self.constraint.Psi.reshape(S * A, -1).T.contiguous().numpy() if on_cpu else None
        self._reward_table_np, self._feature_expectation_np = self.reward.numpy_ops() if on_cpu else (None, None)
        self._system = None  # exact.PolicySystem of the current policy (exact occupancy only)
        self.last_batch = None  # the latest policy batch (hooks log the TD loss on it)
        self._starts = None  # running mean of the episode starts per batch, [R] (sampled occupancy)

    # ------------------------------------------------------------------ pieces
    def _expert_target(self, demos) -> torch.Tensor:
        """The expert occupancy the reward dual step matches, ``[R, S, A]`` float64 (``expert.target``).

        * ``empirical``: eq. (2.9) on the demonstrations (the thesis). For sampled occupancies the
          demonstrations are truncated at ``collector.max_steps``, like the policy's episodes.
        * ``cloned``: the occupancy of the cloned expert policy ``pi_hat(a|s) = n(s, a) / n(s)``
          (:func:`~cirl_rl.estimation.cloned_policy`), exact for GDA-CIRL, and from
          ``expert.cloned_transitions`` simulated transitions per run for SGDA-CIRL (estimated exactly like
          the policy's own occupancy, so only the simulator touches ``P``). The maximum-likelihood
          estimate of ``mu_E`` when the dynamics are known or simulated: it keeps what the
          demonstrations say about the expert's actions and drops their start-state and transition
          noise (``docs/results.md``: reward distance 0.65 -> 0.28 for GDA-CIRL, L1 ball).
        """
        cmdp, S, A = self.cmdp, self.cmdp.n_states, self.cmdp.n_actions
        sampled = self.occupancy_source == "sampled"
        if self.expert_target == "empirical":
            if not sampled:
                return self.expert_mu_full
            # the dual target is estimated like the policy's occupancy: sampled episodes are
            # truncated at max_steps, so the expert's estimate is truncated the same way
            return empirical_occupancy(demos, S, A, cmdp.gamma, max_steps=self.max_steps)
        if self.expert_target == "cloned":
            pi_hat = cloned_policy(demos, S, A)
            if not sampled:
                return exact.occupancy(cmdp.P, cmdp.nu0, pi_hat, cmdp.gamma)
            from .collectors import simulated_occupancy

            n = int(float(self.cfg.expert.get("cloned_transitions", 2_000_000)))
            if n < 1:
                raise ConfigError(f"config key 'expert.cloned_transitions' must be >= 1, got {n}")
            return simulated_occupancy(cmdp, pi_hat, n, self.max_steps, seed=int(self.cfg.seed) + 104729)
        raise ConfigError(f"config key 'expert.target': unknown {self.expert_target!r}; "
                          f"choose 'empirical' (eq. (2.9)) or 'cloned' (occupancy of the cloned expert policy)")

    def _log_pi(self) -> torch.Tensor:
        return self.policy.log_probs

    def shaped_reward(self) -> torch.Tensor:
        """The Lagrangian reward of eq. (2.3), ``r = Phi w - Psi xi``, ``[R, S, A]`` (Algorithm 1 and 2)."""
        if torch.is_grad_enabled() or not self._numpy:
            return self.reward() - self.constraint()
        # hot path (no autograd, CPU): numpy on the parameters' memory instead of two module calls
        r = self._reward_table_np(self.reward.w.detach().numpy())
        r -= self.constraint.xi.detach().numpy() @ self._PsiT
        return torch.from_numpy(r).view(self.R, self.cmdp.n_states, self.cmdp.n_actions)

    def _make_collector(self):
        c = self.cfg.collector
        seed = int(self.cfg.seed)
        frames = c.get("frames_per_batch", None)  # steps per env and iteration (null: max_steps)
        frames = self.max_steps if frames is None else int(frames)  # >= 1: _check_numbers
        if c.kind == "tabular":
            from .collectors import TabularCollector

            return TabularCollector(self.cmdp, self.policy, batch_size=[self.R, int(c.batch_size) + self.explore_batch],
                                    frames_per_batch=frames, max_steps=self.max_steps, seed=seed,
                                    minimal=bool(c.get("minimal", True)))
        if c.kind == "torchrl":
            from .collectors import make_torchrl_collector

            return make_torchrl_collector(self.cmdp, self.policy, batch_size=[self.R, int(c.batch_size) + self.explore_batch],
                                          frames_per_batch=frames, max_steps=self.max_steps, seed=seed)
        raise ConfigError(f"config key 'collector.kind': unknown collector {c.kind!r}; choose 'tabular' or 'torchrl'")

    def _make_hooks(self) -> list[Hook]:
        h = self.cfg.hooks
        hooks: list[Hook] = [HOOKS["evaluation"](every=int(h.eval_every))]
        if h.get("early_stop", False):
            hooks.append(HOOKS["early_stop"](metric=h.get("early_stop_metric", "occupancy_l1"),
                                             patience=int(h.get("early_stop_patience", 20)),
                                             tol=float(h.get("early_stop_tol", 0.0))))
        if h.get("tensorboard", True):
            hooks.append(HOOKS["tensorboard"](every=int(h.log_every)))
        if h.get("checkpoint_every", 0) is not None:
            hooks.append(HOOKS["checkpoint"](every=int(h.get("checkpoint_every", 0))))
        if h.get("progress", True):
            hooks.append(HOOKS["progress"](every=int(h.log_every)))
        return hooks

    # ------------------------------------------------------------------ one iteration
    def _apply_schedule(self) -> None:
        """Scale the step sizes named in ``optim.decay`` by the schedule at this iteration."""
        sch = self._schedule
        if sch.kind == "constant":
            return
        f = sch(self.iteration)
        for key in sch.keys:
            eta = self._base_eta[key] * f
            if key == "eta_w" and hasattr(self.reward_step, "eta"):
                self.reward_step.eta = eta
            elif key == "eta_xi" and hasattr(self.constraint_step, "eta"):
                self.constraint_step.eta = eta
            elif key == "eta_q" and self.q_optim is not None:
                self.q_optim.param_groups[0]["lr"] = eta
            elif key == "eta_pi":
                self.policy_step.set_eta(eta)

    def step(self) -> dict[str, Any]:
        """One iteration of Algorithm 2 (or 1); returns scalars for logging."""
        if self._autograd or (self._td_critic and not hasattr(self.q_step, "grad_")):
            return self._step()  # the Q step backpropagates through its loss
        with torch.no_grad():  # every update is closed form: no autograd bookkeeping
            return self._step()

    def _step(self) -> dict[str, Any]:
        info: dict[str, Any] = {}
        self._apply_schedule()
        batch = self.collector.next() if self.collector is not None else None
        self.last_batch = batch
        # Q step (eq. (2.17), (2.19)) or exact evaluation (Algorithm 1)
        if self._td_critic:
            if self._autograd or not hasattr(self.q_step, "grad_"):
                self.q_optim.zero_grad(set_to_none=True)
                out = self.q_step(batch)
                out["loss_qvalue"].backward()
                # every scalar the loss returns (loss_qvalue, td_error, ...) is logged
                info.update({k: v.detach() for k, v in out.items() if torch.is_tensor(v) and v.numel() == 1})
                self.q_optim.step()
            else:  # closed-form gradient, plain SGD step in place (eq. (2.19)), no optimiser overhead
                self.q_step.grad_(batch)
                Q = self.qvalue.Q
                lr = self.q_optim.param_groups[0]["lr"]
                if self._numpy:  # CPU: in place on numpy views
                    q = Q.detach().numpy()
                    q -= lr * Q.grad.numpy()
                else:
                    Q.data.add_(Q.grad, alpha=-lr)
        else:
            info.update(self.q_step.step(self._system))
        # policy step, NPG (eq. (2.10), (2.20))
        log_probs = self.policy.log_probs
        log_probs.copy_(self.policy_step(log_probs, self.qvalue.Q.detach()))
        # dual steps (eq. (2.18), (2.21) or (2.11))
        if self.occupancy_source == "sampled":
            if self.explore_batch:  # the on-policy envs only
                batch = batch[:, : batch.batch_size[1] - self.explore_batch]
            # eq. (2.18) on a stream: every step counts with its own step_count (step_bound, no mask),
            # divided by the batch's episode starts (the renewal ratio). A batch of long episodes may
            # hold no start for a run; that run divides by its running mean of starts per batch.
            mu_sum, n0 = empirical_occupancy(batch, self._S, self._A, self._gamma, step_bound=self.max_steps + 1,
                                             dtype=self.dtype, normalise=False)
            n0 = n0.numpy()
            starts = self._starts  # numpy [R], float64
            if starts is None:
                starts = self._starts = np.maximum(n0, 1).astype(np.float64)
            else:
                starts += self.STARTS_RATE * (n0 - starts)
            mu_np = mu_sum.numpy()  # a fresh array: divide in place
            mu_np /= (n0 if n0.all() else np.where(n0 > 0, n0, np.maximum(starts, 1e-3)))[:, None, None]
            mu_pi = mu_sum
        else:
            # factor I - gamma P_pi once for pi_{t+1}: its occupancy now, its Q at the next iteration
            self._system = exact.PolicySystem(self._P, self.policy.probs(), self.cmdp.gamma)
            mu_pi = self._system.occupancy(self._nu0)
        if self.weight_decay_w:
            self.reward.w.data.mul_(1.0 - self.weight_decay_w * getattr(self.reward_step, "eta", 0.0))
        info.update(self.reward_step(self, mu_pi))
        info.update(self.constraint_step(self, mu_pi))
        if self.average:
            # running mean first, then an EMA whose rate follows the step-size schedule (so the
            # averaging window grows as the steps shrink: tail averaging)
            rate = self.average * (self._schedule(self.iteration) if self.average_follows_schedule else 1.0)
            k = self.average_power
            a = max(rate, (k + 1.0) / (self.iteration + k + 1.0))
            if self._numpy:  # CPU: x_avg += a (x - x_avg) on numpy views
                p = self.pi_avg.numpy()
                p += a * (np.exp(log_probs.numpy()) - p)
                wa = self.w_avg.numpy()
                wa += a * (self.reward.w.detach().numpy() - wa)
            else:
                self.pi_avg.lerp_(self.policy.log_probs.exp(), a)
                self.w_avg.lerp_(self.reward.w.detach(), a)
        return info

    # ------------------------------------------------------------------ results
    def averaging_rule(self) -> str:
        """What the reported iterate is, in words (``summary.json``'s ``reported_iterate``)."""
        if not self.average:
            return "last iterate"
        k = self.average_power
        t = np.arange(max(self.max_iter, 1), dtype=np.float64)
        ema = self.average * (self._schedule(t) if self.average_follows_schedule else np.ones_like(t))
        poly = (k + 1.0) / (t + k + 1.0)
        weights = "uniform" if k == 0 else f"~ t^{k:g}"
        if (ema <= poly).all():
            return (f"averaged policy and w: the running mean of all iterates, weights {weights} "
                    f"(average_power {k:g}; the EMA rate {self.average:g} x schedule stays below it)")
        t_switch = int(t[np.argmax(ema > poly)])
        return (f"averaged policy and w: the running mean (weights {weights}) until iteration {t_switch}, then an EMA "
                f"of rate {self.average:g}" + (" x the step schedule" if self.average_follows_schedule and self._schedule.kind != "constant" else ""))

    def output_policy(self) -> torch.Tensor:
        """The policy reported and saved as the result, ``[R, S, A]``: the averaged iterate when
        ``average > 0``, else the last one."""
        return self.pi_avg if self.average else self.policy.probs()

    def output_reward(self) -> torch.Tensor:
        """The learned reward ``r_w = Phi w`` reported as the result, ``[R, S, A]`` (averaged ``w`` if ``average > 0``)."""
        with torch.no_grad():
            return self.reward(self.w_avg if self.average else None).detach()

    def run(self) -> CIRLTrainer:
        """Iterate until ``max_iter`` or a hook stops; hooks see every iteration."""
        torch.set_num_threads(int(self.cfg.get("threads", 1)))
        for h in self.hooks:
            h.on_start(self)
        t0, it0 = time.perf_counter(), self.iteration
        try:
            while self.iteration < self.max_iter:
                it = self.iteration
                info = self.step()
                self.iteration = it + 1
                stop = False
                for h in self.hooks:
                    stop = bool(h.after_iteration(self, it, info)) or stop
                if stop:
                    break
        finally:
            self.elapsed = time.perf_counter() - t0
            self.iterations_run = self.iteration - it0
            for h in self.hooks:
                h.on_end(self)
        return self

    @property
    def time_per_iteration(self) -> float:
        """Wall seconds per iteration of all runs together, over the last :meth:`run`."""
        return self.elapsed / max(self.iterations_run, 1)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        st = {
            "iteration": self.iteration,
            "Q": self.qvalue.Q.detach().clone(),
            "policy_log_probs": self.policy.log_probs.detach().clone(),
            "w": self.reward.w.detach().clone(),
            "xi": self.constraint.xi.detach().clone(),
            "reward": self.output_reward().clone(),
            "policy_avg_probs": self.pi_avg.clone(),
            "w_avg": self.w_avg.clone(),
            "history": {k: (torch.as_tensor(np.stack(v)) if k != "iteration" else torch.as_tensor(v))
                        for k, v in self.history.items()},
            "hooks": {type(h).__name__: h.state_dict() for h in self.hooks},  # by class: hooks may differ on resume
        }
        if self.collector is not None:
            st["collector"] = collector_state(self.collector)
        if self._starts is not None:
            st["occupancy_starts"] = torch.from_numpy(self._starts.copy())
        return st

    def load_state_dict(self, st: dict[str, Any]) -> None:
        with torch.no_grad():
            self.qvalue.Q.copy_(st["Q"])
            self.policy.log_probs.copy_(st["policy_log_probs"])
            self.reward.w.copy_(st["w"])
            self.constraint.xi.copy_(st["xi"])
        if "policy_avg_probs" in st:
            self.pi_avg.copy_(st["policy_avg_probs"])
            self.w_avg.copy_(st["w_avg"])
        self.iteration = int(st["iteration"])
        self.history = {k: (v.tolist() if k == "iteration" else [x.numpy() for x in v]) for k, v in st["history"].items()}
        hooks = st.get("hooks", {})
        for i, h in enumerate(self.hooks):
            hs = hooks.get(type(h).__name__) if isinstance(hooks, dict) else (hooks[i] if i < len(hooks) else None)
            if hs is not None:
                h.load_state_dict(hs)
        if self.collector is not None and "collector" in st:
            load_collector_state(self.collector, st["collector"])
        self._starts = st["occupancy_starts"].numpy().copy() if "occupancy_starts" in st else None
        self._system = None

    def checkpoint(self) -> dict[str, Any]:
        """Everything to resume bit-identically and to use the result: state, config, world, expert."""
        world = self.cmdp.world
        return {
            "format": CHECKPOINT_FORMAT,
            "config": self.cfg.to_dict(),
            "world": world.to_dict() if world is not None else None,
            "fingerprint": self.cmdp.fingerprint(),
            "state": self.state_dict(),
            "expert": {"r": self.expert.r, "pi": self.expert.pi, "mu": self.expert.mu},
            "expert_mu_hat": self.expert_mu_full,
            "torch_rng": torch.get_rng_state(),
        }
