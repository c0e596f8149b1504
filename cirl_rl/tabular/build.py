"""Building a learner from the config: every piece of the loop, picked by name, with all validation.

:func:`check_config` answers every config error that does not need the world (names of losses,
steps, features, projections; keys that contradict each other) before any heavy work;
:func:`build` then constructs the pieces for one CMDP and its demonstrations. The trainer
(:mod:`cirl_rl.core.trainer`) only iterates over what this returns.

The pieces, each one object with its own numpy or torch path:

=================  =====================================  ==========================================
piece              config                                  built here as
=================  =====================================  ==========================================
critic             ``loss.q`` (+ ``loss.constraint_q``)    :data:`CRITICS` or a TD loss of ``Q_STEPS``
policy update      ``loss.policy``                         ``objectives.POLICY_STEPS``
estimator          ``occupancy``                           ``estimators.ESTIMATORS``
dual steps         ``dual.reward``, ``dual.constraint``    ``objectives.dual`` registries
averager           ``average*``                            :class:`~cirl_rl.core.averaging.IterateAverager`
collector          ``collector.*``                         tabular or TorchRL ``Collector``
=================  =====================================  ==========================================
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ..core.averaging import IterateAverager
from ..core.config import Config, ConfigError
from ..core.contracts import LearnerState
from ..core.dual import DUAL_CONSTRAINT_STEPS, DUAL_REWARD_STEPS
from ..core.dual_wiring import wire_duals
from ..core.options import check_dual_options, check_options, config_errors
from ..core.parts import Parts
from ..core.schema import list_valued, per_run_values
from ..model.calibration import Calibration
from ..model.cmdp import TabularCMDP
from ..model.estimation import empirical_occupancy
from ..model.features import FEATURES, is_state_only, make_features
from ..model.modules import ConstraintTerm, LinearReward, RewardRelabel
from . import qcirl as _qcirl  # noqa: F401  (registers loss.q=iq_learn, iq_reward_head in CRITICS)
from . import stock_critic as _stock_critic  # noqa: F401  (registers loss.q=dqn)
from .collectors import collector_state, load_collector_state
from .critics import CRITICS, BuildContext
from .estimators import ExactOccupancy, PolicySystemCache, SampledOccupancy, _Projections
from .evaluation import TabularEvaluationHook
from .expert_data import ExpertBuffer, expert_target
from .objectives import POLICY_STEPS, Q_STEPS, make_policy_step
from .policy import TablePolicyState, TablePolicyUpdate, TabularPolicy

__all__ = ["Parts", "build", "check_config", "config_errors"]  # Parts: re-exported from cirl_rl.core.parts


def _known(key: str, name: str, registry) -> None:
    if name not in registry:
        raise ConfigError(f"config key '{key}': unknown {name!r}; choose one of {sorted(registry)}")


def check_config(cfg: Config, gamma: float | None = None) -> None:
    """Every config error that does not need the data (the schema checked types and ranges); with the
    world's ``gamma``, also the steps whose valid range depends on it."""
    _known("loss.q", cfg.loss.q, set(CRITICS) | set(Q_STEPS))
    _known("loss.policy", cfg.loss.policy, POLICY_STEPS)
    _known("reward.features", cfg.reward.features, FEATURES)
    _known("dual.reward", cfg.dual.reward, DUAL_REWARD_STEPS)
    _known("dual.constraint", cfg.dual.constraint, DUAL_CONSTRAINT_STEPS)
    _known("loss.constraint_q", cfg.loss.constraint_q, ("none", "td"))
    check_dual_options(cfg)
    if cfg.loss.policy == "soft_policy_iteration" and cfg.optim.schedule != "constant" and "eta_pi" in cfg.optim.decay:
        raise ConfigError("config key 'optim.decay' names eta_pi, but loss.policy=soft_policy_iteration has "
                          "no step size (eta = (1-gamma)/beta); drop eta_pi from optim.decay or use loss.policy=npg")
    _check_per_run(cfg)
    R = int(cfg.runs)
    c = cfg.collector
    if c.explore_batch and not np.any(np.asarray(c.explore_eps) > 0) and cfg.loss.q != "exact":
        raise ConfigError("config key 'collector.explore_eps' is 0 but 'collector.explore_batch' is "
                          f"{c.explore_batch}: set explore_eps in (0, 1] or explore_batch=0")
    with config_errors("projection.kind", {"radius": "projection.radius"}):
        DUAL_REWARD_STEPS[cfg.dual.reward](1.0, projection=cfg.projection.kind,
                                           radius=per_run_values(cfg.projection.radius, R)) \
            if cfg.dual.reward != "none" else None
    if gamma is not None:
        with config_errors("loss.policy", {"eta_pi": "optim.eta_pi"}):
            make_policy_step(cfg.loss.policy, per_run_values(cfg.optim.eta_pi, R), per_run_values(cfg.beta, R),
                             float(gamma))
    if cfg.loss.q in CRITICS:
        CRITICS[cfg.loss.q].check(cfg)
    if (cfg.loss.q == "soft_td" or cfg.loss.q not in CRITICS) and cfg.loss.q_kwargs:  # a TD loss's options
        check_options("loss.q_kwargs", Q_STEPS[cfg.loss.q], cfg.loss.q_kwargs, skip=4)


