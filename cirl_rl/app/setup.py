"""A run's set-up: the exact expert (cached), its demonstrations (cached) and the LP sanity check (§3.4.1)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ..core.config import Config, ConfigError
from ..core.io import InputError
from ..model.world import World
from .entry import input_file, world_of
from .lazy import constrained, exact, torch
from .resume import check_resume_file

if TYPE_CHECKING:
    from tensordict import TensorDict

    from ..core.trainer import ExpertInfo
    from ..model.cmdp import TabularCMDP


def pm5_convergence(*args, **kwargs):
    """:func:`cirl_rl.core.hooks.pm5_convergence` (imported on first use)."""
    from ..core.hooks import pm5_convergence as f

    return f(*args, **kwargs)



def first_episode_mask(td):
    """:func:`cirl_rl.model.estimation.first_episode_mask` (imported on first use)."""
    from ..model.estimation import first_episode_mask as f

    return f(td)



def make_expert(cmdp: TabularCMDP, beta: float, method: str = "dual_ascent") -> ExpertInfo:
    """The constrained soft-optimal expert of eq. (2.1) for the CMDP's reward (§4.1.2).

    ``dual_ascent``: the thesis's dual ascent on ``xi`` over exact soft solves (Newton steps);
    ``convex``: the exact convex program (Clarabel). Both agree to 1e-5 in occupancy (tested).
    """
    from ..core.trainer import ExpertInfo

    if method == "dual_ascent":
        sol = constrained.dual_ascent_expert(cmdp, beta)
        return ExpertInfo(r=cmdp.r.clone(), pi=sol.pi, mu=sol.mu, xi=sol.xi)
    if method == "convex":
        sol = constrained.solve_entropy_cmdp(cmdp, beta)
        mu = exact.occupancy(cmdp.P, cmdp.nu0, sol.pi, cmdp.gamma)
        return ExpertInfo(r=cmdp.r.clone(), pi=sol.pi, mu=mu, xi=getattr(sol, "xi", None))
    raise ConfigError(f"config key 'expert.method': unknown {method!r}; choose 'dual_ascent' or 'convex'")



def sample_demonstrations(cmdp: TabularCMDP, pi: torch.Tensor, n: int, horizon: int, seed: int,
                          runs: int | None = None) -> TensorDict:
    """``n`` expert trajectories of at most ``horizon`` steps through :class:`TabularEnv` (per run if ``runs``).

    Each row holds one episode from ``s0 ~ nu0``; steps after it ends are padding with ``mask`` False.

    Returns:
        TensorDict ``[n, horizon]`` (or ``[runs, n, horizon]``) in the TorchRL layout plus ``mask``.
    """
    from ..tabular.env import TabularEnv
    from ..tabular.policy import TabularPolicy

    batch = [n] if runs is None else [runs, n]
    env = TabularEnv(cmdp, batch_size=batch, max_steps=horizon, seed=seed,
                     positions=cmdp.world is not None)
    g = torch.Generator().manual_seed(seed + 7919)
    lp = torch.log(torch.as_tensor(pi, dtype=torch.float64).clamp_min(0))
    if runs is not None and lp.ndim == 2:
        lp = lp.expand(runs, *lp.shape)
    policy = TabularPolicy(lp, generator=g)
    with torch.no_grad():
        td = env.rollout(horizon, policy, break_when_any_done=False)
    td.set("mask", first_episode_mask(td))
    return td



def _cached_expert(cfg: Config, cmdp: TabularCMDP, world: World) -> tuple[float, ExpertInfo]:
    """The LP value of the sanity check (§3.4.1) and the expert, through :func:`cirl_rl.core.cache.cached`."""
    from ..core.cache import cached
    from ..core.trainer import ExpertInfo

    fp = world.fingerprint()
    lp = cached("lp", {"fingerprint": fp}, lambda: {"value": torch.tensor(float(constrained.solve_lp(cmdp).value))})
    beta, method = float(cfg.expert.beta), str(cfg.expert.method)

    def compute():
        e = make_expert(cmdp, beta, method)
        return {"pi": e.pi, "mu": e.mu, **({"xi": e.xi} if e.xi is not None else {})}

    ex = cached("expert", {"fingerprint": fp, "beta": beta, "method": method}, compute)
    return float(lp["value"]), ExpertInfo(r=cmdp.r.clone(), pi=ex["pi"], mu=ex["mu"], xi=ex.get("xi"))



def _cached_demos(cfg: Config, cmdp: TabularCMDP, world: World, expert: ExpertInfo) -> TensorDict:
    from tensordict import TensorDict

    from ..core.cache import cached

    n, horizon, seed, runs = (int(cfg.expert.n_trajectories), int(cfg.expert.horizon), int(cfg.expert.seed),
                              int(cfg.runs))
    key = {"fingerprint": world.fingerprint(), "beta": float(cfg.expert.beta), "method": str(cfg.expert.method),
           "n": n, "horizon": horizon, "seed": seed, "runs": runs}

    def compute():
        td = sample_demonstrations(cmdp, expert.pi, n, horizon, seed=seed, runs=runs)
        return {"batch_size": torch.tensor(list(td.batch_size)), **dict(td.flatten_keys(".").items())}

    d = dict(cached("demos", key, compute))
    batch = [int(x) for x in d.pop("batch_size").tolist()]
    return TensorDict(d, batch_size=batch).unflatten_keys(".")



def prepare(cfg: Config) -> tuple[TabularCMDP, ExpertInfo, TensorDict, dict[str, Any]]:
    """World -> CMDP -> LP sanity check (§3.4.1) -> expert -> demonstrations, as the config says.

    The LP value, the expert and the sampled demonstrations come from the on-disk cache
    (:mod:`cirl_rl.core.cache`) when a run with the same world, config values and code made them before.
    """
    from ..model.cmdp import TabularCMDP
    from ..model.demos import load_demonstrations

    world = world_of(cfg)
    demos_path = input_file(cfg, "expert.demos", "demonstrations file")
    loaded = None
    if demos_path is not None:  # read and checked before any work
        try:
            loaded = load_demonstrations(demos_path, world)
        except InputError as e:
            raise type(e)(f"config key 'expert.demos': {e}") from None
    if cfg.get("resume"):
        check_resume_file(cfg.resume, world, cfg)
    torch.set_num_threads(int(cfg.get("threads", 1) or 1))
    cmdp = TabularCMDP.from_world(world)
    lp_value, expert = _cached_expert(cfg, cmdp, world)  # the LP raises ConstraintInfeasibleError naming b_values
    info: dict[str, Any] = {"lp_value": lp_value}
    costs = exact.expected_costs(expert.mu, cmdp.Psi, cmdp.gamma)
    print(f"{world.source}: {world.shape[0]}x{world.shape[1]} cells, {cmdp.n_actions} actions, "
          f"constraints {list(cmdp.constraint_ids)} with b={[round(x, 5) for x in cmdp.b.tolist()]}; "
          f"LP sanity check feasible (value {lp_value:.4f}); expert beta={cfg.expert.beta}: "
          f"xi={[round(x, 4) for x in (expert.xi.tolist() if expert.xi is not None else [])]}, "
          f"expected costs {[round(x, 5) for x in costs.tolist()]}", flush=True)
    if loaded is not None:
        demos = loaded.td
        info["demos"] = str(cfg.expert.demos)
    else:
        demos = _cached_demos(cfg, cmdp, world, expert)
        info["demos"] = f"sampled: {int(cfg.runs)} x {int(cfg.expert.n_trajectories)} x {int(cfg.expert.horizon)}"
    return cmdp, expert, demos, info
