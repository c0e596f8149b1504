"""The tabular constrained MDP: the one object between the exact side and the sampling side.

``M = (S, A, P, nu0, r, Psi, b, gamma)`` of §2.1.1, eq. (2.1), held as float64 tensors.

Conventions (``shared/GUIDE.md``):

* occupancy measures are normalised, ``mu(s, a) = (1 - gamma) sum_t gamma^t Pr(s_t = s, a_t = a)``
  (eq. (2.2)), so ``mu`` sums to one;
* ``b[k]`` bounds the expected discounted cumulative cost ``E[sum_t gamma^t psi_k(s_t, a_t)]``,
  so in occupancy form the constraint reads ``Psi_k^T mu <= (1 - gamma) b_k``;
* exits (``terminal``) are absorbing: ``P[s, a, s] = 1`` for a terminal ``s``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch

from .world import World

__all__ = ["CMDPError", "TabularCMDP"]

_DT = torch.float64


class CMDPError(ValueError):
    """Inconsistent CMDP tensors. The message names the field and the fix."""


#: the world file's field behind each tensor of a CMDP built from a world
_WORLD_FIELDS = {"P": "noise' / 'actions", "nu0": "nu0", "r": "exit_reward", "Psi": "obstacles", "b": "b_values",
                 "terminal": "exits"}


def _t(x, dtype=_DT) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.detach().to(dtype=dtype).clone()
    return torch.as_tensor(np.asarray(x), dtype=dtype).clone()


@dataclass(frozen=True)
class TabularCMDP:
    """A finite CMDP (eq. (2.1)) with normalised-occupancy conventions.

    Attributes:
        P: ``[S, A, S']`` transition law, rows on the simplex.
        nu0: ``[S]`` initial distribution.
        r: ``[S, A]`` reward (the true reward of the expert, when known).
        Psi: ``[S, A, K]`` constraint costs.
        b: ``[K]`` thresholds on the expected discounted cumulative cost (>= 0).
        gamma: discount, ``0 < gamma < 1``.
        terminal: ``[S]`` bool, absorbing exits.
        constraint_ids: names of the K constraints.
        world: the :class:`~cirl_rl.model.world.World` it was built from, if any.

    Examples:
        >>> import numpy as np
        >>> P = np.zeros((2, 1, 2)); P[0, 0, 1] = 1; P[1, 0, 1] = 1
        >>> m = TabularCMDP.from_arrays(P=P, nu0=[1, 0], r=[[0], [1]], gamma=0.5)
        >>> m.n_states, m.n_actions, m.n_constraints
        (2, 1, 0)
    """

    P: torch.Tensor
    nu0: torch.Tensor
    r: torch.Tensor
    Psi: torch.Tensor
    b: torch.Tensor
    gamma: float
    terminal: torch.Tensor
    constraint_ids: tuple[str, ...] = ()
    world: World | None = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        self.validate()

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_arrays(cls, P, nu0, r, Psi=None, b=None, gamma: float = 0.9, terminal=None,
                    constraint_ids: Sequence[str] | None = None, world: World | None = None) -> TabularCMDP:
        """Build from plain numpy or torch arrays (any published tabular CMDP).

        ``Psi`` defaults to no constraint (``K = 0``); ``terminal`` defaults to the states whose
        every action stays put with probability one.
        """
        P = _t(P)
        if P.ndim != 3:
            raise CMDPError(f"field 'P': expected shape [S, A, S'], got {tuple(P.shape)}")
        S, A, _ = P.shape
        Psi = torch.zeros(S, A, 0, dtype=_DT) if Psi is None else _t(Psi)
        if Psi.ndim == 2:
            Psi = Psi.unsqueeze(-1)
        b = torch.zeros(Psi.shape[-1], dtype=_DT) if b is None else _t(b).reshape(-1)
        if terminal is None:
            idx = torch.arange(S)
            terminal = (P[idx, :, idx] >= 1 - 1e-12).all(-1)
        terminal = _t(terminal, torch.bool)
        ids = tuple(constraint_ids) if constraint_ids is not None else tuple(str(k) for k in range(Psi.shape[-1]))
        return cls(P=P, nu0=_t(nu0), r=_t(r), Psi=Psi, b=b, gamma=float(gamma), terminal=terminal,
                   constraint_ids=ids, world=world)

    @classmethod
    def from_world(cls, world: World, gamma: float | None = None) -> TabularCMDP:
        """Build the gridworld CMDP: noisy moves, absorbing exits, ``psi_k = 1`` on constrained cells."""
        A = world.n_actions
        masks = world.constraint_masks().astype(np.float64)  # [S, K]
        Psi = np.repeat(masks[:, None, :], A, axis=1)
        b = np.array([world.b[c] for c in world.constraint_ids], dtype=np.float64)
        try:
            return cls.from_arrays(P=world.transition_matrix(), nu0=world.nu0(), r=world.reward(), Psi=Psi, b=b,
                                   gamma=world.gamma if gamma is None else gamma, terminal=world.exit_mask(),
                                   constraint_ids=world.constraint_ids, world=world)
        except CMDPError as e:  # name the world's field, not the tensor built from it
            msg = str(e)
            for tensor, fld in _WORLD_FIELDS.items():
                msg = msg.replace(f"field '{tensor}'", f"field '{fld}'")
            raise CMDPError(f"{world.source}: {msg}") from None

    def with_reward(self, r) -> TabularCMDP:
        """The same CMDP with another reward ``[S, A]``."""
        return replace(self, r=_t(r))

    def with_thresholds(self, b) -> TabularCMDP:
        """The same CMDP with other thresholds ``b[K]`` (reward-transfer experiments)."""
        return replace(self, b=_t(b).reshape(-1))

    # ------------------------------------------------------------------ validation
    def validate(self) -> None:
        """Raise :class:`CMDPError` naming the field when shapes or values are inconsistent."""
        P, nu0, r, Psi, b = self.P, self.nu0, self.r, self.Psi, self.b
        if P.ndim != 3 or P.shape[0] != P.shape[2]:
            raise CMDPError(f"field 'P': expected shape [S, A, S] with matching S, got {tuple(P.shape)}")
        S, A, _ = P.shape
        if S == 0 or A == 0:
            raise CMDPError(f"field 'P': needs at least one state and one action, got {tuple(P.shape)}")
        if nu0.shape != (S,):
            raise CMDPError(f"field 'nu0': expected shape [{S}] to match P, got {tuple(nu0.shape)}")
        if r.shape != (S, A):
            raise CMDPError(f"field 'r': expected shape [{S}, {A}] to match P, got {tuple(r.shape)}")
        if Psi.ndim != 3 or Psi.shape[:2] != (S, A):
            raise CMDPError(f"field 'Psi': expected shape [{S}, {A}, K], got {tuple(Psi.shape)}")
        K = Psi.shape[2]
        if b.shape != (K,):
            raise CMDPError(f"field 'b': expected shape [{K}] (one threshold per constraint), got {tuple(b.shape)}")
        if self.terminal.shape != (S,):
            raise CMDPError(f"field 'terminal': expected shape [{S}], got {tuple(self.terminal.shape)}")
        if len(self.constraint_ids) != K:
            raise CMDPError(f"field 'constraint_ids': expected {K} names, got {len(self.constraint_ids)}")
        for name, x in (("P", P), ("nu0", nu0), ("r", r), ("Psi", Psi), ("b", b)):
            if not torch.isfinite(x).all():
                raise CMDPError(f"field '{name}': contains NaN or inf")
        if (P < -1e-12).any():
            s, a, s2 = (P < -1e-12).nonzero()[0].tolist()
            raise CMDPError(f"field 'P': negative probability P[{s}, {a}, {s2}] = {P[s, a, s2].item():g}")
        dev = (P.sum(-1) - 1).abs()
        if (dev > 1e-9).any():
            s, a = (dev > 1e-9).nonzero()[0].tolist()
            raise CMDPError(f"field 'P': row P[{s}, {a}, :] sums to {P[s, a].sum().item():.12g}, not 1 "
                            f"(rows must be stochastic within 1e-9); renormalise it")
        if (nu0 < -1e-12).any() or abs(nu0.sum().item() - 1) > 1e-9:
            raise CMDPError(f"field 'nu0': must be a probability vector (>= 0, sums to 1), sums to {nu0.sum().item():.12g}")
        if (b < 0).any():
            k = int((b < 0).nonzero()[0])
            raise CMDPError(f"field 'b': threshold b[{k}] (constraint '{self.constraint_ids[k]}') = {b[k].item():g} "
                            f"is negative; thresholds must be >= 0")
        if not (0.0 < self.gamma < 1.0):
            raise CMDPError(f"field 'gamma': must satisfy 0 < gamma < 1, got {self.gamma}")
        t = torch.nonzero(self.terminal).flatten()
        if len(t):
            stay = P[t, :, t]  # [T, A]
            if (stay < 1 - 1e-9).any():
                raise CMDPError(f"field 'terminal': state {int(t[(stay < 1 - 1e-9).any(-1)][0])} is marked terminal "
                                f"but is not absorbing in P; make P[s, :, s] = 1 there")

    # ------------------------------------------------------------------ sizes
    @property
    def n_states(self) -> int:
        return self.P.shape[0]

    @property
    def n_actions(self) -> int:
        return self.P.shape[1]

    @property
    def n_constraints(self) -> int:
        return self.Psi.shape[2]

    @property
    def budget(self) -> torch.Tensor:
        """``(1 - gamma) b``: the thresholds in occupancy units (``Psi^T mu <= (1 - gamma) b``)."""
        return (1 - self.gamma) * self.b

    def fingerprint(self) -> str:
        """The world's fingerprint, or a hash of the tensors for a CMDP built from arrays."""
        if self.world is not None:
            return self.world.fingerprint()
        import hashlib
        h = hashlib.sha256()
        for x in (self.P, self.nu0, self.r, self.Psi, self.b):
            h.update(x.numpy().tobytes())
        h.update(repr(self.gamma).encode())
        return h.hexdigest()[:16]

    def describe(self) -> dict[str, Any]:
        return {"states": self.n_states, "actions": self.n_actions, "constraints": list(self.constraint_ids),
                "b": self.b.tolist(), "gamma": self.gamma, "terminal": int(self.terminal.sum())}