#: per-run keys each critic can take as lists (the others answer a ConfigError naming the key)
_PER_RUN_UNSUPPORTED = {
    "iq_learn": ("optim.eta_q", "beta", "optim.schedule_t0"),
    "exact": ("beta",),
}


def _check_per_run(cfg: Config) -> None:
    """Lists for the per-run keys (``schema.PER_RUN_KEYS``) where the learner holds them as ``[R]`` arrays."""
    lists = list_valued(cfg)
    if not lists:
        return
    q = cfg.loss.q
    for key in _PER_RUN_UNSUPPORTED.get(q, ()):
        if key in lists and not (key == "optim.schedule_t0" and not {"eta_q", "eta_qc"} & set(cfg.optim.decay)):
            raise ConfigError(f"config key '{key}': one value per run is not supported with loss.q={q}; give one "
                              f"number (a sweep runs the values as separate trials: recipes/sweep.py)")
    if "optim.eta_pi" in lists and cfg.loss.policy == "soft_policy_iteration":
        raise ConfigError("config key 'optim.eta_pi': loss.policy=soft_policy_iteration has no step size "
                          "(eta = (1-gamma)/beta); give one number or use loss.policy=npg")


def _dtype(name: str) -> torch.dtype:
    return {"float32": torch.float32, "float64": torch.float64}[name]


