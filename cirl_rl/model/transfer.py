"""Reward transfer: solve a new CMDP with a learned reward and score the result under the true reward.

CIRL learns a reward so that it carries over to other constraints and other dynamics (thesis §4.2.2,
Fig. 4.5). Given rewards learned in a *source* world (``[R, S, A]``, one per run, as every training
checkpoint holds them) and a *target* world (other obstacles, other thresholds ``b``, other noise
or wind), this module

1. maps the reward onto the target's states (:func:`map_reward`: same grid, same cells, same
   actions, so state ``s`` is the same cell in both; anything else is an error naming the field);
2. solves the target CMDP of eq. (2.1) for that reward (:func:`solve_policies`): ``"entropy"``, the
   regularised constrained soft-optimal policy at the expert's ``beta`` (dual ascent with exact
   Newton steps on ``xi``, the convex program as a fall-back), or ``"lp"``, the unregularised LP
   (``beta = 0``) as in Fig. 4.5;
3. scores it against the target's own constrained expert ``pi_E'`` under the *true* reward
   (:func:`score`): the regret ``J_true(pi_E') - J_true(pi')``, the occupancy L1, the constraint
   violation.

``J_true(pi) = E[sum_t gamma^t r_true(s_t, a_t)] = r_true^T mu^pi / (1 - gamma)`` from ``nu0``, with
the normalised occupancy of eq. (2.2) and *without* the entropy term. For ``"entropy"`` the
reference ``pi_E'`` is the constrained soft-optimal policy of the true reward at the same ``beta``
(so the true reward has regret 0 and a better-than-expert return is a negative regret); for
``"lp"`` it is the LP optimum of the true reward.

Identification up to a constant. Exits are absorbing and keep paying their reward for ever
(``docs/concepts.md``), so every trajectory carries the same discounted mass ``1 / (1 - gamma)``
and the occupancy sums to one: ``(r + c)^T mu = r^T mu + c`` for *every* policy, and a constant
shift of the whole table (exits included) changes neither the solved policy nor the regret. A shift
of the non-exit states alone is not a constant in this sense: it is what an episodic reading
(exits end the episode with value 0) would do, and it changes which exit is worth reaching and when.
Rewards identified up to a constant (Schlaginhaufen & Kamgarpour, ICML 2023) therefore transfer
here. Potential shaping ``r + gamma P Phi - Phi`` (``Phi[S]``, with the source's ``P``) changes the
return of *every* occupancy that satisfies the flow constraints of that ``P`` by the same
``-(1 - gamma) nu0^T Phi``, so it too leaves the solution unchanged in a target with the same
dynamics, whatever its obstacles or thresholds; with other dynamics (noise, wind) it does not,
and a reward known only up to shaping need not transfer there.

A learned reward on a cell that was constrained in the source may be 0 by design (the
``states_unconstrained`` features of §4.1.5); where the target frees that cell, the reward there is
that 0.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from . import constrained, exact
from .cmdp import TabularCMDP
from .world import World, load_world

__all__ = [
    "SOLVERS",
    "Target",
    "TransferError",
    "check_same_grid",
    "evaluate",
    "load_target",
    "map_reward",
    "reward_distance",
    "score",
    "solve_policies",
    "stats",
    "true_return",
]

_DT = torch.float64
#: the ways to solve the target CMDP for a reward: regularised at beta (eq. (2.1)), or the LP (beta = 0)
SOLVERS = ("entropy", "lp")


class TransferError(ValueError):
    """A reward cannot be moved onto a target world (other grid, other actions); names the field."""


# ---------------------------------------------------------------------------------------------- worlds
def check_same_grid(source: World, target: World) -> None:
    """Raise :class:`TransferError` unless state ``s`` and action ``a`` mean the same in both worlds.

    Same number of cells per axis, same cell size and origin (so cell ``(i, j)`` is the same place),
    same action moves. Obstacles, exits, thresholds, noise, wind and gamma may differ.
    """
    checks = (
        ("dimensions", source.shape, target.shape, "cells per axis"),
        ("gridsize", source.gridsize, target.gridsize, "cell size (m)"),
        ("offset", tuple(round(x, 9) for x in source.origin), tuple(round(x, 9) for x in target.origin),
         "centre of cell (0, 0) (m)"),
        ("actions", source.actions.tolist(), target.actions.tolist(), "action moves"),
    )
    for fld, a, b, what in checks:
        if a != b:
            raise TransferError(
                f"{target.source}: field '{fld}': the target's {what} {b} differ from the source world's {a} "
                f"({source.source}); a learned reward lives on the source's cells, so a target must use the same "
                f"grid (edit obstacles, exits, b_values, noise or drift, not the grid)")


def map_reward(reward, source: World, target: World) -> torch.Tensor:
    """The learned reward ``[R, S, A]`` (or ``[S, A]``, ``[R, S]``, ``[S]``) on the target's states, ``[R, S, A]``.

    Worlds built from the same grid share cell indices (``s = i * ny + j``), so after
    :func:`check_same_grid` this is the identity map; a state-only reward is repeated over actions.
    """
    check_same_grid(source, target)
    r = exact.as64(reward)
    S, A = target.n_states, target.n_actions
    if r.shape[-1] == S and (r.ndim == 1 or (r.ndim == 2 and r.shape[-1] != A)):
        r = r.unsqueeze(-1).expand(*r.shape, A)  # state-only [*, S]
    if r.ndim == 2:
        r = r.unsqueeze(0)
    if r.ndim != 3 or r.shape[1:] != (S, A):
        raise TransferError(f"reward: expected [R, {S}, {A}] (or [R, {S}]) for {target.source}, got {tuple(r.shape)}")
    return r.clone()


@dataclass
class Target:
    """A target world with its reference solutions at one ``beta``.

    Attributes:
        name: short name (the file stem). world, cmdp: the target. beta: the expert's temperature.
        reference: solver name -> the true reward's policy ``[S, A]`` (``pi_E'``; the LP optimum for ``"lp"``).
        J_expert: solver name -> ``J_true(pi_E')``.
        ceiling: solver name -> regret of the zero reward (``[1]`` tensors after :func:`score`).
    """

    name: str
    world: World
    cmdp: TabularCMDP
    beta: float
    reference: dict[str, torch.Tensor] = field(default_factory=dict)
    J_expert: dict[str, float] = field(default_factory=dict)


def load_target(path: str | Path | World, beta: float, solvers: Sequence[str] = SOLVERS) -> Target:
    """Load a target world, check it is feasible (the LP of §3.4.1) and solve its true expert.

    Raises:
        WorldError: the world file is malformed.
        ConstraintInfeasibleError: no policy meets the target's ``b``; the message starts with the
            file and ``field 'b_values'`` and names each constraint, its ``b`` and the minimum cost.
    """
    world = path if isinstance(path, World) else load_world(path)
    cmdp = TabularCMDP.from_world(world)
    try:
        constrained.check_feasible(cmdp)
    except constrained.ConstraintInfeasibleError as e:
        raise constrained.ConstraintInfeasibleError(
            f"{world.source}: field 'b_values': {e}", constraint_ids=e.constraint_ids, b=e.b,
            min_costs=e.min_costs) from None
    name = Path(world.source).stem if world.source != "<dict>" else "target"
    t = Target(name=name, world=world, cmdp=cmdp, beta=float(beta))
    for solver in solvers:
        pi = solve_policies(cmdp, cmdp.r.unsqueeze(0), beta, solver, check=False)[0]
        t.reference[solver] = pi
        t.J_expert[solver] = float(true_return(cmdp, pi))
    return t


# ---------------------------------------------------------------------------------------------- solving
def _solve_one(cmdp: TabularCMDP, r: torch.Tensor, beta: float, solver: str) -> torch.Tensor:
    if solver == "lp":
        try:  # a vertex (HiGHS): deterministic except in at most K states, as Fig. 4.5
            return constrained.solve_lp(cmdp, reward=r).pi
        except RuntimeError:  # HiGHS and Clarabel disagree beyond 1e-7: Clarabel's optimum (ties mixed)
            return constrained.solve_lp(cmdp, reward=r, vertex=False).pi
    try:  # dual ascent with exact Newton steps: 7-10 soft solves on the 6x6 world
        return constrained.dual_ascent_expert(cmdp, beta, reward=r, check=False, tol=1e-10).pi
    except RuntimeError:  # a nearly flat dual (saturated policy): the exact convex program instead
        return constrained.solve_entropy_cmdp(cmdp, beta, reward=r).pi


def solve_policies(cmdp: TabularCMDP, reward, beta: float, solver: str = "entropy",
                   check: bool = True) -> torch.Tensor:
    """The policy ``[R, S, A]`` that solves the target CMDP (eq. (2.1)) for each run's reward ``[R, S, A]``.

    ``"entropy"``: ``max_pi r^T mu + beta H`` s.t. ``Psi^T mu <= (1 - gamma) b`` (dual ascent on ``xi``,
    :func:`~cirl_rl.model.constrained.dual_ascent_expert`); ``"lp"``: the same with ``beta = 0``
    (:func:`~cirl_rl.model.constrained.solve_lp`, the exact and possibly randomised optimum).
    """
    if solver not in SOLVERS:
        raise ValueError(f"solver: unknown {solver!r}; choose one of {list(SOLVERS)}")
    r = exact.as64(reward)
    if r.ndim == 2:
        r = r.unsqueeze(0)
    if check:
        constrained.check_feasible(cmdp)
    return torch.stack([_solve_one(cmdp, r[k], beta, solver) for k in range(r.shape[0])])


# ---------------------------------------------------------------------------------------------- scores
def true_return(cmdp: TabularCMDP, pi) -> torch.Tensor:
    """``J_true(pi) = E[sum_t gamma^t r(s_t, a_t) | s_0 ~ nu0] = r^T mu^pi / (1 - gamma)``, ``[*]``.

    ``cmdp.r`` is the true reward; no entropy term (eq. (2.2) for ``mu``).
    """
    mu = exact.occupancy(cmdp.P, cmdp.nu0, pi, cmdp.gamma)
    return (mu * cmdp.r).sum((-1, -2)) / (1 - cmdp.gamma)


def score(target: Target, pi, solver: str = "entropy") -> dict[str, torch.Tensor]:
    """Scores ``[R]`` of policies ``pi[R, S, A]`` in the target, against its true expert for ``solver``.

    Returns:
        ``regret`` ``J_true(pi_E') - J_true(pi)``; ``J`` ``J_true(pi)``; ``occupancy_l1``
        ``||mu^pi - mu^{pi_E'}||_1``; ``violation`` ``max_k (E[sum_t gamma^t psi_k] - b_k)_+`` in
        expected-cost units (comparable to ``b``); ``expected_costs`` ``[R, K]``.
    """
    cm = target.cmdp
    pi = exact.as64(pi)
    mu = exact.occupancy(cm.P, cm.nu0, pi, cm.gamma)
    mu_E = exact.occupancy(cm.P, cm.nu0, target.reference[solver], cm.gamma)
    J = (mu * cm.r).sum((-1, -2)) / (1 - cm.gamma)
    costs = exact.expected_costs(mu, cm.Psi, cm.gamma)                        # [R, K]
    viol = (costs - cm.b).clamp_min(0).amax(-1) if cm.n_constraints else torch.zeros(J.shape, dtype=_DT)
    return {"regret": target.J_expert[solver] - J, "J": J, "occupancy_l1": (mu - mu_E).abs().sum((-1, -2)),
            "violation": viol, "expected_costs": costs}


def train_reward(recipe: str | Path, config: str, world: str, out: Path, max_iter: int, runs: int,
                 root: Path | None = None) -> Path:
    """Train a reward where none is found: run ``recipe`` (e.g. ``recipes/sgda_cirl.py``) with ``config`` on ``world``
    for ``max_iter`` iterations and ``runs`` runs into ``out``; returns its ``checkpoint.pt``. What
    ``recipes/transfer.py`` and ``recipes/sb3_retrain.py`` do on a fresh checkout."""
    import importlib.util
    import sys

    root = Path(root) if root is not None else Path(__file__).resolve().parents[2]
    path = root / recipe
    spec = importlib.util.spec_from_file_location(f"_recipe_{Path(recipe).stem}", path)
    mod = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(path.parent))
    spec.loader.exec_module(mod)
    mod.main([f"config={config}", f"world={world}", f"output.dir={out}", f"max_iter={int(max_iter)}",
              f"runs={int(runs)}", "hooks.progress=false"])
    return Path(out) / "checkpoint.pt"


def epic(reward, world) -> torch.Tensor:
    """The EPIC distance ``[R]`` of rewards ``[R, S, A]`` to the world's true reward, on the world's own model
    (:func:`cirl_rl.model.metrics.epic_distance`: invariant to potential shaping and scale)."""
    from .cmdp import TabularCMDP
    from .metrics import epic_distance

    cm = TabularCMDP.from_world(world)
    return epic_distance(exact.as64(reward), cm.r, cm.P, cm.gamma, sas=False)


def reward_distance(reward, r_true) -> torch.Tensor:
    """Distance up to a constant, ``min_k ||r - (r_true + k)||_2 / sqrt(A)`` over ``[S, A]``, ``[R]``.

    The root mean over actions of the Table 4.2 distance, so that state-only and state-action
    rewards are on one scale: for a state-only reward it equals the state-vector distance that
    ``summary.json`` reports.
    """
    r, rt = exact.as64(reward), exact.as64(r_true)
    d = (r - rt).flatten(-2)
    return (d - d.mean(-1, keepdim=True)).norm(dim=-1) / math.sqrt(rt.shape[-1])


def stats(x) -> dict[str, Any]:
    """``{"per_run", "mean", "std"}`` (population std over runs, ddof 0, as every ``summary.json``)."""
    x = np.asarray(torch.as_tensor(x).detach().cpu().numpy() if isinstance(x, torch.Tensor) else x, dtype=np.float64)
    return {"per_run": x.tolist(), "mean": float(x.mean()), "std": float(x.std())}


def evaluate(rewards: Mapping[str, torch.Tensor], source: World, target: Target,
             solvers: Sequence[str] = ("entropy",), baselines: bool = True) -> dict[str, Any]:
    """Every reward of ``rewards`` (name -> ``[R, S, A]`` on ``source``) solved and scored in ``target``.

    With ``baselines`` the true reward (``"true_reward"``, regret 0) and the zero reward
    (``"zero_reward"``, the ceiling) are scored too. Returns ``{solver: {name: {"scores": ...,
    "policies": [R, S, A]}}}`` with the score tensors of :func:`score`.
    """
    out: dict[str, Any] = {}
    rs = {k: map_reward(v, source, target.world) for k, v in rewards.items()}
    if baselines:
        rs["true_reward"] = target.cmdp.r.unsqueeze(0)
        rs["zero_reward"] = torch.zeros_like(target.cmdp.r).unsqueeze(0)
    for solver in solvers:
        out[solver] = {}
        for name, r in rs.items():
            pi = solve_policies(target.cmdp, r, target.beta, solver, check=False)
            out[solver][name] = {"scores": score(target, pi, solver), "policies": pi}
    return out


# ---------------------------------------------------------------------------------------------- kinds of targets
_DYNAMICS_FIELDS = ("noise", "drift", "gamma", "actions")
_CONSTRAINT_FIELDS = ("obstacles", "b_values", "exits", "exit_reward", "nu0")


def world_kind(source: World, target: World) -> str:
    """``"new_constraints"`` (other obstacles, thresholds, exits or starts), ``"new_dynamics"`` (other
    noise or wind only), ``"same"`` or ``"new_constraints+dynamics"``."""
    s, t = source.spec, target.spec
    dyn = any(s.get(f) != t.get(f) for f in _DYNAMICS_FIELDS)
    con = any(s.get(f) != t.get(f) for f in _CONSTRAINT_FIELDS)
    return {(False, False): "same", (True, False): "new_dynamics", (False, True): "new_constraints",
            (True, True): "new_constraints+dynamics"}[(dyn, con)]


# ---------------------------------------------------------------------------------------------- reporting
def markdown_table(results: Mapping[str, Mapping[str, Mapping[str, Any]]], worlds: Sequence[str],
                   rows: Sequence[str], metric: str = "regret", fmt: str = "{:.3g} ± {:.2g}") -> str:
    """A markdown table ``rows x worlds`` of ``metric`` mean ± std from ``results[world][row][metric]``."""
    lines = ["| | " + " | ".join(worlds) + " |", "|---|" + "---|" * len(worlds)]
    for row in rows:
        cells = []
        for w in worlds:
            m = results.get(w, {}).get(row, {}).get(metric)
            cells.append("" if m is None else fmt.format(m["mean"], m["std"]))
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_regret_bars(results: Mapping[str, Mapping[str, Mapping[str, Any]]], worlds: Sequence[str],
                     algorithms: Sequence[str], path: str | Path, title: str = "") -> None:
    """Regret bar chart: one group per target world, one bar per algorithm (mean ± std over runs), the
    zero-reward ceiling written under each group's name."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    from ..core.io import atomic_write

    fig = Figure(figsize=(max(6.0, 1.4 * len(worlds) + 2), 4.2), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    n = max(len(algorithms), 1)
    width = 0.8 / n
    x = np.arange(len(worlds))
    for k, alg in enumerate(algorithms):
        m = [results[w][alg]["regret"]["mean"] if alg in results[w] else np.nan for w in worlds]
        s = [results[w][alg]["regret"]["std"] if alg in results[w] else np.nan for w in worlds]
        ax.bar(x - 0.4 + (k + 0.5) * width, m, width, yerr=s, capsize=2, label=alg)
    labels = [w.replace("gridworld_6x6_", "").replace("lab_maze_", "lab ") for w in worlds]
    if all("zero_reward" in results[w] for w in worlds):  # the ceiling under each group's name
        labels = [f"{n}\n(zero reward: {results[w]['zero_reward']['regret']['mean']:.2f})"
                  for n, w in zip(labels, worlds)]
    ax.axhline(0, color="black", lw=0.6)
    ax.set_xticks(x, labels, fontsize=8)
    ax.set_ylabel("regret  J_true(pi_E') - J_true(pi')")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=150))


def plot_regret_vs_distance(points: Mapping[str, tuple[np.ndarray, np.ndarray]], path: str | Path,
                            title: str = "", xlabel: str = "reward distance to r_E, up to a constant (source world)"
                            ) -> None:
    """Scatter of each run's reward distance (source world) against its mean regret over target worlds."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    from ..core.io import atomic_write

    fig = Figure(figsize=(5.5, 4.2), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    for alg, (d, r) in points.items():
        ax.scatter(d, r, s=18, label=alg)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("mean regret over the new-constraint worlds")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=150))


def spearman(x, y) -> float:
    """Spearman rank correlation of two 1-d arrays (no ties correction needed for continuous data)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if len(x) < 3:
        return float("nan")
    rx, ry = np.argsort(np.argsort(x)), np.argsort(np.argsort(y))
    return float(np.corrcoef(rx, ry)[0, 1])


# ---------------------------------------------------------------------------------------------- checkpoints
_SIZE_KEYS = ("runs", "max_iter", "seed")


def _own_sizes(config_name: str) -> dict | None:
    """The named config's own ``runs``, ``max_iter`` and ``seed`` (None when it is not a config of this checkout)."""
    from ..core.config import ConfigError, load_config

    try:
        base = load_config(config_name).to_dict()
    except (ConfigError, OSError, ValueError):
        return None
    return {k: base.get(k) for k in _SIZE_KEYS}


_UNREAD = object()


def overridden_sizes(config: dict, config_name: str, own=_UNREAD) -> dict[str, tuple]:
    """The keys among ``runs``, ``max_iter`` and ``seed`` in which a checkpoint's saved config differs from the named
    config's own values (a smoke run: ``runs=2 max_iter=500``): ``{key: (saved, the config's)}``. ``own``: those
    values, when the caller has read them already."""
    own = _own_sizes(config_name) if own is _UNREAD else own
    if own is None:
        return {}
    return {k: (config.get(k), own[k]) for k in _SIZE_KEYS if config.get(k) != own[k]}


def find_checkpoint(search: str | Path, config_name: str, grid: World | None = None) -> Path | None:
    """The checkpoint under ``search`` (any depth) of the config ``config_name`` on ``grid``'s grid: a run with the
    config's own sizes (``runs``, ``max_iter``, ``seed``) before one with overridden sizes (a smoke run), then the
    one with the most iterations, the newest among those. None when there is none."""
    from ..core.io import torch_load

    best, key = None, None
    own = _own_sizes(config_name)               # read once, compared with every candidate
    for p in Path(search).glob("**/checkpoint.pt"):
        try:
            data = torch_load(p, "training checkpoint")
        except Exception:  # a partial or foreign file: not a candidate
            continue
        cfg = data.get("config", {}) if isinstance(data, dict) else {}
        if cfg.get("config_name") != config_name or data.get("world") is None:
            continue
        if grid is not None:
            from .world import world_from_dict

            try:
                check_same_grid(world_from_dict(data["world"]), grid)
            except TransferError:
                continue
        k = (not overridden_sizes(cfg, config_name, own), int(data["state"].get("iteration", 0)), p.stat().st_mtime)
        if key is None or k > key:
            best, key = p, k
    return best


# ---------------------------------------------------------------------------------------------- recipe configs
def load_recipe_config(path: str | Path, argv: Sequence[str], schema=None):
    """A standalone recipe config (``recipes/configs/transfer.yaml``, ``sb3_retrain.yaml``): the YAML file holds
    the values, ``schema`` (a class of :mod:`cirl_rl.core.tool_schema`; default: the one named by the file's
    ``config_name``) what each key may be; ``key.sub=value`` overrides (YAML values) must name keys it has,
    once each.

    Raises :class:`~cirl_rl.core.config.ConfigError` naming the key, the file and what would fix it.
    """
    import copy
    import difflib

    import yaml

    from ..core import tool_schema
    from ..core.config import Config, ConfigError, check_no_repeats
    from ..core.schema import validate

    path = Path(path)
    data = yaml.safe_load(path.read_text()) or {}
    if schema is None:
        schema = {"transfer": tool_schema.TransferConfig, "sb3_retrain": tool_schema.SB3RetrainConfig}.get(
            data.get("config_name"))
    cfg = copy.deepcopy(data)
    check_no_repeats(argv)
    for ov in argv:
        if "=" not in ov:
            raise ConfigError(f"override '{ov}': expected key=value, e.g. output.dir=outputs/x")
        key, raw = ov.split("=", 1)
        try:
            val = yaml.safe_load(raw) if raw != "" else None
        except yaml.YAMLError:
            val = raw
        node, parts = cfg, key.strip().split(".")
        for i, p in enumerate(parts):
            if isinstance(node, dict) and i == len(parts) - 1 and i > 0 and ".".join(parts[:i]) == "algorithms":
                break                                              # algorithms.<name>={recipe, config}: a new one
            if not isinstance(node, dict) or p not in node:
                valid = sorted(node) if isinstance(node, dict) else []
                close = difflib.get_close_matches(p, valid, n=1)
                hint = f" (did you mean '{'.'.join(parts[:i] + [close[0]])}'?)" if close else ""
                raise ConfigError(f"override '{ov}': {path.name} has no key '{'.'.join(parts[:i + 1])}'{hint}; "
                                  f"valid keys here: {valid}")
            if i < len(parts) - 1:
                node = node[p]
        if isinstance(node.get(parts[-1]), dict) and not isinstance(val, dict):
            raise ConfigError(f"override '{ov}': key '{key}' of {path.name} is a section ({sorted(node[parts[-1]])});"
                              f" set one of its keys, e.g. {key}.{next(iter(node[parts[-1]]), 'x')}=...")
        node[parts[-1]] = val
    if schema is None:
        return Config.wrap(cfg)
    try:
        return Config.wrap(validate(cfg, schema))
    except ConfigError as e:
        raise ConfigError(f"{path.name} (or its override): {e}") from None
