"""The settings of :class:`~cirl_rl.continuous.unicycle.UnicycleEnv`: the Jetbot's constants, the validated
:class:`UnicycleParams` (physics, noise, episode), and what follows from them and a world: the per-step discount,
the time to cross a cell and the continuous constraint thresholds ``b_k * tau`` (the tabular ``b`` of eq. (2.1)
in seconds of discounted time).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import torch

from ..core.schema import default
from ..model.world import World

__all__ = ["JETBOT_V_MAX", "JETBOT_WHEEL_BASE", "UnicycleParams", "cell_time", "continuous_budget", "resolved_gamma"]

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


def _fail(field: str, msg: str) -> ValueError:
    return ValueError(f"UnicycleParams.{field}: {msg}")


def _is_num(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


@dataclass(frozen=True)
class UnicycleParams:
    """Physics, noise and episode settings of :class:`~cirl_rl.continuous.unicycle.UnicycleEnv` (validated on
    construction).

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
        room_walls: what the room's outer wall does to a robot driving at it. ``"stop"`` (the default): what the
            robot's safety supervisor does (``robot/cirl_rl_robot/continuous.py``, ``SafetyMonitor.check_ahead``):
            before each physics step the commanded twist's arc over ``stop_lookahead`` seconds, plus
            ``stop_margin`` metres along its final heading, is predicted; an end point off the map stops the
            robot where it is and ends the episode (``terminated`` and ``off_map``; the robot stays in its cell
            for good, an absorbing state of no exit reward). ``"slide"``: the step ends on the room's boundary
            and the robot slides along the wall (the env before issue #22).
        stop_constraints: constraint ids whose cells stop the robot as the supervisor's ``stop_before_constrained``
            rule does (``robot/cirl_rl_robot/safety.py``): the same look-ahead point in a cell of one of them stops
            the robot where it is and ends the episode (``terminated`` and ``cell_stop``; absorbing, as an edge
            stop). ``()`` (the default): those cells only cost. Independent of ``room_walls``.
        stop_lookahead: seconds of the supervisor's look-ahead (the robot's ``lookahead_ticks / rate_hz``, 0.2).
        stop_margin: metres beyond the look-ahead's end (the robot's ``lookahead_margin``, 0.05).
        shield: before each physics step, a twist that ``room_walls: stop`` or ``stop_constraints`` would stop is
            slowed (``v`` times 1/2, then 1/4, then 0: a turn on the spot, ``omega`` kept) until it would not
            (:func:`cirl_rl.continuous.shield.shield_twist`); the robot's continuous agent does the same at every
            tick. False (the default): the first twist that the supervisor would stop ends the episode. The config's
            ``env.shield`` (``all``, ``deploy`` or null) says which envs get it (``cirl_rl.continuous.build``).
        explore_starts: the fraction of each run's training envs (the first ``round(explore_starts * N)`` along
            the last batch dimension) whose episodes start in a uniformly drawn cell (every cell but the exits
            and the cells of ``solid`` constraints) instead of ``world.nu0``: exploration that reaches the whole
            map. Their episodes are not the policy's own (the estimator skips them); evaluation envs use 0.
        budget: the constraint thresholds in discounted seconds, one per constraint in ``world.constraint_ids``
            order (:func:`continuous_budget`); None: the cell-time rule ``b_k * tau``. SAC-CIRL's recipe sets it to
            the tracker-derived budget (``env.budget: tracker``, :func:`cirl_rl.continuous.budget.tracker_budget`).
    """

    dt: float = default("env.dt")
    v_max: float = JETBOT_V_MAX
    omega_max: float = default("env.omega_max")
    wheel_base: float = JETBOT_WHEEL_BASE
    noise_rel: float = default("env.noise_rel")
    noise_abs: float = default("env.noise_abs")
    max_steps: int = default("env.max_steps")
    gamma: float | None = None
    solid: tuple[str, ...] = ()
    start_jitter: float = default("env.start_jitter")
    action_repeat: int = default("env.action_repeat")
    room_walls: str = default("env.room_walls")
    stop_constraints: tuple[str, ...] = ()
    stop_lookahead: float = default("env.stop_lookahead")
    stop_margin: float = default("env.stop_margin")
    shield: bool = False
    explore_starts: float = 0.0
    budget: tuple[float, ...] | None = None

    def __post_init__(self):
        for f in ("solid", "stop_constraints"):
            if isinstance(getattr(self, f), (list, tuple)):
                object.__setattr__(self, f, tuple(getattr(self, f)))
        if isinstance(self.budget, list):
            object.__setattr__(self, "budget", tuple(self.budget))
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
        for f in ("solid", "stop_constraints"):
            ids = getattr(self, f)
            if not isinstance(ids, tuple) or not all(isinstance(s, str) for s in ids):
                raise _fail(f, f"must be a tuple of constraint ids (strings), e.g. ('walls',); got {ids!r}")
        if isinstance(self.action_repeat, bool) or not isinstance(self.action_repeat, int) or self.action_repeat < 1:
            raise _fail("action_repeat", f"must be a positive integer (physics steps per env step, 1: off); "
                        f"got {self.action_repeat!r}")
        if self.budget is not None and (not isinstance(self.budget, tuple)
                                        or not all(_is_num(b) and b >= 0 for b in self.budget)):
            raise _fail("budget", f"must be None (the cell-time rule) or a tuple of discounted seconds >= 0, one per "
                        f"constraint; got {self.budget!r}")
        if self.room_walls not in ("stop", "slide"):
            raise _fail("room_walls", f"must be 'stop' (the robot's supervisor: the episode ends before the room's "
                        f"wall) or 'slide' (slide along it); got {self.room_walls!r}")
        for f in ("stop_lookahead", "stop_margin"):
            x = getattr(self, f)
            if not _is_num(x) or x < 0:
                raise _fail(f, f"must be a finite number >= 0 (seconds / metres of the supervisor's look-ahead); "
                            f"got {x!r}")
        if not isinstance(self.shield, bool):
            raise _fail("shield", f"must be true or false; got {self.shield!r}")
        if not _is_num(self.explore_starts) or not 0 <= self.explore_starts <= 1:
            raise _fail("explore_starts", f"must be a fraction in [0, 1] of the training envs; got "
                        f"{self.explore_starts!r}")
        if not _is_num(self.start_jitter) or not 0 <= self.start_jitter < 0.5:
            raise _fail("start_jitter", f"must be a number in [0, 0.5) (a fraction of gridsize, so the start stays "
                        f"in its cell); got {self.start_jitter!r}")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (``solid`` as a list); :meth:`from_dict` reads it back."""
        d = dataclasses.asdict(self)
        d["solid"] = list(self.solid)
        d["stop_constraints"] = list(self.stop_constraints)
        d["budget"] = None if self.budget is None else list(self.budget)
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
    """``[K]`` float64 thresholds in discounted seconds, in ``world.constraint_ids`` order: ``params.budget`` when
    set, else the cell-time rule ``b_k * tau``.

    ``world.b[k]`` bounds the expected discounted number of cell-steps spent in region ``k``;
    one cell-step is ``tau`` (:func:`cell_time`) seconds at top speed, so the cell-time rule's bound on
    ``E[sum_t gamma^t constraint_cost_t]`` (discounted seconds in the region) is ``b_k * tau``. A robot that
    drives slower than top speed through a region (turning, braking) spends more than ``tau`` per cell in it, so
    the rule can sit below what the expert itself pays (the lab maze's tracker: 1.2 b); the tracker-derived
    budget (:func:`cirl_rl.continuous.budget.tracker_budget`) measures the exchange rate instead.
    """
    K = len(world.constraint_ids)
    if params.budget is not None:
        if len(params.budget) != K:
            raise ValueError(f"UnicycleParams.budget: {len(params.budget)} values for {K} constraints "
                             f"{list(world.constraint_ids)}; give one per constraint")
        return torch.tensor(params.budget, dtype=torch.float64).reshape(K)
    tau = cell_time(world, params)
    return torch.tensor([world.b[k] * tau for k in world.constraint_ids], dtype=torch.float64)
