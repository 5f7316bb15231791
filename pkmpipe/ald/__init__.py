"""ALD: augmented Lagrangian on the decoupled dynamics (SPEC §5, paper eqs. 22–26).

The outer (dual) loop is the bound-constrained Lagrangian method of Conn, Gould and Toint
(LANCELOT; Nocedal & Wright, Algorithm 17.4) with explicit multipliers: ``sigma`` for the
equalities (penalty ``sigmaᵀ s + mu/2 |s|²``) and ``rho >= 0`` for the inequalities
(Rockafellar's penalty ``(|max(0, rho + mu g)|² - |rho|²) / (2 mu)``). The bounds on ``h`` and
``v`` stay bounds. The final state is attained at every iterate: Newton steps live in the null
space of its linearization (``P = I - Sᵀ(S Sᵀ)^{-1} S``, eqs. 25–26) and every trial point is
re-adjusted by the exact minimum-norm correction of ``v``.

Modules: :mod:`~pkmpipe.ald.lagrangian` (the augmented Lagrangian and its derivatives),
:mod:`~pkmpipe.ald.manifold` (the final-state manifold), :mod:`~pkmpipe.ald.trust_region` and
:mod:`~pkmpipe.ald.bfgs` (the inner solvers), :mod:`~pkmpipe.ald.solver` (the outer loop).

The inner (primal) loop is a projected trust-region Newton method on the augmented
Lagrangian with exact Hessians: ``(3 d + 1)``-square blocks per sampling period (``d`` the
machine's task dimension), in closed form where the machine offers them
(:meth:`~pkmpipe.machine.base.Machine.period_derivatives`; the biglide's
:mod:`pkmpipe.ocp.period_derivatives`) or by automatic differentiation
(:mod:`pkmpipe.ocp.period_autodiff`), chained through the exact rollout, plus the final
state's curvature; the subproblem is solved exactly (Moré–Sorensen) in the eigenbasis of the
projected Hessian, and a variable the step would push out of the box is pinned on its bound
and the step re-solved on the others. (A BFGS inner loop with a projected Armijo search is the
fallback for the nonlinear rollouts: rk4/abm4 with task contact.) Everything is vectorized over
a batch of trajectories of equal structure, and each row runs at its own pace: every pass
takes one inner step on every live row, and a row whose subproblem is finished gets its outer
update at once. Each trajectory keeps its own multipliers, penalty, tolerances and status, so
its result depends on the batch it is solved in only through round-off (about 1e-13).

A warm-started row (:func:`~pkmpipe.ald.solver.solve_batch`'s ``warm_start``) starts from the
given point with multipliers estimated there and its final tolerances, and its trust region
measures a period's change relative to the period (:data:`WARM_PERIOD_SCALE`); the cold rows'
steps are unchanged.
"""

from pkmpipe.ald.solver import (
    INFEASIBLE_TOL,
    PROGRESS,
    STALL_LIMIT,
    WARM_ETA,
    WARM_NEAR_ACTIVE,
    WARM_PERIOD_SCALE,
    BatchSolver,
    WarmStart,
    solve,
    solve_batch,
)
from pkmpipe.ald.state import STEP_TOL, ALParams

__all__ = [
    "INFEASIBLE_TOL",
    "PROGRESS",
    "STALL_LIMIT",
    "STEP_TOL",
    "WARM_ETA",
    "WARM_NEAR_ACTIVE",
    "WARM_PERIOD_SCALE",
    "ALParams",
    "BatchSolver",
    "WarmStart",
    "solve",
    "solve_batch",
]
