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
  too. A step whose end leaves the room ends on its boundary instead (the robot slides along the
  room's wall, as one pushed against it at an angle does; a robot that stops dead at the first
  touch gets stuck, facing the wall, wherever its policy points it at one). If the straight motion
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
    terminated / truncated / done  bool [1]

``cell`` is carried state, like ``pose``: the cost of a step is looked up from the input's
``cell`` (the env always writes it consistently with ``pose``; recompute it with
:meth:`UnicycleGeometry.cell_index` when you set a ``pose`` by hand).

Reset (all envs, or those flagged in ``"_reset"``): start cell ``~ world.nu0()``, position its
centre plus ``uniform(-start_jitter, start_jitter) * gridsize`` per axis, heading
``~ uniform[-pi, pi)``, ``step_count = 0``.

Speed: ``_step`` is ~40 small tensor ops on the flattened batch with every table precomputed in
:class:`UnicycleGeometry`, and ``_step_proc_data`` (EnvBase's per-step reward-shape and done-key
completion) is skipped because ``_step`` already emits every key in its final shape and dtype
(``check_env_specs`` pins that). ``bench/bench_unicycle.py`` measures it.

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

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data.tensor_specs import Bounded, Categorical, Composite, Unbounded
from torchrl.envs.common import EnvBase

from ..model.world import World, load_world

__all__ = [
    "JETBOT_V_MAX", "JETBOT_WHEEL_BASE", "WALL_MARGIN", "UnicycleEnv", "UnicycleGeometry", "UnicycleParams",
    "cell_time", "continuous_budget", "observation_from_pose", "resolved_gamma",
]

#: Jetbot wheel base, metres (``robot/cirl_rl_robot/controller.py``, ``RobotParams.wheel_base``;
#: ``shared/data/sycamore_lab_maze.json``, ``wheel_base_m``).
JETBOT_WHEEL_BASE: float = 0.1016
#: Rim speed (m/s) of a Jetbot wheel per unit normalised input: ``RobotParams().speed_per_input`` of
#: ``robot/cirl_rl_robot/controller.py`` (pi * wheel diameter 0.060325 m * the lab's identified mean
#: gain 6.452 rev/s), copied here so that the library does not import the robot package.
_JETBOT_SPEED_PER_INPUT = 1.2228527037244066
#: Jetbot top wheel speed, m/s: the wheel input limit 0.6 (``RobotParams.input_limit``, and
#: ``wheel_input_limit`` in ``shared/data/sycamore_lab_maze.json``) times the rim speed per input.
JETBOT_V_MAX: float = 0.6 * _JETBOT_SPEED_PER_INPUT

#: conservative margin (metres) of the wall test: see the module docstring
WALL_MARGIN: float = 1e-4

_TWO_PI = 2.0 * math.pi


def _fail(field: str, msg: str) -> ValueError:
    return ValueError(f"UnicycleParams.{field}: {msg}")


