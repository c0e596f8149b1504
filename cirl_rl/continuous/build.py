"""Building SAC-CIRL from the config: the same :class:`~cirl_rl.core.parts.Parts` the tabular learners fill.

=================  ==========================================  ==============================================
piece              SAC-CIRL                                     tabular SGDA-CIRL, for comparison
=================  ==========================================  ==============================================
collector          TorchRL ``Collector`` over ``UnicycleEnv``   ``TabularCollector``
                   ``[R, N]``, the actor acting
critic             :class:`~.sac.SACCritic`: replay, relabel,   ``TDCritic`` (soft TD on ``Q[R, S, A]``)
                   ``qvalue_v2_loss`` (``sac.loss``)
policy update      :class:`~.sac.SACActorStep`                  ``TablePolicyUpdate`` (NPG)
estimator          :class:`~.estimator.EpisodeExpectations`     ``SampledOccupancy``
dual steps         ``objectives.dual`` (the same classes)       ``objectives.dual``
=================  ==========================================  ==============================================

``sac.reward: env`` swaps the relabelling for the env's reward and the dual steps for
:class:`~cirl_rl.core.dual.NoDualStep`: plain SAC on the true reward, the baseline of the overhead bench.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch

from ..core.averaging import IterateAverager
from ..core.config import Config, ConfigError
from ..core.contracts import LearnerState
from ..core.dual import DUAL_CONSTRAINT_STEPS, DUAL_REWARD_STEPS
from ..core.dual_wiring import wire_duals
from ..core.options import check_dual_options, config_errors
from ..core.parts import ModulePolicyState, Parts
from ..core.schema import list_valued, per_run_values
from ..model.cmdp import TabularCMDP
from ..model.modules import ConstraintTerm
from .estimator import EpisodeExpectations, NoExpectations
from .evaluation import ContinuousEvaluationHook
from .expert import discounted_feature_expectation
from .features import CONTINUOUS_FEATURES, ContinuousReward, PositionFeatures
from .networks import ModeEnvsActor, input_boxes, input_map, make_actor
from .sac import ExpertTransitions, LagrangianRelabel, SACActorStep, SACCritic, TrueRewardRelabel
from .sac_losses import SAC_LOSSES, build_sac_loss
from .unicycle import UnicycleEnv, UnicycleParams

__all__ = ["ContinuousDemos", "SACState", "build_sac", "check_sac_config", "env_params", "tracker_kwargs",
           "training_env_params"]


def training_env_params(cfg: Config) -> UnicycleParams:
    """:func:`env_params` for the training env: with ``env.explore_starts``, and the shield only for ``env.shield:
    all`` (``deploy`` keeps it to the evaluations and the robot)."""
    return dataclasses.replace(env_params(cfg), explore_starts=float(cfg.env.get("explore_starts", 0.0)),
                               shield=cfg.env.get("shield") == "all")


def env_params(cfg: Config) -> UnicycleParams:
    """The config's ``env`` section as :class:`~cirl_rl.continuous.unicycle.UnicycleParams`: the env that the expert,
    the evaluations and the robot see (``explore_starts`` 0; :func:`build_sac` sets it on the training env alone; the
    stop shield on with ``env.shield`` ``all`` or ``deploy``, and :func:`build_sac` keeps it off the training env for
    ``deploy``)."""
    e = cfg.env
    kw: dict[str, Any] = dict(dt=float(e.dt), omega_max=float(e.omega_max), noise_rel=float(e.noise_rel),
                              noise_abs=float(e.noise_abs), max_steps=int(e.max_steps),
                              gamma=None if e.gamma is None else float(e.gamma), solid=tuple(e.solid),
                              start_jitter=float(e.start_jitter), action_repeat=int(e.get("action_repeat", 1)),
                              room_walls=str(e.get("room_walls", "stop")),
                              stop_constraints=tuple(e.get("stop_constraints", None) or ()),
                              stop_lookahead=float(e.get("stop_lookahead", 0.2)),
                              stop_margin=float(e.get("stop_margin", 0.05)),
                              shield=e.get("shield") in ("all", "deploy"))
    if e.v_max is not None:
        kw["v_max"] = float(e.v_max)
    seconds = e.get("budget_seconds")
    if seconds is not None:
        if not isinstance(seconds, (list, tuple)) or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                             for x in seconds):
            raise ConfigError(f"config key 'env.budget_seconds': {seconds!r} is not a list of numbers (discounted "
                              "seconds per constraint, e.g. [0.038]); null derives them (env.budget)")
        kw["budget"] = tuple(float(x) for x in seconds)
    try:
        return UnicycleParams(**kw)
    except ValueError as err:
        raise ConfigError(f"config section 'env': {err}") from None


def tracker_kwargs(cfg: Config) -> dict[str, Any]:
    """The config's tracking expert (``expert.handoff``, ``expert.turn_threshold``) as
    :class:`~cirl_rl.continuous.tracking_expert.TrackingExpert` keyword arguments: the demonstrations' and the
    budget's tracker are the same one."""
    from .tracking import TrackingGains
    from .tracking_expert import REACH_TOL

    ex = cfg.expert
    handoff = ex.get("handoff", None)
    if handoff is not None and float(handoff) < REACH_TOL:
        raise ConfigError(f"config key 'expert.handoff': {handoff!r} is inside the tracker's reach ({REACH_TOL} of a "
                          f"cell), where it stops anyway; set it in [{REACH_TOL}, 1), or null to stop at each centre")
    return {"handoff": None if handoff is None else float(handoff),
            "gains": TrackingGains(turn_threshold=float(ex.get("turn_threshold", 0.3)))}


