"""Reward feature classes: ``r_w = Phi w`` with ``Phi[S, A, D]`` (the reward class R of eq. (2.8)).

* ``states`` ("everywhere", Table B.1): one-hot states, ``D = S``; the reward is state-only.
* ``states_unconstrained``: one-hot states with the constrained states' columns zeroed (§4.1.5),
  so the reward is fixed to 0 where the constraint decides the behaviour.
* ``state_actions``: one-hot state-action pairs, ``D = S * A``.

Add a class by writing a function ``(cmdp) -> Phi[S, A, D]`` and registering it in
:data:`FEATURES` (see docs/extending.md).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from .cmdp import TabularCMDP

__all__ = ["FEATURES", "is_state_only", "make_features"]


def states(cmdp: TabularCMDP) -> torch.Tensor:
    S, A = cmdp.n_states, cmdp.n_actions
    return torch.eye(S, dtype=torch.float64).unsqueeze(1).expand(S, A, S).clone()


def states_unconstrained(cmdp: TabularCMDP) -> torch.Tensor:
    Phi = states(cmdp)
    constrained = (cmdp.Psi != 0).any(-1).any(-1)  # [S]
    Phi[:, :, constrained] = 0.0
    return Phi


def state_actions(cmdp: TabularCMDP) -> torch.Tensor:
    S, A = cmdp.n_states, cmdp.n_actions
    return torch.eye(S * A, dtype=torch.float64).reshape(S, A, S * A)


FEATURES: dict[str, Callable[[TabularCMDP], torch.Tensor]] = {
    "states": states,
    "everywhere": states,  # the thesis's name (Table B.1)
    "states_unconstrained": states_unconstrained,
    "state_actions": state_actions,
}

_STATE_ONLY = {"states", "everywhere", "states_unconstrained"}


def make_features(name: str, cmdp: TabularCMDP) -> torch.Tensor:
    """``Phi[S, A, D]`` for the feature class ``name``."""
    if name not in FEATURES:
        raise ValueError(f"reward.features: unknown feature class {name!r}; choose one of {sorted(FEATURES)}")
    return FEATURES[name](cmdp)


def is_state_only(name: str) -> bool:
    """True when the feature class gives rewards that do not depend on the action."""
    return name in _STATE_ONLY
