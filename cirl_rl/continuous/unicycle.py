"""``UnicycleEnv``: a batched TorchRL env of a Jetbot (a unicycle) driving in a world's room.

The continuous counterpart of :class:`~cirl_rl.tabular.env.TabularEnv`: the same world file
(:func:`~cirl_rl.model.world.load_world`) gives the room, the constrained regions, the exits and the
start distribution; the agent now commands a forward speed and a turn rate instead of a cell move.
Like ``TabularEnv`` the env is *stateless*: the whole state (``pose``, ``cell``, ``step_count``)
is carried by the tensordict, so partial resets and any ``batch_size`` (``[]``, ``[N]``,
``[R, N]``, ...) come for free, and every step is pure torch on the env's device (CPU or CUDA).

Units and conventions:

* positions in metres in the world frame (the frame of the world file's segments), headings in
  radians, wrapped to ``[-pi, pi)``; time in seconds; one step lasts ``params.dt`` (0.1 s, the
  lab controller's 10 Hz);
* action ``(v, omega)``: forward speed (m/s) and turn rate (rad/s). It is clipped to
  ``|v| <= v_max``, ``|omega| <= omega_max``; then, if a wheel speed ``v +- omega * L / 2``
  exceeds ``v_max``, both are scaled down by the same factor (the curvature ``omega / v`` is
  kept, as the lab controller does); then actuation noise
  ``v' = v (1 + noise_rel e1) + noise_abs e2`` (and the same, with its own ``e3, e4``, for
  ``omega``), ``e ~ N(0, 1)`` from the env's ``torch.Generator``;
* integration: the *exact arc* of constant ``(v', omega')`` over ``dt``: the position moves along
  the chord ``v' dt sinc(omega' dt / 2)`` in the direction ``theta + omega' dt / 2`` and the
  heading turns by ``omega' dt``;
* walls and the no-tunnelling rule: the room is the grid's outer boundary (the outer edges of the
  cells, ``World.bounds``); the segments of the constraints named in ``params.solid`` are walls
  too. The room's wall, ``params.room_walls``:

  - ``"stop"`` (the default), as the robot's safety supervisor (``SafetyMonitor.check_ahead`` in
    ``robot/cirl_rl_robot/continuous.py``): before each physics step the commanded (bounded, saturated,
    noise-free) twist's exact arc over ``stop_lookahead`` seconds is predicted, and its end point moved
    ``stop_margin`` metres further along its final heading (backwards for ``v < 0``). If that point lies
    off the map, the robot is stopped where it is (the pose does not change) and the episode ends:
    ``terminated`` and ``off_map`` are set. A stopped robot stays in its cell for good: like an exit, the
    stop is absorbing, with no exit reward (the true reward is 0 from then on) and the cell's cost tail
    ``gamma / (1 - gamma) * dt * region[cell]`` on the stopping step, so discounted returns, costs and
    feature expectations (the learned reward's tail ``r_w(s_stop)``) are those of the absorbing CMDP.
    Parking there is something a policy could do anyway (``v = 0``), so a stop adds no option; it only
    takes away what the robot cannot do: keep driving at the wall.
  - ``"slide"``: a step whose end leaves the room ends on its boundary instead (the robot slides along
    the room's wall, as one pushed against it at an angle does).

  The cells of ``params.stop_constraints`` (default none) are walls as the supervisor sees them too
  (``stop_before_constrained``): the same look-ahead point in one of those cells stops the robot in the same
  absorbing way, with ``cell_stop`` set instead of ``off_map`` (:meth:`UnicycleGeometry.stop_cell_ahead`).
  Without it, entering such a cell only costs, while on the robot it is a stop. With ``params.shield`` a twist that
  either rule would stop is first slowed (``v`` times 1/2, 1/4, then 0, ``omega`` kept) until it would not
  (:func:`~cirl_rl.continuous.shield.shield_twist`), at every physics step, as the robot's agent does at every tick.

  If the straight motion
  segment (the chord from the old to that new position) touches a solid wall segment, the position
  does not move that step (the heading still turns). The test is conservative by ``WALL_MARGIN`` (0.1 mm): a chord that passes within
  about that distance of a wall counts as touching it, so float32 rounding can never let a
  position cross a wall. The chord, not the arc, is checked (the arc bulges at most
  ``v_max dt * omega_max dt / 8``, about 2.7 mm at the defaults, from the chord);
* constraint cost ``("next", "constraint_cost")`` ``[*B, K]`` = ``dt * region[cell(s_t)]``, the
  cell of the position at the START of the step (as the tabular ``Psi(s_t, a_t)``), so the summed
  cost of an episode is the seconds spent in each region; the step that enters an exit also
  carries the exit tail ``gamma / (1 - gamma) * dt * region[exit]`` (0 on every valid world:
  exits cannot be constrained);
* reward ``("next", "reward")`` ``[*B, 1]``: 0, except on the step that ENTERS an exit cell,
  which carries the absorbing exit's tail ``gamma / (1 - gamma) * exit_reward`` (as
  :mod:`cirl_rl.tabular.env` and :mod:`cirl_rl.tabular.gym_env`), so the discounted return of an
  episode equals that of the absorbing-exit CMDP. ``terminated``: the position is in an exit
  cell; ``truncated``: ``step_count >= max_steps``; ``done = terminated | truncated``;
* discount: ``params.gamma``, or by default ``world.gamma ** (dt * v_max / gridsize)``, so that
  crossing one cell at top speed is discounted like one tabular step. The tabular threshold
  ``b_k`` (expected discounted cell-steps in region ``k``, ``shared/GUIDE.md``) becomes
  ``b_k * tau`` seconds of discounted time in the region, ``tau = gridsize / v_max``
  (:func:`continuous_budget`, ``env.budget``).

Keys (per-env shapes; the env batch ``[*B]`` goes in front)::

    observation        float32 [4]  (x, y, cos theta, sin theta), metres
    pose               float32 [3]  (x, y, theta)
    cell               int64   []   state index s = i * ny + j of the cell holding (x, y)
    step_count         int64   [1]  steps taken in the episode (0 right after reset)
    constraint_cost    float32 [K]  ("next", ...) as above; zeros at reset
    action             float32 [2]  (v, omega), Bounded(low=(-v_max, -omega_max), high=(v_max, omega_max))
    ("next", "reward") float32 [1]
    off_map            bool    [1]  ("next", ...) the supervisor stopped the robot before the room's wall
                                    (``room_walls: stop``; a stop is ``terminated`` too); False at reset
    cell_stop          bool    [1]  ("next", ...) the supervisor stopped it before a cell of
                                    ``params.stop_constraints`` (``terminated`` too; never with ``off_map``)
    terminated / truncated / done  bool [1]

``cell`` is carried state, like ``pose``: the cost of a step is looked up from the input's
``cell`` (the env always writes it consistently with ``pose``; recompute it with
:meth:`UnicycleGeometry.cell_index` when you set a ``pose`` by hand).

Reset (all envs, or those flagged in ``"_reset"``): start cell ``~ world.nu0()``, position its
centre plus ``uniform(-start_jitter, start_jitter) * gridsize`` per axis, heading
``~ uniform[-pi, pi)``, ``step_count = 0``. With ``params.explore_starts = f > 0`` the first
``round(f * N)`` envs along the last batch dimension (``N``) draw their start cell uniformly from
:attr:`UnicycleEnv.explore_cells` (every cell but the exits and the cells of ``solid`` constraints)
instead: training starts spread over the map (:attr:`UnicycleEnv.explore_envs` is their mask).

Speed: ``_step`` is ~40 small tensor ops on the flattened batch with every table precomputed in
:class:`UnicycleGeometry`, and ``_step_proc_data`` (EnvBase's per-step reward-shape and done-key
completion) is skipped because ``_step`` already emits every key in its final shape and dtype
(``check_env_specs`` pins that). ``bench/bench_unicycle.py`` measures it.

Modules: the env here; its settings (:class:`UnicycleParams`, :func:`resolved_gamma`, :func:`cell_time`,
:func:`continuous_budget`, the Jetbot constants) in :mod:`cirl_rl.continuous.unicycle_params`; the room's tables
and the wall test (:class:`UnicycleGeometry`, ``WALL_MARGIN``) in :mod:`cirl_rl.continuous.unicycle_geometry`.
All are importable from here.

Examples:
    >>> from cirl_rl.model.world import load_world
    >>> from torchrl.envs.utils import check_env_specs
    >>> env = UnicycleEnv(load_world("envs/lab_maze.json"), UnicycleParams(solid=("walls",)),
    ...                   batch_size=(8,), seed=0)
    >>> check_env_specs(env)
    >>> td = env.rollout(10)
    >>> td["next", "pose"].shape
    torch.Size([8, 10, 3])
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data.tensor_specs import Bounded, Categorical, Composite, Unbounded
from torchrl.envs.common import EnvBase

from ..model.world import World, load_world
from .shield import shield_twist
from .unicycle_geometry import WALL_MARGIN, UnicycleGeometry
from .unicycle_params import (  # noqa: F401  (importable from here as before)
    _JETBOT_SPEED_PER_INPUT,
    JETBOT_V_MAX,
    JETBOT_WHEEL_BASE,
    UnicycleParams,
    _fail,
    _is_num,
    cell_time,
    continuous_budget,
    resolved_gamma,
)

__all__ = [
    "JETBOT_V_MAX", "JETBOT_WHEEL_BASE", "WALL_MARGIN", "UnicycleEnv", "UnicycleGeometry", "UnicycleParams",
    "cell_time", "continuous_budget", "observation_from_pose", "resolved_gamma",
]

_TWO_PI = 2.0 * math.pi


def observation_from_pose(pose: torch.Tensor) -> torch.Tensor:
    """``[..., 3]`` ``(x, y, theta)`` -> ``[..., 4]`` ``(x, y, cos theta, sin theta)`` float32."""
    pose = pose.to(torch.float32)
    th = pose[..., 2:3]
    return torch.cat([pose[..., :2], torch.cos(th), torch.sin(th)], dim=-1)


class UnicycleEnv(EnvBase):
    """A batched, stateless TorchRL env of a Jetbot (unicycle) in a world's room.

    Args:
        world: the :class:`~cirl_rl.model.world.World` (or a world-file path).
        params: physics, noise and episode settings (:class:`UnicycleParams`).
        batch_size: env batch ``[*B]``, e.g. ``()``, ``(N,)``, ``(R, N)``.
        device: torch device ("cpu" or "cuda").
        seed: seed of the env's ``torch.Generator``; None draws one from torch's global RNG.

    Attributes:
        world, params, geometry (:class:`UnicycleGeometry`), gamma (float, :func:`resolved_gamma`),
        budget (``[K]`` float64, :func:`continuous_budget`).

    Raises:
        ValueError: a bad ``params`` field, a ``solid`` id the world lacks, or a start
            distribution with mass on an exit.

    See the module docstring for the dynamics, keys, cost, reward and termination.
    """

    batch_locked = True

    def __init__(self, world: World | str | Path, params: UnicycleParams = UnicycleParams(),
                 batch_size: Sequence[int] | torch.Size = (), device: torch.device | str = "cpu",
                 seed: int | None = None):
        if isinstance(world, (str, Path)):
            world = load_world(world)
        if not isinstance(params, UnicycleParams):
            raise TypeError(f"UnicycleEnv: params must be a UnicycleParams, got {type(params).__name__}")
        params.validate()
        super().__init__(device=device, batch_size=torch.Size(batch_size))
        self.world = world
        self.params = params
        dev = self.device
        self.geometry = g = UnicycleGeometry.from_world(world, params, device=dev)
        self.gamma_dt = resolved_gamma(world, params)
        self.gamma = self.gamma_dt ** int(params.action_repeat)     # per env step
        self.budget = continuous_budget(world, params)
        if (g.start_probs[g.exit_mask] > 0).any():
            raise ValueError("UnicycleEnv: the start distribution puts mass on an exit cell; an episode cannot "
                             "start inside an exit, so remove exits from nu0 (world field 'nu0')")
        self._K = g.region.shape[1]
        tail = self.gamma_dt / (1.0 - self.gamma_dt)
        p = params
        self._cost_tab = (p.dt * g.region).contiguous()                                       # [S, K]
        self._cost_stop_tail = (tail * p.dt * g.region).contiguous()                          # [S, K]: stays in s
        self._cost_tail = (self._cost_stop_tail * g.exit_mask.unsqueeze(-1)).contiguous()    # [S, K]: the exits
        self._has_cost_tail = bool(self._cost_tail.abs().sum() > 0)
        self._reward_tail = (tail * g.exit_reward).contiguous()                               # [S]
        self._stop_walls = p.room_walls == "stop"
        #: ``[S]`` bool: the cells of ``params.stop_constraints`` (the supervisor stops the robot before them)
        self.stop_cells = g.cells_of(p.stop_constraints, "stop_constraints")
        self._stop_cells_on = bool(p.stop_constraints)
        self._shield = bool(p.shield) and (self._stop_walls or self._stop_cells_on)
        self._start_states = (g.start_probs > 0).nonzero().flatten()
        solid_cells = g.cells_of(p.solid, "solid")
        #: the cells an exploring env may start in: not an exit, not in a solid constraint
        self.explore_cells = (~g.exit_mask & ~solid_cells).nonzero().flatten()
        n_last = int(self.batch_size[-1]) if len(self.batch_size) else 1
        n_explore = int(round(float(p.explore_starts) * n_last))
        #: ``[*B]`` bool: the envs whose starts are drawn from :attr:`explore_cells`
        self.explore_envs = (torch.arange(n_last, device=dev) < n_explore).expand(self.batch_size).clone() \
            if len(self.batch_size) else torch.tensor(n_explore > 0, device=dev)
        self._any_explore = n_explore > 0
        cdf = g.start_probs[self._start_states].cumsum(0)
        cdf[-1] = 2.0
        self._start_cdf = cdf.contiguous()
        self._half_wb = p.wheel_base / 2.0
        # the room shrunk by two margins, so that float32 ends never lie outside the float64 bounds
        self._room_lo, self._room_hi = g.lo + 2 * WALL_MARGIN, g.hi - 2 * WALL_MARGIN
        self._vw_max = torch.tensor([p.v_max, p.omega_max], dtype=torch.float32, device=dev)
        self._noise = p.noise_rel > 0 or p.noise_abs > 0
        self._make_spec()
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self.set_seed(seed)

    # ------------------------------------------------------------------ specs
    def _make_spec(self) -> None:
        B = self.batch_size
        S, K, dev = self.world.n_states, self._K, self.device
        self.observation_spec = Composite(
            observation=Unbounded(shape=(*B, 4), dtype=torch.float32, device=dev),
            pose=Unbounded(shape=(*B, 3), dtype=torch.float32, device=dev),
            cell=Categorical(n=S, shape=B, dtype=torch.int64, device=dev),
            step_count=Bounded(low=0, high=self.params.max_steps, shape=(*B, 1), dtype=torch.int64, device=dev),
            constraint_cost=Unbounded(shape=(*B, K), dtype=torch.float32, device=dev),
            off_map=Categorical(n=2, shape=(*B, 1), dtype=torch.bool, device=dev),
            cell_stop=Categorical(n=2, shape=(*B, 1), dtype=torch.bool, device=dev),
            shape=B, device=dev,
        )
        self.action_spec = Bounded(low=-self._vw_max.expand(*B, 2), high=self._vw_max.expand(*B, 2),
                                   shape=(*B, 2), dtype=torch.float32, device=dev)
        self.reward_spec = Unbounded(shape=(*B, 1), dtype=torch.float32, device=dev)
        self.done_spec = Composite(
            done=Categorical(n=2, shape=(*B, 1), dtype=torch.bool, device=dev),
            terminated=Categorical(n=2, shape=(*B, 1), dtype=torch.bool, device=dev),
            truncated=Categorical(n=2, shape=(*B, 1), dtype=torch.bool, device=dev),
            shape=B, device=dev,
        )

    # ------------------------------------------------------------------ seeding
    def _set_seed(self, seed: int | None) -> None:
        rng = torch.Generator(device=self.device)
        if seed is None:
            rng.seed()
        else:
            rng.manual_seed(int(seed))
        self.rng = rng

    # ------------------------------------------------------------------ dynamics
    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        # EnvBase merges the result with the input under the "_reset" mask (partial reset), so a
        # fresh start for every env is correct and cheaper than masking.
        B, dev, g = self.batch_size, self.device, self.geometry
        n = B.numel()
        u = torch.rand(n, 4, generator=self.rng, dtype=torch.float64, device=dev)
        s = self._start_states[torch.searchsorted(self._start_cdf, u[:, 0].contiguous(), right=True)]
        if self._any_explore:
            cells = self.explore_cells
            pick = cells[(u[:, 0] * cells.numel()).long().clamp_max_(cells.numel() - 1)]
            s = torch.where(self.explore_envs.reshape(-1), pick, s)
        xy = g.centres[s]
        j = self.params.start_jitter
        if j > 0:
            xy = xy + ((2.0 * u[:, 1:3] - 1.0) * (j * g.gridsize)).to(torch.float32)
            s = g.cell_index(xy)
        th = (u[:, 3] * _TWO_PI - math.pi).to(torch.float32)
        th = torch.where(th >= math.pi, th - _TWO_PI, th)  # float32 rounding up to pi
        pose = torch.cat([xy, th.unsqueeze(-1)], dim=-1)
        false = torch.zeros((*B, 1), dtype=torch.bool, device=dev)
        out = {
            "observation": observation_from_pose(pose).view(*B, 4),
            "pose": pose.view(*B, 3),
            "cell": s.view(B),
            "step_count": torch.zeros((*B, 1), dtype=torch.int64, device=dev),
            "constraint_cost": torch.zeros((*B, self._K), dtype=torch.float32, device=dev),
            "off_map": false.clone(),
            "cell_stop": false.clone(),
            "done": false, "terminated": false.clone(), "truncated": false.clone(),
        }
        return TensorDict(out, batch_size=B, device=dev)

    def _physics(self, pose: torch.Tensor, s: torch.Tensor, act: torch.Tensor):
        """One physics step of ``dt`` from ``pose[n, 3]`` in cells ``s[n]`` with the bounded twist ``act[n, 2]``:
        ``(pose1, s1, terminal, reward, cost, off_map, cell_stop)``."""
        dev, g, p = self.device, self.geometry, self.params
        if self._shield:                          # slow a twist the supervisor would stop (continuous/shield.py)
            act = shield_twist(act, lambda a: self.would_stop(pose, a))
        off = self._stopped(pose, act) if self._stop_walls else None
        cstop = g.stop_cell_ahead(pose, act, p.stop_lookahead, p.stop_margin, self.stop_cells) \
            if self._stop_cells_on else None
        if cstop is not None:                     # one stop of either kind; an edge stop is reported as such
            cstop = cstop if off is None else cstop & ~off
            off_any = cstop if off is None else off | cstop
        else:
            off_any = off
        if self._noise:
            e = torch.randn(act.shape[0], 4, generator=self.rng, dtype=torch.float32, device=dev)
            act = act * (1.0 + p.noise_rel * e[:, :2]) + p.noise_abs * e[:, 2:]
        # exact arc over dt: chord v dt sinc(w dt / 2) along theta + w dt / 2
        xy0, th = pose[:, :2], pose[:, 2]
        dth = act[:, 1] * p.dt
        mid = th + 0.5 * dth
        chord = act[:, 0] * p.dt * torch.sinc(dth * (0.5 / math.pi))
        xy1 = xy0 + chord.unsqueeze(-1) * torch.stack([torch.cos(mid), torch.sin(mid)], dim=-1)
        xy1 = torch.maximum(torch.minimum(xy1, self._room_hi), self._room_lo)   # the room's walls: slide along them
        xy1 = torch.where(g.blocked(xy0, xy1).unsqueeze(-1), xy0, xy1)
        th1 = torch.remainder(th + dth + math.pi, _TWO_PI) - math.pi
        th1 = torch.where(th1 >= math.pi, th1 - _TWO_PI, th1)
        pose1 = torch.cat([xy1, th1.unsqueeze(-1)], dim=-1)
        if off_any is not None:                   # stopped before the wall or the cell: the robot does not move
            pose1 = torch.where(off_any.unsqueeze(-1), pose, pose1)
            xy1 = pose1[:, :2]
        s1 = g.cell_index(xy1)
        entered = g.exit_mask[s1] & ~g.exit_mask[s]
        reward = torch.where(entered, self._reward_tail[s1], 0.0)
        cost = self._cost_tab[s]
        if self._has_cost_tail:
            cost = cost + torch.where(entered.unsqueeze(-1), self._cost_tail[s1], 0.0)
        term = g.exit_mask[s1]
        off = torch.zeros_like(term) if off is None else off
        cstop = torch.zeros_like(term) if cstop is None else cstop
        if off_any is not None:                   # a stop is absorbing in its cell: the cell's cost tail
            off_any = off_any & ~term
            off, cstop = off & ~term, cstop & ~term
            cost = cost + torch.where(off_any.unsqueeze(-1), self._cost_stop_tail[s], 0.0)
            term = term | off_any
        return pose1, s1, term, reward, cost, off, cstop

    def would_stop(self, pose: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """``[n]`` bool: the supervisor would stop the twist ``act[n, 2]`` at ``pose[n, 3]``: its look-ahead ends off
        the map (``room_walls: stop``) or passes through a cell of ``stop_constraints``."""
        g, p = self.geometry, self.params
        out = self._stopped(pose, act) if self._stop_walls else torch.zeros_like(act[:, 0], dtype=torch.bool)
        if self._stop_cells_on:
            out = out | g.stop_cell_ahead(pose, act, p.stop_lookahead, p.stop_margin, self.stop_cells)
        return out

    def _stopped(self, pose: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """``[n]`` bool: the supervisor's look-ahead of the commanded twist ``act[n, 2]`` from ``pose[n, 3]`` ends off
        the map (:meth:`UnicycleGeometry.off_map_ahead`)."""
        return self.geometry.off_map_ahead(pose, act, self.params.stop_lookahead, self.params.stop_margin)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        B, dev, p = self.batch_size, self.device, self.params
        pose = tensordict.get("pose").reshape(-1, 3)
        s = tensordict.get("cell").reshape(-1)
        n = tensordict.get("step_count").reshape(-1, 1) + 1
        act = tensordict.get("action").reshape(-1, 2).to(torch.float32)
        # bounds, then wheel saturation (one factor for v and omega keeps the curvature)
        act = torch.maximum(torch.minimum(act, self._vw_max), -self._vw_max)
        v, w = act[:, 0], act[:, 1]
        wheel = v.abs() + w.abs() * self._half_wb
        scale = (p.v_max / wheel.clamp_min(1e-12)).clamp_max_(1.0)
        act = act * scale.unsqueeze(-1)
        pose1, s1, term, reward, cost, off, cstop = self._physics(pose, s, act)
        if p.action_repeat > 1:  # hold the action: discounted sums over the physics steps, frozen at an exit or stop
            disc = 1.0
            for _ in range(p.action_repeat - 1):
                disc *= self.gamma_dt
                pose2, s2, term2, r2, c2, off2, cstop2 = self._physics(pose1, s1, act)
                live = ~term
                pose1 = torch.where(live.unsqueeze(-1), pose2, pose1)
                s1 = torch.where(live, s2, s1)
                reward = reward + disc * torch.where(live, r2, 0.0)
                cost = cost + disc * torch.where(live.unsqueeze(-1), c2, 0.0)
                off = off | (off2 & live)
                cstop = cstop | (cstop2 & live)
                term = term | term2
        term = term.unsqueeze(-1)
        trunc = n >= p.max_steps
        out = {
            "observation": observation_from_pose(pose1).view(*B, 4),
            "pose": pose1.view(*B, 3),
            "cell": s1.view(B),
            "step_count": n.view(*B, 1),
            "constraint_cost": cost.view(*B, self._K),
            "off_map": off.view(*B, 1),
            "cell_stop": cstop.view(*B, 1),
            "reward": reward.view(*B, 1),
            "terminated": term.view(*B, 1),
            "truncated": trunc.view(*B, 1),
            "done": (term | trunc).view(*B, 1),
        }
        return TensorDict(out, batch_size=B, device=dev)

    def _step_proc_data(self, next_tensordict_out: TensorDictBase) -> TensorDictBase:
        # _step emits every reward and done key in its final shape and dtype, so EnvBase's
        # per-step reshaping and done completion have nothing to do (check_env_specs pins this).
        return next_tensordict_out