def network_inputs(geometry, low: torch.Tensor, high: torch.Tensor, normalise: bool, fourier: float,
                   cell_embedding: bool) -> tuple[dict, dict]:
    """The actor's and the critics' input options (:func:`~.networks.input_map`): the box to ``[-1, 1]``
    (``sac.normalise``) with its Fourier basis (``sac.fourier``), and the grid of ``sac.cell_embedding``."""
    obs, both = ({}, {}) if not normalise else tuple(
        input_map(b) for b in input_boxes(geometry.lo, geometry.hi, low, high, tuple(geometry.shape), fourier))
    if cell_embedding:
        cells = (geometry.origin, float(geometry.gridsize), tuple(int(n) for n in geometry.shape))
        obs, both = {**obs, "cells": cells}, {**both, "cells": cells}
    return obs, both


def check_sac_config(cfg: Config) -> None:
    """The config errors of ``algorithm: sac`` that do not need the world."""
    if cfg.reward.features not in CONTINUOUS_FEATURES:
        raise ConfigError(f"config key 'reward.features': {cfg.reward.features!r} is not a state feature class a "
                          f"continuous learner can use; choose one of {list(CONTINUOUS_FEATURES)}")
    for key, name, reg in (("dual.reward", cfg.dual.reward, ("projected_gradient", "pid", "none")),
                           ("dual.constraint", cfg.dual.constraint, tuple(DUAL_CONSTRAINT_STEPS))):
        if name not in reg:
            raise ConfigError(f"config key '{key}': {name!r} is not available with algorithm: sac; choose one of "
                              f"{sorted(reg)}")
    check_dual_options(cfg)
    if float(cfg.sac.get("fourier", 0.0)) > 0 and not cfg.sac.normalise:
        raise ConfigError(f"config key 'sac.fourier': {cfg.sac.fourier} is a Fourier basis of the position mapped to "
                          "[-1, 1], which needs sac.normalise=true; set sac.normalise=true or sac.fourier=0")
    if cfg.sac.loss not in SAC_LOSSES:
        raise ConfigError(f"config key 'sac.loss': {cfg.sac.loss!r} is not a SAC loss; choose one of "
                          f"{sorted(SAC_LOSSES)} (cirl_rl/continuous/sac_losses.py)")
    tracker_kwargs(cfg)                                          # expert.handoff, before the demonstrations
    if cfg.expert.calibrate != "none":
        raise ConfigError(f"config key 'expert.calibrate': {cfg.expert.calibrate!r} tilts a tabular dual target; "
                          "SAC-CIRL reads its phi_E from the demonstrations as they are: set expert.calibrate=none")
    lists = list_valued(cfg)
    for key in ("optim.eta_q", "optim.eta_pi", "beta", "collector.explore_eps"):
        if key in lists:
            raise ConfigError(f"config key '{key}': one value per run is not supported with algorithm: sac; "
                              "give one number (recipes/sweep.py runs the values as separate trials)")
    bad = [k for k in cfg.optim.decay if k not in ("eta_w", "eta_xi")]
    if bad and cfg.optim.schedule != "constant":
        raise ConfigError(f"config key 'optim.decay': {bad} have no step in SAC-CIRL (Adam steps sac.lr_actor, "
                          "sac.lr_q); keep eta_w and eta_xi only")
    env_params(cfg).validate()
    if int(round(float(cfg.sac.expert_fraction) * int(cfg.sac.batch_size))) >= int(cfg.sac.batch_size):
        raise ConfigError("config key 'sac.expert_fraction' leaves no policy transitions in a minibatch; "
                          "keep it below 1 (e.g. 0.25)")
    if int(cfg.sac.batch_size) > int(cfg.sac.buffer_size):
        raise ConfigError(f"config key 'sac.batch_size' ({cfg.sac.batch_size}) exceeds 'sac.buffer_size' "
                          f"({cfg.sac.buffer_size}); lower the batch or enlarge the buffer")
    with config_errors("projection.kind", {"radius": "projection.radius"}):
        if cfg.dual.reward != "none":
            DUAL_REWARD_STEPS[cfg.dual.reward](1.0, projection=cfg.projection.kind,
                                               radius=per_run_values(cfg.projection.radius, int(cfg.runs)))