def build(cfg: Config, cmdp: TabularCMDP, demos) -> Parts:
    """The pieces of one tabular learner (GDA-, SGDA- or Q-CIRL, by ``loss.q``) for ``cmdp`` and its
    demonstrations ``[R, N, T]`` or ``[N, T]``."""
    check_config(cfg, cmdp.gamma)
    R, dt, gamma = int(cfg.runs), _dtype(cfg.dtype), cmdp.gamma
    spec = CRITICS.get(cfg.loss.q, CRITICS["soft_td"])
    explore = int(cfg.collector.explore_batch) if cfg.loss.q != "exact" else 0
    reward, constraint, policy, action_rng = _modules(cfg, cmdp, R, dt, spec.learns_w, explore)
    expert, expert_mu_hat, target_mu, calibration = _expert_side(cfg, cmdp, demos, R)
    phi_E = reward.feature_expectation(target_mu.to(dt)) if reward is not None else None               # [R, D]
    shaped_reward, expectation_np = _lagrangian(reward, constraint, R, cmdp.n_states, cmdp.n_actions, dt)
    systems = PolicySystemCache(cmdp.P.to(dt), gamma)
    ctx = BuildContext(cfg, cmdp, R, dt, policy, reward, constraint, systems, shaped_reward, expert)
    with config_errors("loss.q_kwargs"):
        critic = spec.build(ctx) if cfg.loss.q in CRITICS else CRITICS["soft_td"].build(ctx, Q_STEPS[cfg.loss.q])
    with config_errors("loss.policy", {"eta_pi": "optim.eta_pi"}):
        policy_step = make_policy_step(cfg.loss.policy, per_run_values(cfg.optim.eta_pi, R),
                                       per_run_values(cfg.beta, R), gamma)
    proj = _Projections(reward.feature_expectation if reward is not None else None, expectation_np, constraint.Psi)
    sampled = cfg.occupancy == "sampled"
    if sampled:  # eq. (2.18) on the on-policy envs
        estimator = SampledOccupancy(proj, cmdp.n_states, cmdp.n_actions, gamma, int(cfg.collector.max_steps),
                                     explore_batch=explore, dtype=dt)
    else:        # eq. (2.2) through the model
        estimator = ExactOccupancy(proj, systems, cmdp.nu0.to(dt))
    duals = wire_duals(cfg, R, learns_w=reward is not None,
                       reward_options=lambda: _reward_step_options(cfg, reward, target_mu, dt))
    owners = _step_owners(duals.owners, policy_step, critic)
    averager = _averager(cfg, duals.schedule, policy, reward, critic)
    collector = _collector(cfg, cmdp, policy, R, explore) if sampled or critic.needs_samples else None
    relabel = RewardRelabel(shaped_reward, gamma) if cfg.collector.write_reward else None
    state_only = is_state_only(cfg.reward.features) if reward is not None else bool(getattr(critic, "state_only", False))
    return Parts(reward=reward, constraint=constraint, policy=policy, critic=critic,
                 policy_update=TablePolicyUpdate(policy_step), policy_state=TablePolicyState(),
                 estimator=estimator, reward_step=duals.reward_step, constraint_step=duals.constraint_step,
                 averager=averager, schedule=duals.schedule, base_eta=duals.base_eta, eta_owners=owners,
                 collector=collector, expert=expert, expert_mu_hat=expert_mu_hat, expert_target_mu=target_mu,
                 phi_E=phi_E, budget=cmdp.budget.to(dt), evaluation=TabularEvaluationHook, state_only=state_only,
                 relabel=relabel, save_collector=collector_state, load_collector=load_collector_state,
                 state=TabularState(action_rng=action_rng, shaped_reward=shaped_reward, calibration=calibration))


def _modules(cfg: Config, cmdp: TabularCMDP, R: int, dt, learns_w: bool, explore: int):
    """The reward ``r_w = Phi w`` (``None`` when the reward lives in the critic), the constraint term ``Psi xi`` and
    the uniform policy with its own action generator (seeded from the config: a run does not depend on torch's
    global RNG, and a checkpoint resumes it)."""
    reward = None
    if learns_w:
        with config_errors("reward.features"):
            reward = LinearReward(make_features(cfg.reward.features, cmdp), R, dtype=dt)
    constraint = ConstraintTerm(cmdp.Psi, R, dtype=dt)
    action_rng = torch.Generator().manual_seed(int(cfg.seed) + 7727)
    policy = TabularPolicy.uniform(R, cmdp.n_states, cmdp.n_actions, dtype=dt,
                                   explore_eps=per_run_values(cfg.collector.explore_eps, R) if explore else 0.0,
                                   explore_envs=explore, generator=action_rng)
    return reward, constraint, policy, action_rng


def _expert_side(cfg: Config, cmdp: TabularCMDP, demos, R: int):
    """The expert sampler, the empirical occupancy ``mu_hat[R, S, A]`` (eq. (2.9)), the dual target and its
    calibration to the budget (``expert.calibrate``)."""
    with config_errors("runs"):
        expert = ExpertBuffer(demos, R, batch=int(cfg.expert.batch), seed=int(cfg.seed))
    expert_mu_hat = empirical_occupancy(expert.demos, cmdp.n_states, cmdp.n_actions, cmdp.gamma)      # [R, S, A]
    e = cfg.expert
    target_mu, calibration = expert_target(
        e.target, expert.demos, cmdp, sampled=cfg.occupancy == "sampled", max_steps=int(cfg.collector.max_steps),
        cloned_transitions=int(e.cloned_transitions), seed=int(cfg.seed) + 104729, calibrate=e.calibrate,
        calibrate_z=float(e.calibrate_z), calibrate_tol=float(e.calibrate_tol))
    return expert, expert_mu_hat, target_mu, calibration


