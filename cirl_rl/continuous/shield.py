"""The stop shield: a twist that the robot's supervisor would stop is slowed until it would not.

The supervisor (``robot/cirl_rl_robot/safety.py``, ``SafetyMonitor.check_ahead``; the env's ``room_walls: stop`` and
``stop_constraints``) stops the robot for good when the look-ahead of the commanded twist leaves the map or ends in a
stop cell. A policy that, from a pose next to a wall, commands a twist towards the wall on its first tick is stopped
there, although the same turn rate at a lower speed would have been allowed. With ``env.shield`` the twist is
slowed first: its forward speed ``v`` is scaled by the first of :data:`SHIELD_SCALES` (1, 1/2, 1/4, 0) whose twist
the supervisor allows, ``omega`` kept. The last scale is a turn on the spot, which the look-ahead never stops (the
point ahead of ``v = 0`` is the robot's own position), unless the robot already stands in a stop cell.

The env (:class:`~cirl_rl.continuous.unicycle.UnicycleEnv`, at every physics step), the passing tracking expert
and the robot's continuous agent (``robot/cirl_rl_robot/continuous.py``, at every tick) apply this one rule, so the
simulated and the real robot drive the shielded twist alike. The supervisor stays the last word: a twist that is
stopped at every scale is stopped as before.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

__all__ = ["SHIELD_SCALES", "shield_twist"]

#: the factors of ``v`` the shield tries, in order (``omega`` kept); 0 is a turn on the spot
SHIELD_SCALES: tuple[float, ...] = (1.0, 0.5, 0.25, 0.0)


def shield_twist(action: torch.Tensor, stopped: Callable[[torch.Tensor], torch.Tensor],
                 scales: tuple[float, ...] = SHIELD_SCALES) -> torch.Tensor:
    """``action[N, 2] = (v, omega)`` with ``v`` scaled by the first of ``scales`` whose twist ``stopped`` allows.

    ``stopped(action[N, 2]) -> [N]`` bool is the supervisor's rule (True: it would stop this twist). A row that
    every scale leaves stopped gets the last scale. The scales are factors of the *given* ``v``; a row that is not
    stopped at ``scales[0]`` is returned as it is.
    """
    out, todo = action, None
    for k, s in enumerate(scales):
        trial = action if s == 1.0 else torch.stack([action[:, 0] * s, action[:, 1]], dim=-1)
        out = trial if todo is None else torch.where(todo.unsqueeze(-1), trial, out)
        if k == len(scales) - 1:                  # the last scale is taken as it is
            break
        todo = stopped(out) if todo is None else todo & stopped(out)
        if not bool(todo.any()):
            break
    return out
