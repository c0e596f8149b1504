"""The continuous expert: the world's constrained tabular expert driven cell to cell by a tracker.

This is how the lab's robots produce demonstrations: a tabular policy ``pi_E[S, A]`` picks the next
cell, and a tracking controller (:func:`~cirl_rl.continuous.tracking.kanayama_control`) drives the unicycle to
that cell's centre (:class:`TrackingExpert`). The tabular expert is followed step by step; the env's actuation
noise (:class:`~cirl_rl.continuous.unicycle.UnicycleEnv`) plays the part of the tabular noise.
:func:`wall_blocked_moves` finds the moves whose straight leg a solid wall would stop.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ..core.io import InputError, fmt_num
from ..model.world import World
from .shield import SHIELD_SCALES, shield_twist
from .tracking import TrackingGains, _wrap, kanayama_control
from .unicycle_geometry import UnicycleGeometry

__all__ = ["REACH_TOL", "TrackingExpert", "wall_blocked_moves"]

#: the default ``reach_tol``: a target is reached within this fraction of a cell of its centre
REACH_TOL = 0.15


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
    :func:`~cirl_rl.continuous.rollouts.rollout` or of a ``torchrl.collectors.Collector``.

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

    4. With ``params.room_walls == "stop"`` the expert drives as the robot's supervisor allows: a twist whose
       look-ahead (:meth:`~cirl_rl.continuous.unicycle_geometry.UnicycleGeometry.off_map_ahead`) leaves the map
       becomes a turn on the spot (``v = 0``, the same ``omega``), which the supervisor never stops.
    5. With ``params.stop_constraints`` the cells of those constraints are walls as the supervisor sees them: the
       moves into them are dropped from ``pi_E``'s rows as walled moves are (1.), and a twist whose look-ahead
       ends in one (:meth:`~cirl_rl.continuous.unicycle_geometry.UnicycleGeometry.stop_cell_ahead`) becomes a
       turn on the spot, as in 4.

    6. With ``handoff`` (``expert.handoff``) the expert passes through the centres instead of halting at each: within
       ``handoff * gridsize`` of the target's centre it draws the next move from the *target's* row,
       ``a ~ pi_E(. | g)``, and re-aims at ``move(g, a)`` while still moving, so a straight run of cells is driven at
       ``v_max``; where the supervisor would stop a twist (4., 5.) it first slows it as the env's shield does
       (:func:`~cirl_rl.continuous.shield.shield_twist`: ``v`` times 1/2, then 1/4) before turning on the spot. On
       the lab maze this makes the demonstrations about 1.4x as fast in discounted return, with the same success,
       so the learner no longer outruns its demonstrator while ``w`` still moves fast
       (``docs/equations.md``, "The demonstrator's speed and the demonstrations' count, per exit").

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
        handoff: pass through the centres (6.), drawing the next cell within this fraction of a cell of the target's
            centre (in ``[reach_tol, 1)``); None: halt at each centre.
    """

    def __init__(self, world: World, pi_E: torch.Tensor, params: Any, *, reach_tol: float = REACH_TOL,
                 gains: TrackingGains = TrackingGains(), greedy: bool = False, seed: int = 0,
                 max_leg_steps: int | None = None, handoff: float | None = None):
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
        if handoff is not None and not (float(reach_tol) <= float(handoff) < 1.0):
            raise InputError(f"TrackingExpert: handoff={fmt_num(handoff)}: expected a fraction of the cell side in "
                             f"[reach_tol, 1) (reach_tol={fmt_num(reach_tol)}), or None to stop at each centre")
        self.handoff = None if handoff is None else float(handoff) * float(world.gridsize)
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
        stop_ids = tuple(getattr(params, "stop_constraints", ()) or ())
        self._stop_walls = getattr(params, "room_walls", "slide") == "stop"
        self._stop_cells_on = bool(stop_ids)
        self._geometry = UnicycleGeometry.from_world(world, params) \
            if self._stop_walls or self._stop_cells_on else None
        stop_cells = self._geometry.cells_of(stop_ids, "stop_constraints") if stop_ids else \
            torch.zeros(S, dtype=torch.bool)
        if stop_ids:
            self.walled = self.walled | (stop_cells[succ] & (succ != torch.arange(S).unsqueeze(-1)))
        self.register_buffer("_stop_cells", stop_cells)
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

    def _stopped(self, pose: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``[B]`` bool: the supervisor would stop ``action`` at ``pose`` (the map's edge or a stop cell ahead)."""
        g, la, mg = self._geometry, self.params.stop_lookahead, self.params.stop_margin
        off = g.off_map_ahead(pose, action, la, mg) if self._stop_walls else \
            torch.zeros_like(action[:, 0], dtype=torch.bool)
        if self._stop_cells_on:
            off = off | g.stop_cell_ahead(pose, action, la, mg, self._stop_cells)
        return off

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
        restart = start | (age >= self.max_leg_steps) | stuck
        new = restart | (dist < self.reach)
        row = cell
        if self.handoff is not None:          # pass through: the next move is drawn from the target's row
            passing = ~restart & (dist < self.handoff)
            new = restart | passing
            row = torch.where(passing, target, cell)
        if self.greedy:
            a = self._greedy_action[row]
        else:
            u = torch.rand(B, generator=self._generator(dev), device=dev)
            a = (u[:, None] >= self._cdf[row]).sum(-1).clamp_max(self._cdf.shape[1] - 1)
        target = torch.where(new, self._succ[row, a], target)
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
        if self._stop_walls or self._stop_cells_on:   # 4., 5. the supervisor would stop this twist: turn on the spot
            scales = SHIELD_SCALES if self.handoff is not None else (1.0, 0.0)      # passing: slow down first
            action = shield_twist(action, lambda a: self._stopped(pose, a), scales)
        self._state = {"target": target, "heading": heading, "age": age, "xy": xy, "v": action[:, 0]}
        tensordict.set("action", action.reshape(*batch, 2))
        return tensordict