def _lagrangian(reward, constraint, R: int, S: int, A: int, dt):
    """The Lagrangian reward ``r = Phi w - Psi xi`` (eq. (2.3)) as a callable, numpy on the parameters' memory on
    CPU; and the reward's numpy feature expectation (``None`` off CPU or without ``w``)."""
    on_cpu = constraint.Psi.device.type == "cpu"
    PsiT = constraint.Psi.reshape(S * A, -1).T.contiguous().numpy() if on_cpu else None
    table_np, expectation_np = reward.numpy_ops() if (reward is not None and on_cpu) else (None, None)

    def shaped_reward() -> torch.Tensor:
        """The Lagrangian reward of eq. (2.3), ``r = Phi w - Psi xi``, ``[R, S, A]``."""
        if torch.is_grad_enabled() or not on_cpu or reward is None:
            base = reward() if reward is not None else torch.zeros(R, S, A, dtype=dt)
            return base - constraint()
        r = table_np(reward.w.detach().numpy())
        r -= constraint.xi.detach().numpy() @ PsiT
        return torch.from_numpy(r).view(R, S, A)

    return shaped_reward, expectation_np


def _step_owners(owners: dict[str, Callable], policy_step, critic) -> dict[str, Callable]:
    """The dual steps' owners, plus the policy step's ``eta_pi`` and the critic's steps (``critic.etas``)."""
    if hasattr(policy_step, "set_eta"):
        owners["eta_pi"] = policy_step.set_eta
    for name in critic.etas:
        owners[name] = lambda v, n=name: critic.set_eta(n, v)
    return owners


def _averager(cfg: Config, schedule, policy, reward, critic) -> IterateAverager:
    """The iterate averager over the policy, ``w`` and what the critic asks to average (Q-CIRL's ``Q_r``)."""
    sources = {"policy": (lambda: policy.log_probs, True)}
    if reward is not None:
        sources["w"] = (lambda: reward.w, False)
    sources.update(getattr(critic, "averaged", {}))
    return IterateAverager(sources, cfg.average, cfg.average_follows_schedule, cfg.average_power, schedule)


@dataclass
class TabularState(LearnerState):
    """A tabular learner's own state: the policy's action generator and the Lagrangian reward ``r = Phi w - Psi xi``
    (eq. (2.3)) that the critic and the relabelling read."""

    action_rng: torch.Generator
    shaped_reward: Callable[[], torch.Tensor]
    calibration: Calibration | None = None   # the dual target's calibration to the budget (expert.calibrate)


def _collector(cfg: Config, cmdp: TabularCMDP, policy: TabularPolicy, R: int, explore: int):
    c = cfg.collector
    frames = int(c.max_steps) if c.frames_per_batch is None else int(c.frames_per_batch)  # steps per env per batch
    batch = [R, int(c.batch_size) + explore]
    if c.kind == "tabular":
        from .collectors import TabularCollector

        return TabularCollector(cmdp, policy, batch_size=batch, frames_per_batch=frames, max_steps=int(c.max_steps),
                                seed=int(cfg.seed), minimal=bool(c.minimal))
    from .collectors import make_torchrl_collector

    return make_torchrl_collector(cmdp, policy, batch_size=batch, frames_per_batch=frames,
                                  max_steps=int(c.max_steps), seed=int(cfg.seed))


def _reward_step_options(cfg: Config, reward: LinearReward, target_mu: torch.Tensor, dt) -> dict[str, Any]:
    """``dual.reward_kwargs``, plus what a step asks for by name: ``second_moment`` (``M = Phi^T diag(mu_E) Phi``,
    ``[R, D]`` for one-hot features, else ``[R, D, D]``; the chi2 reward step of :class:`~cirl_rl.core.dual.
    IQRewardStep`)."""
    import inspect

    cls = DUAL_REWARD_STEPS[cfg.dual.reward]
    opts = dict(cfg.dual.reward_kwargs)
    if "second_moment" in inspect.signature(cls).parameters:
        Phi, mu = reward.Phi.to(torch.float64), target_mu.to(torch.float64)
        if reward._state_onehot:
            M = reward.feature_expectation(mu)                         # diag: sum_a mu(s, a) Phi(s, a, s)^2
        else:
            M = torch.einsum("sad,sae,rsa->rde", Phi, Phi, mu)
        opts["second_moment"] = M.to(dt)
    return opts
