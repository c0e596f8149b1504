"""What the exact CMDP solvers return (eq. (2.1)): :class:`LPSolution` (the LP, ``beta = 0``),
:class:`EntropyCMDPSolution` (the entropy-regularised convex program), :class:`ExpertSolution` (the
dual-ascent expert, eq. (2.3), (2.5)-(2.7)), and :class:`ConstraintInfeasibleError`, raised when no
policy meets the thresholds. Duals ``xi`` are in the units of :mod:`cirl_rl.model.constrained`'s docstring.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

__all__ = ["ConstraintInfeasibleError", "EntropyCMDPSolution", "ExpertSolution", "LPSolution"]

_RESID_TOL = 1e-7   # largest flow or cost-constraint residual accepted from a solver (occupancy units)


class ConstraintInfeasibleError(ValueError):
    """No policy satisfies ``Psi^T mu <= (1 - gamma) b``.

    Attributes:
        constraint_ids: names of the K constraints.
        b: ``[K]`` the thresholds, expected discounted cost units.
        min_costs: ``[K]`` the minimum achievable expected discounted cost of each constraint alone.
    """

    def __init__(self, message: str, constraint_ids=(), b=None, min_costs=None):
        super().__init__(message)
        self.constraint_ids = tuple(constraint_ids)
        self.b = b
        self.min_costs = min_costs



@dataclass
class LPSolution:
    """Result of :func:`solve_lp`, the unregularised CMDP (eq. (2.1), ``beta = 0``).

    Attributes:
        mu: ``[S, A]`` optimal occupancy measure (sums to 1).
        pi: ``[S, A]`` the exact, possibly randomised, optimal policy ``mu(s, a) / sum_a mu(s, a)``.
        pi_det: ``[S, A]`` one-hot deterministic policy, ``argmax_a mu(s, a)``. Optimal when no
            reached state is randomised; otherwise its own value and costs are ``det_*``.
        value: ``r^T mu`` (occupancy units: ``(1 - gamma)`` times the expected discounted return).
        xi: ``[K]`` constraint duals (see the module docstring for units), ``>= 0``.
        expected_costs: ``[K]`` ``Psi^T mu / (1 - gamma)``, comparable to ``b``.
        randomised_states: states reached by ``mu`` where ``pi`` mixes actions that differ in effect
            (``P``, ``r`` or ``Psi``); at most ``K`` at an LP vertex.
        det_value: ``r^T mu^{pi_det}``.
        det_expected_costs: ``[K]`` expected discounted costs of ``pi_det``.
        det_feasible: whether ``pi_det`` satisfies every constraint (within 1e-9).
        status: the cvxpy status string.
        cost_tolerance: what the solve promises on ``expected_costs <= b``, expected-cost units: the
            residual :func:`_check_solution` accepts on the occupancy row ``Psi^T mu <= (1 - gamma) b``
            (``1e-7``, HiGHS's own primal feasibility tolerance), divided by ``1 - gamma``.
    """

    mu: torch.Tensor
    pi: torch.Tensor
    pi_det: torch.Tensor
    value: float
    xi: torch.Tensor
    expected_costs: torch.Tensor
    randomised_states: list[int]
    det_value: float
    det_expected_costs: torch.Tensor
    det_feasible: bool
    status: str
    cost_tolerance: float = _RESID_TOL


@dataclass
class EntropyCMDPSolution:
    """Result of :func:`solve_entropy_cmdp`, the entropy-regularised CMDP of eq. (2.1).

    Attributes:
        mu: ``[S, A]`` optimal occupancy measure.
        pi: ``[S, A]`` optimal policy ``mu / sigma``; on states with ``sigma <= 1e-9`` (unreached),
            the soft-optimal policy of the Lagrangian reward ``r - Psi xi`` (eq. (2.3)).
        value: the regularised objective ``r^T mu + beta H(pi)``.
        reward_value: ``r^T mu`` alone.
        xi: ``[K]`` constraint duals (module docstring for units).
        expected_costs: ``[K]`` ``Psi^T mu / (1 - gamma)``.
        status: the cvxpy status string (``"optimal"`` or ``"optimal_inaccurate"``, the latter only
            accepted when the flow residual is below 1e-7).
        cost_tolerance: what the solve promises on ``expected_costs <= b``, expected-cost units: the
            accepted occupancy-row residual ``1e-7`` divided by ``1 - gamma`` (as :class:`LPSolution`).
    """

    mu: torch.Tensor
    pi: torch.Tensor
    value: float
    reward_value: float
    xi: torch.Tensor
    expected_costs: torch.Tensor
    status: str
    cost_tolerance: float = _RESID_TOL


@dataclass
class ExpertSolution:
    """Result of :func:`dual_ascent_expert`.

    Attributes:
        pi: ``[S, A]`` soft-optimal policy for ``r - Psi xi`` (eq. (2.3), (2.5)).
        mu: ``[S, A]`` its occupancy measure.
        xi: ``[K]`` the duals (module docstring for units).
        Q: ``[S, A]`` soft-optimal Q of the Lagrangian reward ``r - Psi xi`` (eq. (2.6)).
        V: ``[S]`` its soft value (eq. (2.7)).
        value: the regularised objective ``r^T mu + beta H(pi)`` with the true reward.
        expected_costs: ``[K]`` ``Psi^T mu / (1 - gamma)``.
        iterations: dual updates made.
        converged: whether the KKT residual reached ``tol``.
        cost_tolerance: what the solve promises on ``expected_costs <= b``, expected-cost units: the KKT
            tolerance it stopped at, ``max(tol, 4 eps max(1, |Q| / beta))`` (occupancy units; the floor is
            the rounding of ``softmax(Q / beta)``), divided by ``1 - gamma``. It grows with ``|r| / beta``:
            an exit reward of 1e3 at ``beta = 1e-3`` gives about 1e-7.
        history: one dict per iterate: ``xi``, ``dual`` (``g(xi)``), ``kkt_residual``, ``objective``
            (the unregularised ``r^T mu``, the thesis's criterion), ``objective_change``,
            ``expected_costs``, ``step``.
    """

    pi: torch.Tensor
    mu: torch.Tensor
    xi: torch.Tensor
    Q: torch.Tensor
    V: torch.Tensor
    value: float
    expected_costs: torch.Tensor
    iterations: int
    converged: bool
    history: list[dict] = field(default_factory=list, repr=False)
    cost_tolerance: float = 0.0