class ContinuousDemos:
    """The expert's continuous demonstrations ``[N, T]``, shared by every run (no expert batches are drawn:
    SAC-CIRL reads only their feature expectation ``phi_E``)."""

    def __init__(self, demos):
        self.demos = demos

    def sample(self):  # pragma: no cover - no SAC-CIRL piece reads expert batches
        raise TypeError("SAC-CIRL reads no expert batches")

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, st: dict[str, Any]) -> None: ...


def build_sac(cfg: Config, cmdp: TabularCMDP, demos) -> Parts:
    """The pieces of SAC-CIRL for the world of ``cmdp`` and the continuous demonstrations ``demos[N, T]``."""
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    check_sac_config(cfg)
    world = cmdp.world
    if world is None:
        raise ConfigError("algorithm: sac needs a world file (config key 'world'), not a bare CMDP")
    if cfg.env.budget == "tracker" and cfg.env.get("budget_seconds") is None:
        raise ConfigError("config key 'env.budget_seconds' is null with env.budget: tracker; the derived thresholds "
                          "are written there by cirl_rl.app.continuous_experiment.prepare_continuous (as "
                          "recipes/sac_cirl.py does): call it first, or set env.budget=cell_time")
    R, N, s = int(cfg.runs), int(cfg.env.num_envs), cfg.sac
    params = env_params(cfg)
    torch.manual_seed(int(cfg.seed))                       # replay sampling and the actor's draws
    env = UnicycleEnv(world, training_env_params(cfg), batch_size=(R, N), seed=int(cfg.seed))
    # the first n_explore envs of each run start anywhere, the last n_mode act with the mode, the rest sample from nu0
    exploring = env.explore_envs.cpu()
    n_mode, n_explore = int(s.get("mode_envs", 0)), int(exploring.reshape(-1, N)[0].sum())
    if n_explore + n_mode >= N:
        raise ConfigError(f"config keys 'env.explore_starts' ({env.params.explore_starts}: {n_explore} envs) and "
                          f"'sac.mode_envs' ({n_mode}) leave none of the {N} training envs per run sampling the actor "
                          "from the world's nu0 (the feature estimate needs one); lower them or raise env.num_envs")
    mode_mask = (torch.arange(N) >= N - n_mode).expand(R, N).clone()       # the last n_mode envs of each run
    gamma, gamma_dt, k = float(env.gamma), float(env.gamma_dt), int(params.action_repeat)   # per env step, per dt
    features = PositionFeatures(cfg.reward.features, cmdp, env.geometry)
    reward = ContinuousReward(features, R, cmdp.n_actions)
    constraint = ConstraintTerm(cmdp.Psi, R, dtype=torch.float32)
    gen = torch.Generator().manual_seed(int(cfg.seed) + 1)
    low, high = env.action_spec.space.low[0, 0].clone(), env.action_spec.space.high[0, 0].clone()
    obs_dim = int(env.observation_spec["observation"].shape[-1])
    obs_box, in_box = network_inputs(env.geometry, low, high, bool(s.normalise), float(s.get("fourier", 0.0)),
                                     bool(s.get("cell_embedding", False)))
    actor = make_actor(R, obs_dim, low, high, int(s.hidden), int(s.depth), gen, obs_box)
    alpha = float(s.alpha) if s.alpha is not None else float(cfg.beta)
    sac_loss = build_sac_loss(str(s.loss), actor, R, obs_dim, int(low.numel()), int(s.hidden), int(s.depth), alpha,
                              gamma, float(s.tau), gen, in_box=in_box)
    loss = sac_loss.loss
    expert_batch = int(round(float(s.expert_fraction) * int(s.batch_size)))
    replay = TensorDictReplayBuffer(storage=LazyTensorStorage(int(s.buffer_size)),
                                    batch_size=int(s.batch_size) - expert_batch)
    plain = s.reward == "env"
    relabel = TrueRewardRelabel() if plain else LagrangianRelabel(features, reward, constraint, gamma_dt, params.dt, k)
    expert = ExpertTransitions(demos, torch.Generator().manual_seed(int(cfg.seed) + 2), k, gamma_dt) \
        if expert_batch else None
    critic = SACCritic(loss, replay, relabel, float(s.lr_q), float(s.lr_actor), sac_loss.target,
                       warmup=max(int(s.init_random_frames), int(s.batch_size)), q_params=sac_loss.q_params,
                       actor_params=sac_loss.actor_params, expert=expert, expert_batch=expert_batch)
    behaviour = ModeEnvsActor(actor, mode_mask.to(env.device), low, high) if n_mode else actor
    collector = Collector(env, behaviour, frames_per_batch=R * N * int(s.frames_per_batch), total_frames=-1,
                          init_random_frames=R * int(s.init_random_frames), auto_register_policy_transforms=False)

    # the demonstrations are 10 Hz (one physics step a row): their expectation with the per-dt discount
    phi_E = discounted_feature_expectation(demos, lambda xy: features(xy), gamma_dt).to(torch.float32)
    phi_E = phi_E.expand(R, features.dim).clone()                                          # [R, D]
    # the dual steps' units are the tabular ones (normalised occupancy): (1 - gamma) b / dt for b in seconds
    budget = ((1.0 - gamma_dt) / params.dt * env.budget).to(torch.float32)                # [K]
    warmup_steps = -(-int(s.init_random_frames) // N)                                    # per env
    estimator = NoExpectations(phi_E, budget) if plain else \
        EpisodeExpectations(features, gamma_dt, R, N, phi_E, budget, params.dt, int(s.window), warmup_steps, k,
                            counted=~exploring & ~mode_mask, cost_counted=(~exploring & mode_mask) if n_mode else None)
    duals = wire_duals(cfg, R, plain=plain)
    averager = IterateAverager({"w": (lambda: reward.w, False)}, cfg.average, cfg.average_follows_schedule,
                               cfg.average_power, duals.schedule)
    return Parts(reward=reward, constraint=constraint, policy=actor, critic=critic, policy_update=SACActorStep(),
                 policy_state=ModulePolicyState(), estimator=estimator, reward_step=duals.reward_step,
                 constraint_step=duals.constraint_step, averager=averager, schedule=duals.schedule,
                 base_eta=duals.base_eta, eta_owners=duals.owners, collector=collector,
                 expert=ContinuousDemos(demos), expert_mu_hat=None, expert_target_mu=None, phi_E=phi_E,
                 budget=budget, evaluation=ContinuousEvaluationHook, state_only=True,
                 state=SACState(env=env, params=params, features=features, loss=loss, gamma=gamma,
                                budget_seconds=env.budget.to(torch.float32)))


@dataclass
class SACState(LearnerState):
    """SAC-CIRL's own state: the training env and its parameters, the reward features, the SAC loss, the
    per-step discount, the budget in seconds, and the expert's scores once the experiment computed them."""

    env: UnicycleEnv
    params: UnicycleParams
    features: PositionFeatures
    loss: Any
    gamma: float
    budget_seconds: torch.Tensor
    expert_scores: dict | None = None
    selection: dict | None = None            # which iterate each run deployed (sac.select), set at the end
    last_iterate: dict | None = None         # the last iterate's actor weights when other iterates were deployed
