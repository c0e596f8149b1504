"""Exact solvers of the constrained MDP (eq. (2.1)): the LP sanity check, the entropy-regularised
convex program and the thesis's dual-ascent expert (§3.4.1, §4.1.2).

All three work in normalised occupancy measures (eq. (2.2), ``mu`` sums to one) over the set

    F = { mu[S, A] >= 0 :  sum_a mu(s', a) = (1 - gamma) nu0(s') + gamma sum_{s, a} P(s'|s, a) mu(s, a)  (flow)
                           Psi^T mu <= (1 - gamma) b }                                                  (costs)

where ``b[K]`` bounds the expected discounted cumulative cost ``E[sum_t gamma^t psi_k(s_t, a_t)]``
(``cmdp.budget`` is ``(1 - gamma) b``).

Units of the duals ``xi[K]``: every solver returns the multiplier of the occupancy-form constraint
in the Lagrangian ``r^T mu + beta H(mu) + xi^T ((1 - gamma) b - Psi^T mu)``, so that the
Lagrangian reward of eq. (2.3) is ``r_xi = r - Psi xi``. Because the objective ``r^T mu`` and the
budget ``(1 - gamma) b`` carry the same factor ``(1 - gamma)``, this one ``xi`` is *both* the
sensitivity ``d(r^T mu*) / d((1 - gamma) b)`` and the sensitivity of the expected discounted
return ``d(r^T mu* / (1 - gamma)) / db``: there is no unit conversion to make.

Solvers are cvxpy + Clarabel (imported when a solve first runs). Exact side only: these functions read ``P``.

The solvers live next to this module, one concept each: :mod:`.constrained_results` (the solutions and
:class:`ConstraintInfeasibleError`), :mod:`.constrained_feasibility` (the LP data, :func:`check_feasible`,
:func:`min_expected_costs`), :mod:`.constrained_solvers` (:func:`solve_lp`, :func:`solve_entropy_cmdp`) and
:mod:`.constrained_dual` (:func:`dual_ascent_expert`); every name is importable from here.
"""

from __future__ import annotations

from .constrained_dual import (  # noqa: F401
    _ascend,
    _dual_hessian,
    _gradient_step,
    _kkt_residual,
    _Lagrangian,
    _lagrangian,
    _newton_step,
    dual_ascent_expert,
)
from .constrained_feasibility import (  # noqa: F401
    _DT,
    _TIGHT,
    _check_solution,
    _flow,
    _LazyModule,
    _psi,
    _raise_infeasible,
    _reward,
    _solve,
    check_feasible,
    cp,
    min_expected_costs,
)
from .constrained_results import (  # noqa: F401
    _RESID_TOL,
    ConstraintInfeasibleError,
    EntropyCMDPSolution,
    ExpertSolution,
    LPSolution,
)
from .constrained_solvers import (  # noqa: F401
    _SIGMA_TOL,
    _effective_randomised,
    _ratio_policy,
    _vertex,
    solve_entropy_cmdp,
    solve_lp,
)

__all__ = [
    "ConstraintInfeasibleError",
    "EntropyCMDPSolution",
    "ExpertSolution",
    "LPSolution",
    "check_feasible",
    "dual_ascent_expert",
    "min_expected_costs",
    "solve_entropy_cmdp",
    "solve_lp",
]
# (the noqa: F401 imports keep every name this module held before the split importable from here)
