"""The continuous expert: the world's constrained tabular expert driven cell to cell by a tracker.

This is how the lab's robots produce demonstrations: a tabular policy ``pi_E[S, A]`` picks the next
cell, and a tracking controller drives the unicycle to that cell's centre
(:class:`TrackingExpert`). The tabular expert is followed step by step; the env's actuation noise
(:class:`~cirl_rl.continuous.unicycle.UnicycleEnv`) plays the part of the tabular noise.

The module also holds what scores a continuous policy, expert or learner alike:

* :func:`collect_demonstrations` rolls ``n`` expert episodes in parallel (batch ``[n]``);
* :func:`save_continuous_demonstrations` / :func:`load_continuous_demonstrations` write and read
  them with the world fingerprint check of :mod:`cirl_rl.model.demos` and a check of the env parameters;
* :func:`rollout_metrics` and :func:`evaluate_policy`: success rate, true discounted return and
  cost, episode length;
* :func:`discounted_feature_expectation` and :func:`discounted_cost_expectation`: the sampled
  ``phi_pi[..., D]`` and ``c_pi[..., K]`` that the dual steps (:mod:`cirl_rl.core.dual`)
  consume, the continuous analogue of eq. (2.2) / (2.9).

Rollout layout. Every function here reads TensorDicts ``[*B, M, T]``: ``M`` episodes of at most
``T`` steps, time last, each row one episode from its reset at ``t = 0``, with a ``mask [*B, M, T]``
(bool) that is True on the valid steps of that episode (up to and including its terminal step) and
False on the padding after it. TorchRL keys (``shared/GUIDE.md``): ``observation``, ``pose``,
``cell``, ``step_count``, ``action`` at the root; ``observation``, ``pose``, ``cell``, ``reward``,
``constraint_cost``, ``terminated``, ``truncated``, ``done`` under ``"next"``.

Examples:
    >>> from cirl_rl.model.cmdp import TabularCMDP
    >>> from cirl_rl.app.experiment import make_expert
    >>> from cirl_rl.continuous.unicycle import UnicycleParams
    >>> from cirl_rl.model.world import load_world
    >>> world = load_world("envs/gridworld_6x6.json")
    >>> pi_E = make_expert(TabularCMDP.from_world(world), beta=0.1).pi
    >>> td = collect_demonstrations(world, pi_E, n_episodes=16, params=UnicycleParams(), seed=0)
    >>> m = rollout_metrics(td, gamma=0.99)
    >>> sorted(m)
    ['discounted_cost', 'discounted_return', 'episode_length', 'success_rate']
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ..core.io import InputError, atomic_torch_save, fmt_num, torch_load
from ..model.demos import CONTINUOUS_FORMAT, DemoWorldMismatchError, world_diff
from ..model.demos import FORMAT as TABULAR_FORMAT
from ..model.world import World, world_from_dict

__all__ = [
    "FORMAT", "DemoParamsMismatchError", "TrackingExpert", "TrackingGains", "collect_demonstrations",
    "discounted_cost_expectation", "discounted_feature_expectation", "evaluate_policy", "kanayama_control",
    "load_continuous_demonstrations", "rollout", "rollout_metrics", "save_continuous_demonstrations",
    "wall_blocked_moves",
]

FORMAT = CONTINUOUS_FORMAT


class DemoParamsMismatchError(DemoWorldMismatchError):
    """Continuous demonstrations recorded with other env parameters (``dt``, ``v_max``, ...) than asked for."""


def _wrap(a: torch.Tensor) -> torch.Tensor:
    """Angles to ``(-pi, pi]``."""
    return torch.atan2(torch.sin(a), torch.cos(a))


# --------------------------------------------------------------------------- the tracking law
@dataclass(frozen=True)
class TrackingGains:
    """Gains of the tracking law of :class:`TrackingExpert` (see :func:`kanayama_control`).

    Lengths are in cells, so one set of gains fits the 1 m cells of the 6x6 world and the 0.2 m
    cells of the lab maze: with the cell side ``g``, ``k_y = c_y / g**2`` (1/m^2) and
    ``k_th = c_th / g`` (1/m). ``c_y = c_th**2 / 4`` damps the lateral error critically along the
    path (its error dynamics in arc length are ``e'' + k_th e' + k_y e = 0``).

    Attributes:
        k_x: along-track gain (1/s), Kanayama's ``K_x``.
        c_y: lateral gain in cells (Kanayama's ``K_y = c_y / g**2``).
        c_th: heading gain in cells (Kanayama's ``K_theta = c_th / g``).
        k_turn: heading lock (1/s), on the spot and while driving.
        turn_threshold: heading error (rad) above which the robot turns on the spot (``v = 0``).
        slow_down: distance to the target, in cells, over which the reference speed tapers to 0.
    """

    k_x: float = 1.0
    c_y: float = 4.0
    c_th: float = 4.0
    k_turn: float = 5.0
    turn_threshold: float = 0.3
    slow_down: float = 0.3

    def validate(self) -> None:
        for name in ("k_x", "c_y", "c_th", "k_turn", "turn_threshold", "slow_down"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(f"TrackingGains: field '{name}': expected a positive number, got {fmt_num(v)}")


def kanayama_control(pose: torch.Tensor, ref: torch.Tensor, v_ref: torch.Tensor, gains: TrackingGains,
                     gridsize: float, v_max: float, omega_max: float) -> torch.Tensor:
    """Batched tracking law: the unicycle at ``pose`` tracks the static reference pose ``ref``.

    The errors are Kanayama's, in the robot frame (Kanayama et al., "A stable tracking control
    method for an autonomous mobile robot", ICRA 1990, eq. (3)); the robot layer's
    ``cirl_rl_robot.controller.TrackingController`` uses the same law for one robot::

        e_x  =  cos(th) (x_r - x) + sin(th) (y_r - y)
        e_y  = -sin(th) (x_r - x) + cos(th) (y_r - y)
        e_th = wrap(th_r - th)

    Turn on the spot while the heading error is large, else drive (Kanayama's law, eq. (4), with
    ``omega_r = 0`` and the heading lock ``k_turn e_th`` of the robot layer)::

        |e_th| >  turn_threshold:  v = 0,
                                   omega = k_turn e_th
        |e_th| <= turn_threshold:  v = clip(v_r cos(e_th) + k_x e_x, 0, v_max),
                                   omega = v_r (k_y e_y + k_th sin(e_th)) + k_turn e_th

    with ``omega`` clipped to ``[-omega_max, omega_max]``. The reference speed ``v_r`` is given
    (:class:`TrackingExpert` tapers it near the target), and ``k_y = c_y / g**2``,
    ``k_th = c_th / g`` for the cell side ``g``.

    Args:
        pose: ``[..., 3]`` ``(x, y, theta)``, metres and radians.
        ref: ``[..., 3]`` reference ``(x_r, y_r, theta_r)``.
        v_ref: ``[...]`` reference speed ``v_r`` (m/s, >= 0).
        gains: the gains.
        gridsize: cell side ``g`` (metres).
        v_max, omega_max: the action bounds.

    Returns:
        ``[..., 2]`` action ``(v, omega)``, ``0 <= v <= v_max``, ``|omega| <= omega_max``.
    """
    x, y, th = pose.unbind(-1)
    dx, dy = ref[..., 0] - x, ref[..., 1] - y
    c, s = torch.cos(th), torch.sin(th)
    e_x = c * dx + s * dy
    e_y = -s * dx + c * dy
    e_th = _wrap(ref[..., 2] - th)
    k_y, k_th = gains.c_y / gridsize ** 2, gains.c_th / gridsize
    drive = e_th.abs() <= gains.turn_threshold
    v = torch.where(drive, (v_ref * torch.cos(e_th) + gains.k_x * e_x).clamp(0.0, v_max), torch.zeros_like(e_x))
    w = gains.k_turn * e_th + torch.where(drive, v_ref * (k_y * e_y + k_th * torch.sin(e_th)), torch.zeros_like(e_x))
    return torch.stack([v, w.clamp(-omega_max, omega_max)], dim=-1)


# --------------------------------------------------------------------------- the expert
def wall_blocked_moves(world: World, params: Any, succ: torch.Tensor, reach_tol: float) -> torch.Tensor:
    """``[S, A]`` bool: the straight leg of move ``a`` from cell ``s`` touches a solid wall.

    A leg runs from near the centre of ``s`` (within ``reach_tol * gridsize``) to the centre of
    ``succ[s, a]``; it is walled if the chord between the centres, or either of the two parallel
    chords offset sideways by ``reach_tol * gridsize``, touches a wall of ``params.solid``
    (:meth:`~cirl_rl.continuous.unicycle.UnicycleGeometry.blocked`). No solid walls: all False.
    """
    S, A = succ.shape
    if not tuple(getattr(params, "solid", ()) or ()):
        return torch.zeros(S, A, dtype=torch.bool)
    from .unicycle import UnicycleGeometry

    geo = UnicycleGeometry.from_world(world, params)
    c = torch.as_tensor(world.state_positions(), dtype=torch.float32)
    p0, p1 = c[:, None, :].expand(S, A, 2).reshape(-1, 2), c[succ].reshape(-1, 2)
    d = p1 - p0
    side = torch.stack([-d[:, 1], d[:, 0]], dim=-1)
    side = side / side.norm(dim=-1, keepdim=True).clamp_min(1e-12) * (reach_tol * world.gridsize)
    moving = d.norm(dim=-1) > 0
    hit = torch.zeros(S * A, dtype=torch.bool)
    for off in (0.0, 1.0, -1.0):
        hit |= geo.blocked(p0 + off * side, p1 + off * side)
    return (hit & moving).reshape(S, A)


class TrackingExpert(TensorDictModuleBase):
    """The tabular expert ``pi_E[S, A]`` driven cell to cell by a tracking controller, batched.

    A TorchRL policy: it reads ``"pose"`` (or ``"observation"`` = ``(x, y, cos th, sin th)``),
    ``"cell"`` and ``"step_count"`` and writes ``"action"`` ``[*B, 2]`` = ``(v, omega)``, for any
    batch shape ``[*B]``, in pure torch. Use it as the policy of ``env.rollout(...)``, of
    :func:`rollout` or of a ``torchrl.collectors.Collector``.

    Per env it keeps a *leg*: a target cell ``g``, the leg's heading ``th_r`` and its age.

    1. A new leg starts at an episode start (``step_count == 0``), when the robot is within
       ``reach_tol * gridsize`` of the target's centre, when a leg is older than
       ``max_leg_steps``, and when the robot drove but did not move (a wall held it):
       ``a ~ pi_E(. | s)`` for the current cell ``s`` (``argmax`` if ``greedy``) and
       ``g = move(s, a)``, the intended neighbour without the tabular noise (a move off the grid
       keeps ``s``, as :meth:`World.move`). With solid walls (``params.solid``), moves whose leg
       would touch a wall (:func:`wall_blocked_moves`) are dropped from ``pi_E(. | s)`` and the
       rest renormalised: the tabular model lets the expert cross a wall's cell at a cost, the
       robot cannot cross the wall itself. The leg's heading
       is the bearing from the robot's position ``p_0`` to the centre ``c_g``:
       ``th_r = atan2(c_g - p_0)``; a leg that stays in its cell keeps the robot's heading.
    2. The robot tracks the reference pose ``(c_g, th_r)`` with :func:`kanayama_control`: it turns
       on the spot towards ``th_r``, then drives along the leg with the reference speed
       ``v_r = v_max * clip(e_x / (slow_down * g), 0, 1)`` that tapers to 0 at the target.
    3. A leg whose target falls behind the robot (``e_x < 0``, overshoot) is re-aimed:
       ``th_r = atan2(c_g - p)`` from the current position.

    So each tabular step of ``pi_E`` becomes one leg of a few tens of env steps, and the env's
    actuation noise stands in for the tabular noise.

    Args:
        world: the world ``pi_E`` was solved in.
        pi_E: ``[S, A]`` tabular policy (rows on the simplex).
        params: the env's :class:`~cirl_rl.continuous.unicycle.UnicycleParams` (``dt``, ``v_max``,
            ``omega_max``).
        reach_tol: the target is reached within ``reach_tol * gridsize`` of its centre.
        gains: :class:`TrackingGains`.
        greedy: follow ``argmax_a pi_E(a | s)`` instead of sampling.
        seed: seed of the expert's own generator (the action draws).
        max_leg_steps: steps after which a leg is given up and a new action drawn (default: three
            times a leg's nominal time, a half turn plus one cell at ``v_max``).
    """

    def __init__(self, world: World, pi_E: torch.Tensor, params: Any, *, reach_tol: float = 0.15,
                 gains: TrackingGains = TrackingGains(), greedy: bool = False, seed: int = 0,
                 max_leg_steps: int | None = None):
        super().__init__()
        pi = torch.as_tensor(pi_E, dtype=torch.float64)
        S, A = world.n_states, world.n_actions
        if pi.shape != (S, A):
            raise InputError(f"TrackingExpert: pi_E has shape {list(pi.shape)}, expected [{S}, {A}] for world "
                             f"{world.source} ({world.shape[0]}x{world.shape[1]} cells, {A} actions)")
        if not bool(torch.isfinite(pi).all()) or bool((pi < 0).any()):
            raise InputError("TrackingExpert: pi_E holds negative or non-finite probabilities")
        if not (0.0 < reach_tol < 0.5):
            raise InputError(f"TrackingExpert: reach_tol={fmt_num(reach_tol)}: expected a fraction of the cell "
                             f"side in (0, 0.5)")
        gains.validate()
        self.world, self.params, self.gains = world, params, gains
        self.greedy, self.seed = bool(greedy), int(seed)
        self.gridsize = float(world.gridsize)
        self.reach = float(reach_tol) * self.gridsize
        self.v_max, self.omega_max, self.dt = float(params.v_max), float(params.omega_max), float(params.dt)
        if max_leg_steps is None:
            nominal = (math.pi / self.omega_max + self.gridsize / self.v_max) / self.dt
            max_leg_steps = int(math.ceil(3 * nominal))
        self.max_leg_steps = int(max_leg_steps)
        succ = torch.tensor([[world.move(s, a) for a in range(A)] for s in range(S)], dtype=torch.long)
        self.walled = wall_blocked_moves(world, params, succ, reach_tol)
        allowed = pi * ~self.walled
        pi = torch.where(allowed.sum(-1, keepdim=True) > 0, allowed, pi)  # every move walled: keep pi_E's row
        cdf = (pi / pi.sum(-1, keepdim=True)).cumsum(-1)
        cdf[:, -1] = 2.0  # u in [0, 1) always lands on an action
        self.register_buffer("_cdf", cdf.to(torch.float32))
        self.register_buffer("_greedy_action", pi.argmax(-1))
        self.register_buffer("_succ", succ)
        self.register_buffer("_centres", torch.as_tensor(world.state_positions(), dtype=torch.float32))
        self.in_keys = ["pose", "cell", "step_count"]
        self.out_keys = ["action"]
        self._gen: torch.Generator | None = None
        self._state: dict[str, torch.Tensor] | None = None

    # ------------------------------------------------------------------ state
    def reset_state(self) -> None:
        """Forget every env's leg (and re-seed the generator): the next call starts new legs everywhere."""
        self._state, self._gen = None, None

    def _generator(self, device: torch.device) -> torch.Generator:
        if self._gen is None or self._gen.device != device:
            self._gen = torch.Generator(device=device)
            self._gen.manual_seed(self.seed)
        return self._gen

    def _cell_of(self, xy: torch.Tensor) -> torch.Tensor:
        ox, oy = self.world.origin
        nx, ny = self.world.shape
        i = torch.floor((xy[..., 0] - ox) / self.gridsize + 0.5).long().clamp(0, nx - 1)
        j = torch.floor((xy[..., 1] - oy) / self.gridsize + 0.5).long().clamp(0, ny - 1)
        return i * ny + j

    # ------------------------------------------------------------------ the policy
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if "pose" in tensordict.keys():
            pose = tensordict.get("pose")
        else:
            obs = tensordict.get("observation")
            pose = torch.cat([obs[..., :2], torch.atan2(obs[..., 3:4], obs[..., 2:3])], dim=-1)
        batch = pose.shape[:-1]
        dev = pose.device
        pose = pose.reshape(-1, 3).to(torch.float32)
        B = pose.shape[0]
        xy = pose[:, :2]
        cell = tensordict.get("cell", None)
        cell = self._cell_of(xy) if cell is None else cell.reshape(B).long()
        sc = tensordict.get("step_count", None)
        start = torch.zeros(B, dtype=torch.bool, device=dev) if sc is None else sc.reshape(B) == 0
        if self._centres.device != dev:
            self.to(dev)
        st = self._state
        if st is None or st["target"].shape[0] != B or st["target"].device != dev:
            st = {"target": cell.clone(), "heading": pose[:, 2].clone(),
                  "age": torch.zeros(B, dtype=torch.long, device=dev), "xy": xy.clone(),
                  "v": torch.zeros(B, device=dev)}
            start = torch.ones(B, dtype=torch.bool, device=dev)
        target, heading, age = st["target"], st["heading"], st["age"]

        # 1. new legs: episode start, target reached, leg too old, or stuck (drove and did not move: a wall)
        dist = (self._centres[target] - xy).norm(dim=-1)
        stuck = (st["v"] > 0.05 * self.v_max) & ((xy - st["xy"]).norm(dim=-1) < 1e-6)
        new = start | (dist < self.reach) | (age >= self.max_leg_steps) | stuck
        if self.greedy:
            a = self._greedy_action[cell]
        else:
            u = torch.rand(B, generator=self._generator(dev), device=dev)
            a = (u[:, None] >= self._cdf[cell]).sum(-1).clamp_max(self._cdf.shape[1] - 1)
        target = torch.where(new, self._succ[cell, a], target)
        c_g = self._centres[target]
        d = c_g - xy
        bearing = torch.atan2(d[:, 1], d[:, 0])
        stay = d.norm(dim=-1) < self.reach  # a leg that stays in its cell: keep the heading, do not spin
        heading = torch.where(new, torch.where(stay, pose[:, 2], bearing), heading)
        age = torch.where(new, torch.zeros_like(age), age + 1)

        # 3. overshoot: the target is behind the robot while it is aligned with the leg -> re-aim the leg
        th = pose[:, 2]
        e_x = torch.cos(th) * d[:, 0] + torch.sin(th) * d[:, 1]
        behind = (e_x < 0) & (_wrap(heading - th).abs() <= self.gains.turn_threshold) & ~stay
        heading = torch.where(behind, bearing, heading)

        # 2. track (c_g, th_r) with the reference speed tapering over the last slow_down cells
        ref = torch.cat([c_g, heading[:, None]], dim=-1)
        v_ref = self.v_max * (e_x / (self.gains.slow_down * self.gridsize)).clamp(0.0, 1.0)
        action = kanayama_control(pose, ref, v_ref, self.gains, self.gridsize, self.v_max, self.omega_max)
        action = torch.where(stay[:, None], torch.zeros_like(action), action)
        self._state = {"target": target, "heading": heading, "age": age, "xy": xy, "v": action[:, 0]}
        tensordict.set("action", action.reshape(*batch, 2))
        return tensordict


# --------------------------------------------------------------------------- rollouts
def _valid_mask(td: TensorDictBase) -> torch.Tensor:
    """``[*B, M, T]`` bool: the ``mask`` key, or every step up to and including the first ``done``."""
    if "mask" in td.keys():
        return td.get("mask").bool()
    done = td.get(("next", "done")).squeeze(-1).bool()
    before = done.long().cumsum(-1) - done.long()  # dones strictly before t
    return before == 0


def rollout(env: Any, policy: Callable[[TensorDictBase], TensorDictBase], max_steps: int) -> TensorDict:
    """One episode per env of ``env`` (any batch ``[*B]``), at most ``max_steps`` steps, time last.

    Steps every env until all have ended one episode (or ``max_steps``), so ``T <= max_steps``.
    Done envs are reset by ``env.step_and_maybe_reset`` and keep stepping, but their steps after
    the first episode's end are padding: ``mask [*B, T]`` is True up to and including each env's
    terminal (or truncated) step and False after it.

    Returns:
        TensorDict ``[*B, T]`` with the env's keys at the root and under ``"next"``, the policy's
        ``"action"`` and ``"mask"``.
    """
    td = env.reset()
    ended = torch.zeros(env.batch_size, dtype=torch.bool, device=td.device)
    steps, masks = [], []
    for _ in range(int(max_steps)):
        td = policy(td)
        td, td_next = env.step_and_maybe_reset(td)
        masks.append(~ended)
        ended = ended | td.get(("next", "done")).reshape(env.batch_size)
        steps.append(td)
        td = td_next
        if bool(ended.all()):
            break
    out = torch.stack(steps, dim=len(env.batch_size))
    out.set("mask", torch.stack(masks, dim=-1))
    return out


def _make_env(world: World, params: Any, batch: Sequence[int], device: str | torch.device, seed: int):
    from .unicycle import UnicycleEnv

    return UnicycleEnv(world, params, batch_size=tuple(batch), device=device, seed=seed)


def collect_demonstrations(world: World, pi_E: torch.Tensor, n_episodes: int, params: Any, seed: int,
                           max_steps: int | None = None, device: str | torch.device = "cpu",
                           **expert_kwargs: Any) -> TensorDict:
    """``n_episodes`` episodes of :class:`TrackingExpert` in :class:`UnicycleEnv`, rolled in parallel.

    One env of batch ``[n]`` is stepped until every episode has ended (exit or ``params.max_steps``)
    or ``max_steps`` steps (default ``params.max_steps``). Each row is one episode from its reset;
    after it ends its env keeps stepping but those steps are padding with ``mask`` False
    (:func:`rollout`). An episode still running at ``max_steps < params.max_steps`` is cut there
    without a ``truncated`` flag.

    Args:
        world: the world (its geometry in metres).
        pi_E: ``[S, A]`` the world's tabular expert (e.g. ``make_expert(cmdp, beta).pi``).
        n_episodes: ``n``.
        params: :class:`~cirl_rl.continuous.unicycle.UnicycleParams`.
        seed: seeds the env (starts, actuation noise) and the expert's action draws.
        max_steps: at most this many steps per row.
        device: where the env and the rollout live.
        **expert_kwargs: passed to :class:`TrackingExpert` (``reach_tol``, ``gains``, ``greedy``).

    Returns:
        TensorDict ``[n, T]``, ``T <= max_steps``: ``observation`` ``[n, T, 4]``, ``action``
        ``[n, T, 2]``, ``pose``, ``cell``, ``step_count``, ``("next", ...)`` ``observation``, ``pose``,
        ``cell``, ``reward``, ``constraint_cost``, ``terminated``, ``truncated``, ``done``, and
        ``mask`` ``[n, T]`` bool.
    """
    env = _make_env(world, params, (int(n_episodes),), device, seed)
    expert = TrackingExpert(world, pi_E, params, seed=seed, **expert_kwargs).to(device)
    T = int(params.max_steps if max_steps is None else max_steps)
    with torch.no_grad():
        td = rollout(env, expert, T)
    keep = ["observation", "action", "pose", "cell", "step_count", "mask"]
    nxt = ["observation", "pose", "cell", "reward", "constraint_cost", "terminated", "truncated", "done"]
    return td.select(*keep, *[("next", k) for k in nxt], strict=False)


def rollout_metrics(td: TensorDictBase, gamma: float) -> dict[str, torch.Tensor]:
    """Scores of episodes ``[*B, M, T]``: means over the ``M`` episodes, per leading index ``[*B]``.

    With ``mask`` (else: every step up to the first ``done``) and ``t`` the index along time::

        success_rate       = mean_m 1[some valid step of m has terminated]   (entered an exit)
        discounted_return  = mean_m sum_t mask gamma^t r_t
        discounted_cost    = mean_m sum_t mask gamma^t c_t                    [*B, K]
        episode_length     = mean_m sum_t mask

    ``r_t`` and ``c_t`` are ``("next", "reward")`` and ``("next", "constraint_cost")``; the env puts
    the exit's absorbing tail on the terminal step, so these are the CMDP's discounted return and
    cost of eq. (2.1) (the cost is what ``env.budget`` bounds). ``gamma`` is the env's per-step
    discount (``env.gamma``).

    Returns:
        dict of float tensors ``[*B]`` (``discounted_cost``: ``[*B, K]``); scalars for ``[M, T]``.
    """
    mask = _valid_mask(td)
    T = mask.shape[-1]
    disc = float(gamma) ** torch.arange(T, dtype=torch.float64, device=mask.device)
    w = mask.to(torch.float64) * disc
    r = td.get(("next", "reward")).to(torch.float64).squeeze(-1)
    c = td.get(("next", "constraint_cost")).to(torch.float64)
    term = td.get(("next", "terminated")).squeeze(-1).bool() & mask
    return {
        "success_rate": term.any(-1).to(torch.float64).mean(-1),
        "discounted_return": (w * r).sum(-1).mean(-1),
        "discounted_cost": (w[..., None] * c).sum(-2).mean(-2),
        "episode_length": mask.to(torch.float64).sum(-1).mean(-1),
    }


def evaluate_policy(world: World, policy: Callable[[TensorDictBase], TensorDictBase], params: Any,
                    n_episodes: int, seed: int, batch: Sequence[int] = (), device: str | torch.device = "cpu",
                    max_steps: int | None = None, exploration_type: Any = "deterministic") -> dict[str, torch.Tensor]:
    """Roll ``policy`` for ``n_episodes`` episodes per leading index and score it (:func:`rollout_metrics`).

    The env has batch ``batch + (n_episodes,)`` (e.g. ``(R, M)`` for ``R`` runs of a learner), so a
    policy with per-run parameters sees its own ``[R, M]`` slice. Works for any TensorDict policy:
    :class:`TrackingExpert`, a TorchRL actor.

    Args:
        world, params: the env.
        policy: reads the env's keys, writes ``"action"``.
        n_episodes: ``M``.
        seed: the env's seed.
        batch: leading batch dims ``[*B]``.
        device: the env's device.
        max_steps: per episode (default ``params.max_steps``).
        exploration_type: TorchRL exploration type for the rollout (``"deterministic"``: the actor's
            mode, as TorchRL's SAC evaluates; ``"random"``: sample; None: the caller's context).

    Returns:
        :func:`rollout_metrics` of the ``[*B, M, T]`` rollout with the env's ``gamma``: tensors ``[*B]``.
    """
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    env = _make_env(world, params, (*tuple(batch), int(n_episodes)), device, seed)
    if hasattr(policy, "reset_state"):
        policy.reset_state()
    T = int(params.max_steps if max_steps is None else max_steps)
    with torch.no_grad():
        if exploration_type is None:
            td = rollout(env, policy, T)
        else:
            with set_exploration_type(ExplorationType(str(exploration_type).lower())):
                td = rollout(env, policy, T)
    return rollout_metrics(td, env.gamma)


# --------------------------------------------------------------------------- expectations for the dual steps
def discounted_feature_expectation(td: TensorDictBase, features: Callable[[torch.Tensor], torch.Tensor],
                                   gamma: float) -> torch.Tensor:
    """Normalised discounted feature expectation of episodes ``[*B, M, T]``, with absorbing exits.

    The continuous analogue of ``phi = Phi^T mu`` with the normalised occupancy of eq. (2.2)
    (the expert's ``phi_E`` of eq. (2.9)), estimated from the ``M`` episodes::

        phi[*B] = (1 - gamma) / M sum_m [ sum_{t < T_m} gamma^t phi(x_t)
                                          + 1[m terminated at T_m - 1] gamma^{T_m} / (1 - gamma) phi(x_exit) ]

    where ``x_t`` is the position ``pose[..., :2]`` (metres) at the start of step ``t``, ``T_m`` the
    number of valid steps (``mask``), and ``x_exit = ("next", "pose")[..., :2]`` of the terminal step.
    An exit is absorbing (``shared/GUIDE.md``; the thesis's Gamma vector, §3.4.3): the trajectory
    would stay there forever, so the discounted mass ``sum_{t >= T_m} gamma^t = gamma^{T_m} / (1 - gamma)``
    left after entering it goes to ``phi(x_exit)``; the weights of a terminated episode sum to 1.
    An episode cut by truncation drops its remaining mass ``gamma^{T_m}``.

    Args:
        td: episodes with ``pose``, ``("next", "pose")``, ``("next", "terminated")`` and ``mask``
            (or ``("next", "done")``).
        features: ``phi(pos [..., 2]) -> [..., D]`` (RBF over position, lifted cell indicators, ...).
        gamma: the env's per-step discount.

    Returns:
        ``[*B, D]`` in the dtype of ``features``' output (float64 sums).
    """
    mask = _valid_mask(td)
    T = mask.shape[-1]
    g = float(gamma)
    disc = g ** torch.arange(T, dtype=torch.float64, device=mask.device)
    pose = td.get("pose") if "pose" in td.keys() else td.get("observation")
    next_pose = td.get(("next", "pose")) if ("next", "pose") in td.keys(True) else td.get(("next", "observation"))
    phi = features(pose[..., :2])
    phi_exit = features(next_pose[..., :2])
    term = td.get(("next", "terminated")).squeeze(-1).bool() & mask
    w = torch.where(mask, disc, 0.0)                                        # gamma^t on valid steps
    w_exit = torch.where(term, disc * g / (1.0 - g), 0.0)                  # gamma^(t+1) / (1 - gamma) at exits
    total = (w[..., None] * phi.to(torch.float64)).sum(-2) + (w_exit[..., None] * phi_exit.to(torch.float64)).sum(-2)
    return ((1.0 - g) * total.mean(-2)).to(phi.dtype)


def discounted_cost_expectation(td: TensorDictBase, gamma: float) -> torch.Tensor:
    """Expected discounted cumulative cost of episodes ``[*B, M, T]``, un-normalised::

        c[*B, K] = 1 / M sum_m sum_{t < T_m} gamma^t c_t,     c_t = ("next", "constraint_cost")_t

    in the env's units (seconds in the region, ``dt`` per step) and compared with ``env.budget``
    (the constraint of eq. (2.1), ``E[sum_t gamma^t psi] <= b``; in occupancy form
    ``Psi^T mu <= (1 - gamma) b``). The absorbing exit's cost tail is already in the terminal
    step's ``constraint_cost`` (the env adds it), so no tail is added here.

    Returns:
        ``[*B, K]`` float64.
    """
    return rollout_metrics(td, gamma)["discounted_cost"]


# --------------------------------------------------------------------------- files
_REQUIRED_KEYS = ("observation", "action", "pose", "next.observation", "next.pose", "next.terminated")


def _params_dict(params: Any) -> dict[str, Any]:
    d = params.to_dict() if hasattr(params, "to_dict") else dict(params)
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


def save_continuous_demonstrations(path: str | Path, td: TensorDictBase, world: World, params: Any,
                                   meta: dict[str, Any] | None = None) -> Path:
    """Write continuous demonstrations atomically.

    Layout (``torch.save`` of plain tensors and JSON-able values, loadable with ``weights_only=True``)::

        {"format": "cirl_rl.continuous_demos/1",
         "demos": {key: tensor}, "batch_size": [n, T],   # the TensorDict, keys flattened with "."
         "world": {...}, "fingerprint": "...",            # World.to_dict(), World.fingerprint()
         "params": {...},                                 # UnicycleParams.to_dict()
         "meta": {...}}                                   # free-form: seed, beta, the expert's metrics, ...
    """
    flat = td.flatten_keys(".")
    payload = {
        "format": FORMAT,
        "demos": {k: v.detach().cpu() for k, v in flat.items()},
        "batch_size": list(td.batch_size),
        "world": world.to_dict(),
        "fingerprint": world.fingerprint(),
        "params": _params_dict(params),
        "meta": dict(meta or {}),
    }
    return atomic_torch_save(payload, path)


def load_continuous_demonstrations(path: str | Path, world: World, params: Any = None
                                   ) -> tuple[TensorDict, Any, dict[str, Any]]:
    """Load continuous demonstrations recorded in ``world`` (and, if given, with env ``params``).

    Returns:
        ``(td, params, meta)``: the TensorDict ``[n, T]``, the file's
        :class:`~cirl_rl.continuous.unicycle.UnicycleParams` and its ``meta`` dict.

    Raises:
        DemoWorldMismatchError: the file's world fingerprint differs from ``world``'s (the message
            names the file and the fields that differ).
        DemoParamsMismatchError: the file's env parameters differ from ``params`` (names the fields).
        InputError: not a continuous demonstrations file (a tabular one says which loader to use).
    """
    from .unicycle import UnicycleParams

    path = Path(path)
    data = torch_load(path, "continuous demonstrations file")
    fmt = data.get("format") if isinstance(data, dict) else None
    if fmt == TABULAR_FORMAT:
        raise InputError(f"{path}: is a tabular demonstrations file ({TABULAR_FORMAT!r}, cell indices), not a "
                         f"continuous one; load it with cirl_rl.model.demos.load_demonstrations, or record continuous "
                         f"ones with cirl_rl.continuous.expert.collect_demonstrations")
    if fmt != FORMAT:
        raise InputError(f"{path}: not a cirl-rl continuous demonstrations file (field 'format' should be "
                         f"{FORMAT!r}, got {fmt!r}); make one with cirl_rl.continuous.expert.collect_demonstrations "
                         f"and save_continuous_demonstrations")

    def bad(fld, msg):
        return InputError(f"{path}: field '{fld}': {msg}; regenerate the file with save_continuous_demonstrations")

    demos, bs = data.get("demos"), data.get("batch_size")
    if not isinstance(data.get("world"), dict) or not isinstance(data.get("fingerprint"), str):
        raise bad("world", "missing world dict or fingerprint")
    if not isinstance(data.get("params"), dict):
        raise bad("params", "missing or not a dict of env parameters")
    if not isinstance(demos, dict) or not all(isinstance(v, torch.Tensor) for v in demos.values()):
        raise bad("demos", "missing or not a mapping of tensors")
    if not (isinstance(bs, (list, tuple)) and len(bs) >= 1 and all(isinstance(x, int) and x >= 1 for x in bs)):
        raise bad("batch_size", f"expected positive integers such as [n, T], got {bs!r}")
    missing = [k for k in _REQUIRED_KEYS if k not in demos]
    if missing:
        raise bad("demos", f"lacks the keys {missing}")
    for k, v in demos.items():
        if tuple(v.shape[: len(bs)]) != tuple(bs):
            raise bad(f"demos.{k}", f"shape {list(v.shape)} does not start with batch_size {list(bs)}")

    if world.fingerprint() != data["fingerprint"]:
        fields = world_diff(data["world"], world.to_dict())
        raise DemoWorldMismatchError(
            f"{path}: continuous demonstrations were recorded in world {data['fingerprint']} but are loaded "
            f"against world {world.fingerprint()} ({world.source}); fields that differ: "
            f"{', '.join(fields) or 'none listed'}. Record them again in this world or load the world they came from.")
    world_from_dict(data["world"], source=f"{path}[world]")  # the stored world is itself valid
    try:
        file_params = UnicycleParams.from_dict(data["params"])
    except (TypeError, ValueError, KeyError) as e:
        raise bad("params", f"not valid env parameters ({type(e).__name__}: {str(e)[:120]})") from None
    if params is not None:
        want, have = _params_dict(params), _params_dict(file_params)
        diff = sorted(k for k in set(want) | set(have) if want.get(k) != have.get(k))
        if diff:
            shown = ", ".join(f"{k} (file {fmt_num(have.get(k))}, asked {fmt_num(want.get(k))})" for k in diff)
            raise DemoParamsMismatchError(
                f"{path}: continuous demonstrations were recorded with other env parameters; fields that differ: "
                f"{shown}. Record them again with these parameters or pass the file's (params=None).")
    try:
        td = TensorDict(data["demos"], batch_size=bs).unflatten_keys(".")
    except (RuntimeError, ValueError, KeyError) as e:
        raise bad("demos", f"not a TensorDict ({type(e).__name__}: {str(e)[:100]})") from None
    return td, file_params, dict(data.get("meta") or {})