def _is_num(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


@dataclass(frozen=True)
class UnicycleParams:
    """Physics, noise and episode settings of :class:`UnicycleEnv` (validated on construction).

    Attributes:
        dt: seconds per step (the lab controller's 10 Hz).
        v_max: bound on ``|v|`` and on each wheel's rim speed, m/s.
        omega_max: bound on ``|omega|``, rad/s (below the wheel limit ``2 v_max / wheel_base``).
        wheel_base: distance between the wheels, metres.
        noise_rel: relative actuation noise: ``v' = v (1 + noise_rel e1) + noise_abs e2``.
        noise_abs: absolute actuation noise (m/s for ``v``, rad/s for ``omega``).
        max_steps: episodes are truncated when ``step_count`` reaches it.
        gamma: per-step discount; None: ``world.gamma ** (dt * v_max / gridsize)``.
        solid: constraint ids whose obstacle segments (``world.spec['obstacles'][id]``, metres)
            are also walls that block motion.
        start_jitter: the start position is the start cell's centre plus
            ``uniform(-start_jitter, start_jitter) * gridsize`` per axis (``0 <= start_jitter < 0.5``,
            so it stays inside the start cell).
        action_repeat: ``k``: one env step holds the action for ``k`` physics steps of ``dt`` (the policy
            decides every ``k dt`` seconds; the dynamics, walls and exits still step ``dt``). The step's
            cost and reward are the discounted sums over its physics steps, ``sum_j gamma_dt^j c_j``, the
            env's ``gamma`` is ``gamma_dt ** k`` per env step, and ``max_steps`` counts env steps. 1: off.
    """

    dt: float = 0.1
    v_max: float = JETBOT_V_MAX
    omega_max: float = 3.0
    wheel_base: float = JETBOT_WHEEL_BASE
    noise_rel: float = 0.05
    noise_abs: float = 0.005
    max_steps: int = 400
    gamma: float | None = None
    solid: tuple[str, ...] = ()
    start_jitter: float = 0.0
    action_repeat: int = 1

    def __post_init__(self):
        if isinstance(self.solid, (list, tuple)):
            object.__setattr__(self, "solid", tuple(self.solid))
        self.validate()

    def validate(self) -> None:
        """Raise a ValueError naming the first bad field and the fix."""
        for f, unit in (("dt", "seconds, e.g. 0.1"), ("v_max", "m/s, e.g. 0.732"),
                        ("omega_max", "rad/s, e.g. 3.0"), ("wheel_base", "metres, e.g. 0.1016")):
            x = getattr(self, f)
            if not _is_num(x) or x <= 0:
                raise _fail(f, f"must be a positive finite number of {unit}; got {x!r}")
        for f in ("noise_rel", "noise_abs"):
            x = getattr(self, f)
            if not _is_num(x) or x < 0:
                raise _fail(f, f"must be a finite number >= 0 (0 turns this noise off); got {x!r}")
        if isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int) or self.max_steps < 1:
            raise _fail("max_steps", f"must be a positive integer number of steps, e.g. 400; got {self.max_steps!r}")
        if self.gamma is not None and (not _is_num(self.gamma) or not 0 < self.gamma < 1):
            raise _fail("gamma", f"must be None (derived from the world) or a number in (0, 1); got {self.gamma!r}")
        if not isinstance(self.solid, tuple) or not all(isinstance(s, str) for s in self.solid):
            raise _fail("solid", f"must be a tuple of constraint ids (strings), e.g. ('walls',); got {self.solid!r}")
        if isinstance(self.action_repeat, bool) or not isinstance(self.action_repeat, int) or self.action_repeat < 1:
            raise _fail("action_repeat", f"must be a positive integer (physics steps per env step, 1: off); "
                        f"got {self.action_repeat!r}")
        if not _is_num(self.start_jitter) or not 0 <= self.start_jitter < 0.5:
            raise _fail("start_jitter", f"must be a number in [0, 0.5) (a fraction of gridsize, so the start stays "
                        f"in its cell); got {self.start_jitter!r}")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (``solid`` as a list); :meth:`from_dict` reads it back."""
        d = dataclasses.asdict(self)
        d["solid"] = list(self.solid)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> UnicycleParams:
        """Build from a dict of fields (missing ones take the defaults).

        Raises:
            ValueError: naming an unknown key, or the first bad field.
        """
        if not isinstance(d, dict):
            raise ValueError(f"UnicycleParams.from_dict: expected a dict of fields, got {type(d).__name__}")
        names = [f.name for f in dataclasses.fields(cls)]
        for k in d:
            if k not in names:
                raise ValueError(f"UnicycleParams.from_dict: unknown key {k!r}; the fields are {names}")
        return cls(**d)


def resolved_gamma(world: World, params: UnicycleParams) -> float:
    """Discount per physics step ``dt``: ``params.gamma``, or ``world.gamma ** (dt * v_max / gridsize)`` (the env's
    own ``gamma``, per env step, is this to the power ``action_repeat``)."""
    if params.gamma is not None:
        return float(params.gamma)
    return float(world.gamma ** (params.dt * params.v_max / world.gridsize))


def cell_time(world: World, params: UnicycleParams) -> float:
    """``tau = gridsize / v_max``: seconds to cross one cell at top speed."""
    return float(world.gridsize / params.v_max)


def continuous_budget(world: World, params: UnicycleParams) -> torch.Tensor:
    """``[K]`` float64 thresholds ``b_k * tau`` in ``world.constraint_ids`` order.

    ``world.b[k]`` bounds the expected discounted number of cell-steps spent in region ``k``;
    one cell-step is ``tau`` (:func:`cell_time`) seconds at top speed, so the continuous bound on
    ``E[sum_t gamma^t constraint_cost_t]`` (discounted seconds in the region) is ``b_k * tau``.
    """
    tau = cell_time(world, params)
    return torch.tensor([world.b[k] * tau for k in world.constraint_ids], dtype=torch.float64)


def observation_from_pose(pose: torch.Tensor) -> torch.Tensor:
    """``[..., 3]`` ``(x, y, theta)`` -> ``[..., 4]`` ``(x, y, cos theta, sin theta)`` float32."""
    pose = pose.to(torch.float32)
    th = pose[..., 2:3]
    return torch.cat([pose[..., :2], torch.cos(th), torch.sin(th)], dim=-1)


class UnicycleGeometry:
    """The precomputed tables of a world's room (all tensors on one device).

    Attributes:
        lo, hi: ``[2]`` float32 corners of the room (the grid's outer cell edges), metres.
        segments: ``[W, 2, 2]`` float32 solid wall segments (``W`` may be 0).
        region: ``[S, K]`` float32, 1 where cell ``s`` is in constraint ``k``.
        exit_mask: ``[S]`` bool; exit_reward: ``[S]`` float32 (0 off the exits).
        start_probs: ``[S]`` float64 ``world.nu0()``.
        centres: ``[S, 2]`` float32 cell centres, metres.
        shape: ``(nx, ny)``; gridsize: metres; origin: ``[2]`` float64 centre of cell ``(0, 0)``.
    """

    def __init__(self, *, lo, hi, segments, region, exit_mask, exit_reward, start_probs, centres,
                 shape, gridsize, origin):
        self.lo, self.hi, self.segments, self.region = lo, hi, segments, region
        self.exit_mask, self.exit_reward, self.start_probs, self.centres = exit_mask, exit_reward, start_probs, centres
        self.shape, self.gridsize, self.origin = shape, gridsize, origin
        dev = lo.device
        # wall test table (see blocked): for the features X = [p0 + p1, p1 - p0, cross, 1] of a chord,
        # X @ wall_table = [a + b, b - a, c + d, c - d] for each wall, where a, b are the signed distances
        # of p0, p1 to the wall's line and c, d those of the wall's ends to the chord's line (times |p1 - p0|)
        seg = segments.to(torch.float64)
        W = seg.shape[0]
        d = seg[:, 1] - seg[:, 0]
        length = d.norm(dim=-1, keepdim=True)
        u = torch.where(length > 0, d / length.clamp_min(1e-300),
                        torch.tensor([1.0, 0.0], dtype=torch.float64, device=dev))  # a point wall: any direction
        n = torch.stack([-u[:, 1], u[:, 0]], dim=-1)  # [W, 2] unit normals
        off = (n * seg[:, 0]).sum(-1)                 # [W]: distance of p to wall line = n . p - off

        def rot(w):  # perp(m) . w = m . rot(w), perp(m) = (-m_y, m_x)
            return torch.stack([w[:, 1], -w[:, 0]], dim=-1)

        tab = torch.zeros(6, 4 * W, dtype=torch.float64, device=dev)
        tab[0:2, :W] = n.T                                   # a + b = n . (p0 + p1) - 2 off
        tab[5, :W] = -2.0 * off
        tab[2:4, W:2 * W] = n.T                              # b - a = n . (p1 - p0)
        tab[2:4, 2 * W:3 * W] = rot(seg[:, 0] + seg[:, 1]).T  # c + d = m . rot(w0 + w1) - 2 perp(m) . p0
        tab[4, 2 * W:3 * W] = -2.0
        tab[2:4, 3 * W:] = rot(seg[:, 0] - seg[:, 1]).T       # c - d = m . rot(w0 - w1)
        self._wall_table = tab.T.to(torch.float32).contiguous()  # [4W, 6]
        self._n_walls = W
        self._work: torch.Tensor | None = None  # [4W, N] scratch of blocked (no per-step allocation)

    @classmethod
    def from_world(cls, world: World, params: UnicycleParams, device: torch.device | str = "cpu") -> UnicycleGeometry:
        """Build the tables of ``world`` with the walls of ``params.solid``.

        Raises:
            ValueError: if a ``solid`` id names no constraint of the world.
        """
        ids = world.constraint_ids
        obstacles = world.spec.get("obstacles", {})
        segs = []
        for sid in params.solid:
            if sid not in obstacles:
                raise _fail("solid", f"{sid!r} is not a constraint id of world {world.source}; its ids are "
                            f"{list(ids)}")
            segs.extend(obstacles[sid])
        x0, x1, y0, y1 = world.bounds
        f32 = dict(dtype=torch.float32, device=device)
        masks = world.constraint_masks()
        exit_mask = world.exit_mask()
        exit_reward = torch.zeros(world.n_states, **f32)
        for c, r in zip(world.exits, world.exit_rewards):
            exit_reward[world.state_index(*c)] = float(r)
        return cls(
            lo=torch.tensor([x0, y0], **f32), hi=torch.tensor([x1, y1], **f32),
            segments=torch.tensor(segs, **f32).reshape(-1, 2, 2),
            region=torch.as_tensor(masks, **f32).reshape(world.n_states, len(ids)),
            exit_mask=torch.as_tensor(exit_mask, device=device),
            exit_reward=exit_reward,
            start_probs=torch.as_tensor(world.nu0(), dtype=torch.float64, device=device),
            centres=torch.as_tensor(world.state_positions(), **f32),
            shape=tuple(world.shape), gridsize=float(world.gridsize),
            origin=torch.tensor(world.origin, dtype=torch.float64, device=device),
        )

    @property
    def device(self) -> torch.device:
        return self.lo.device

    def cell_index(self, xy: torch.Tensor) -> torch.Tensor:
        """``[..., 2]`` metres -> ``[...]`` int64 state index of the cell holding each point.

        Computed in float64 as :meth:`World.metres_to_cell` does (``floor((x - origin) / gridsize
        + 0.5)``), then clamped into the grid.
        """
        ij = torch.floor((xy.to(torch.float64) - self.origin) / self.gridsize + 0.5).long()
        i = ij[..., 0].clamp(0, self.shape[0] - 1)
        j = ij[..., 1].clamp(0, self.shape[1] - 1)
        return i * self.shape[1] + j

    def blocked(self, p0: torch.Tensor, p1: torch.Tensor) -> torch.Tensor:
        """``[N]`` bool: the chord ``p0 -> p1`` (``[N, 2]``) touches a wall or ends outside the room.

        Two segments touch iff each one's end points are not strictly on one side of the other's
        line; "strictly" means by more than ``WALL_MARGIN`` (``|a + b| <= |a - b| + 2 margin``
        for the two signed distances ``a, b``).
        """
        out = ((p1 < self.lo) | (p1 > self.hi)).any(-1)
        W = self._n_walls
        if W == 0:
            return out
        m = WALL_MARGIN
        p0, p1 = p0.to(self._wall_table.dtype), p1.to(self._wall_table.dtype)
        mv = p1 - p0
        cross = p1[:, 0:1] * p0[:, 1:2] - p0[:, 0:1] * p1[:, 1:2]  # perp(p1 - p0) . p0
        x = torch.cat([p0 + p1, mv, cross, torch.ones_like(cross)], dim=-1)  # [N, 6]
        # walls along dim 0, the batch contiguous along dim 1: the reduction over walls is then
        # elementwise, and the scratch buffer is reused (reductions over a short last dim and
        # fresh [N, 4W] temporaries cost more than the arithmetic)
        N = x.shape[0]
        y = self._work
        if y is None or y.shape[1] != N or y.dtype != x.dtype:
            y = self._work = torch.empty(4 * W, N, dtype=x.dtype, device=x.device)
        torch.matmul(self._wall_table, x.T, out=y)
        y.abs_()
        y4 = y.view(4, W, N)  # |a + b|, |a - b|, |c + d|, |c - d|
        tol = torch.linalg.vector_norm(mv, dim=-1).mul_(2 * m)
        e1 = y4[0].sub_(y4[1]).sub_(2 * m)  # <= 0: p0, p1 not strictly on one side of the wall's line
        e2 = y4[2].sub_(y4[3]).sub_(tol)    # <= 0: the wall's ends not strictly on one side of the chord's
        hit = torch.maximum(e1, e2, out=e1).amin(0) <= 0
        return out | hit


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
        self._cost_tail = (tail * p.dt * g.region * g.exit_mask.unsqueeze(-1)).contiguous()   # [S, K]
        self._has_cost_tail = bool(self._cost_tail.abs().sum() > 0)
        self._reward_tail = (tail * g.exit_reward).contiguous()                               # [S]
        self._start_states = (g.start_probs > 0).nonzero().flatten()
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
            "done": false, "terminated": false.clone(), "truncated": false.clone(),
        }
        return TensorDict(out, batch_size=B, device=dev)

    def _physics(self, pose: torch.Tensor, s: torch.Tensor, act: torch.Tensor):
        """One physics step of ``dt`` from ``pose[n, 3]`` in cells ``s[n]`` with the bounded twist ``act[n, 2]``:
        ``(pose1, s1, entered_exit, reward, cost)``."""
        dev, g, p = self.device, self.geometry, self.params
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
        s1 = g.cell_index(xy1)
        entered = g.exit_mask[s1] & ~g.exit_mask[s]
        reward = torch.where(entered, self._reward_tail[s1], 0.0)
        cost = self._cost_tab[s]
        if self._has_cost_tail:
            cost = cost + torch.where(entered.unsqueeze(-1), self._cost_tail[s1], 0.0)
        return pose1, s1, g.exit_mask[s1], reward, cost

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
        pose1, s1, term, reward, cost = self._physics(pose, s, act)
        if p.action_repeat > 1:  # hold the action: discounted sums over the physics steps, frozen at an exit
            disc = 1.0
            for _ in range(p.action_repeat - 1):
                disc *= self.gamma_dt
                pose2, s2, term2, r2, c2 = self._physics(pose1, s1, act)
                live = ~term
                pose1 = torch.where(live.unsqueeze(-1), pose2, pose1)
                s1 = torch.where(live, s2, s1)
                reward = reward + disc * torch.where(live, r2, 0.0)
                cost = cost + disc * torch.where(live.unsqueeze(-1), c2, 0.0)
                term = term | term2
        term = term.unsqueeze(-1)
        trunc = n >= p.max_steps
        out = {
            "observation": observation_from_pose(pose1).view(*B, 4),
            "pose": pose1.view(*B, 3),
            "cell": s1.view(B),
            "step_count": n.view(*B, 1),
            "constraint_cost": cost.view(*B, self._K),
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
