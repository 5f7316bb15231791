"""ALD's outer (dual) loop and its entry points: :func:`solve`, :func:`solve_batch`.

The bound-constrained Lagrangian method of Conn, Gould and Toint (LANCELOT; Nocedal & Wright,
Algorithm 17.4) with explicit multipliers, each row at its own pace; see :mod:`pkmpipe.ald`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from pkmpipe.ald.bfgs import BFGSMixin
from pkmpipe.ald.state import Duals
from pkmpipe.ald.trust_region import MIN_START_RADIUS, NewtonCache, NewtonMixin
from pkmpipe.exceptions import ConfigError, warn_convergence
from pkmpipe.ocp.initial import initial_guess
from pkmpipe.ocp.period_autodiff import period_al_derivatives_autodiff
from pkmpipe.ocp.problem import PlanningProblem
from pkmpipe.ocp.scoring import score
from pkmpipe.ocp.transcription import DTYPE, BatchData, Evaluation, Transcription
from pkmpipe.resources import check_solve_memory
from pkmpipe.result import OuterRecord, PlanResult, Status, Trajectory
from pkmpipe.threads import torch_single_thread

Tensor = torch.Tensor

#: Penalty increases without progress on feasibility after which a problem is infeasible.
STALL_LIMIT = 4
#: An outer iteration makes progress if it cuts the best infeasibility to this fraction.
PROGRESS = 0.9
#: Scaled violation above which a stalled problem is declared infeasible.
INFEASIBLE_TOL = 1e-4

#: A warm start: periods ``h`` (s, ``(N,)``) and accelerations ``v`` (m/s², ``(N, n)``).
WarmStart = tuple[np.ndarray, np.ndarray]
#: Feasibility tolerance of a warm start's first subproblem (the cold start's is ``mu0**-0.1``):
#: loose enough that the first multiplier update comes after one subproblem.
WARM_ETA = 1e-2
#: Weight of a relative change of a period in a warm-started row's trust region: the region is
#: ``|(WARM_PERIOD_SCALE dh / h_0, dv)|_2 <= radius`` (``h_0`` the warm start's periods, ``dv``
#: in m/s²) instead of the cold start's ``|(dh, dv)|_2 <= radius``. A proposal's periods are
#: off by a few percent of each period (its models predict ``log h``), so a short period may
#: move less, and a long one more, than a step in ``v``.
WARM_PERIOD_SCALE = 0.7
#: A warm start's multipliers are estimated on the constraints within this of their limit
#: (scaled) at its point, the ones it touches: the learned stage keeps its plans a margin
#: (``online.speed_margin``, ``force_margin``, 1%) inside the limits, and a positive estimate on
#: a constraint the optimum leaves inactive costs the first subproblem its accuracy.
WARM_NEAR_ACTIVE = 1e-3


def solve(problem: PlanningProblem, warm_start: WarmStart | None = None) -> PlanResult:
    """Solve one planning problem with ALD (options from ``problem.config.solver``).

    ``warm_start = (h, v)`` starts from that point instead of the SPEC §5 initial guess; see
    :func:`solve_batch`.
    """
    return solve_batch([problem], warm_start=None if warm_start is None else [warm_start])[0]


def solve_batch(
    problems: Sequence[PlanningProblem],
    progress: Callable[[int], None] | None = None,
    warm_start: Sequence[WarmStart | None] | None = None,
) -> list[PlanResult]:
    """Solve many problems, vectorized over batches of equal structure.

    Results come back in the order of ``problems``; ``progress(n)`` is called as each batch of
    ``n`` problems finishes. Batches hold at most ``solver.batch_size`` problems.

    ``warm_start`` gives, per problem, ``None`` (the cold start of SPEC §5, unchanged) or an
    initial point ``(h, v)``: periods (s, ``(N,)``) and accelerations (m/s², ``(N, n)``), e.g.
    an online planner's proposal. It is clipped into the bounds and projected onto the final
    state like the cold guess; then the multipliers start from least-squares KKT estimates at
    that point (:func:`~pkmpipe.ocp.multipliers.kkt_multipliers`, on the constraints it
    touches: :data:`WARM_NEAR_ACTIVE`) instead of zero, and the tolerances from their final
    values (optimality ``solver.omega_star`` from the first subproblem, feasibility
    :data:`WARM_ETA` then the usual tightening), since a point near the optimum needs no loose
    early subproblems; its trust region measures a change of a period relative to the period
    (:data:`WARM_PERIOD_SCALE`). Raises :class:`ConfigError` for a warm start of the wrong shape
    or with non-finite values.
    """
    warm = _check_warm_starts(problems, warm_start)
    with torch_single_thread():
        return _solve_groups(problems, progress, warm)


def _check_warm_starts(
    problems: Sequence[PlanningProblem], warm_start: Sequence[WarmStart | None] | None
) -> list[WarmStart | None]:
    if warm_start is None:
        return [None] * len(problems)
    if len(warm_start) != len(problems):
        raise ConfigError(
            f"warm_start has {len(warm_start)} entries for {len(problems)} problems; they must match"
        )
    out: list[WarmStart | None] = []
    for i, (p, w) in enumerate(zip(problems, warm_start, strict=True)):
        if w is None:
            out.append(None)
            continue
        n = len(p.start)
        try:
            h, v = (np.asarray(a, dtype=np.float64) for a in w)
        except (TypeError, ValueError) as e:
            raise ConfigError(
                f"warm_start[{i}] must be a pair (h, v) of numeric arrays: {e}"
            ) from e
        if h.shape != (p.N,) or v.shape != (p.N, n):
            raise ConfigError(
                f"warm_start[{i}] has h of shape {h.shape} and v of shape {v.shape}; problem "
                f"{i} needs ({p.N},) and ({p.N}, {n})"
            )
        if not (np.isfinite(h).all() and np.isfinite(v).all()):
            raise ConfigError(f"warm_start[{i}] holds NaN or infinite values")
        out.append((h, v))
    return out


def _solve_groups(
    problems: Sequence[PlanningProblem],
    progress: Callable[[int], None] | None,
    warm: Sequence[WarmStart | None],
) -> list[PlanResult]:
    results: list[PlanResult | None] = [None] * len(problems)
    groups: dict[object, list[int]] = {}
    for i, p in enumerate(problems):
        groups.setdefault(p.structure, []).append(i)
    for idx in groups.values():  # refuse before allocating what the machine cannot hold
        first = problems[idx[0]]
        check_solve_memory(first.N, min(len(idx), first.config.solver.batch_size))
    for idx in groups.values():
        size = problems[idx[0]].config.solver.batch_size
        for start in range(0, len(idx), size):
            chunk = idx[start : start + size]
            solver = BatchSolver([problems[i] for i in chunk], [warm[i] for i in chunk])
            for i, res in zip(chunk, solver.run(), strict=False):
                results[i] = res
            if progress is not None:
                progress(len(chunk))
    return [r for r in results if r is not None]


@dataclass
class _Rows:
    """Per-trajectory state of the outer loop (numpy, shape ``(B,)`` unless noted)."""

    mu: np.ndarray
    omega: np.ndarray
    eta: np.ndarray
    done: np.ndarray  # bool
    status: list[Status]
    n_outer: np.ndarray
    n_inner: np.ndarray
    stall: np.ndarray
    best_infeas: np.ndarray
    history: list[list[OuterRecord]]
    cpu: np.ndarray
    best_z: Tensor  # (B, n) the best iterate so far (least violation)
    best_viol: np.ndarray
    chi: np.ndarray  # optimality measure at the last inner iterate


class BatchSolver(NewtonMixin, BFGSMixin):
    """ALD on a batch of problems of equal structure."""

    def __init__(
        self, problems: list[PlanningProblem], warm: Sequence[WarmStart | None] | None = None
    ) -> None:
        self.problems = problems
        self.warm = list(warm) if warm is not None else [None] * len(problems)
        self.tr = Transcription.of(problems[0])
        self.opts = problems[0].config.solver
        self.data = BatchData.of(problems)
        self.N = self.tr.N
        #: task dimension of the machine; ``n`` is the number of variables, ``(1 + d) N``
        self.d = self.tr.n
        self.n = (1 + self.d) * self.N
        (hlo, hhi), (vlo, vhi) = self.tr.bounds()
        self.lo = torch.cat(
            [torch.full((self.N,), hlo, dtype=DTYPE), torch.tensor(vlo, dtype=DTYPE).repeat(self.N)]
        )
        self.hi = torch.cat(
            [torch.full((self.N,), hhi, dtype=DTYPE), torch.tensor(vhi, dtype=DTYPE).repeat(self.N)]
        )
        self.layout = self.tr.layout()
        cfg = self.tr.config
        self.linear_final = cfg.problem.integrator == "exact" or not cfg.machine.has_contact
        # exact Hessians by periods need the exact step (v held, no contact in the dynamics)
        self.structured = self.linear_final and not cfg.machine.decoupled_contact
        # the travel-time row couples all periods: the Newton loop adds it analytically
        self.time_col = self.layout.ineq["travel_time"].start
        self.period_weights = torch.ones(self.layout.n_ineq, dtype=DTYPE)
        self.period_weights[self.time_col] = 0.0
        # the machine's closed-form per-period derivatives, else automatic differentiation
        self.period_derivatives = cfg.machine.period_derivatives() or period_al_derivatives_autodiff
        # and the inequality rows' Jacobians with them (the kinks' gradients), else reverse mode
        self.period_row_derivatives = cfg.machine.period_row_derivatives()
        self.step_scale = None  # the Euclidean trust region unless rows are warm-started

    def run(self) -> list[PlanResult]:
        B = len(self.problems)
        opts = self.opts
        h0, v0 = zip(
            *(
                initial_guess(p) if w is None else w
                for p, w in zip(self.problems, self.warm, strict=True)
            ),
            strict=False,
        )
        z = torch.cat(
            [
                torch.tensor(np.array(h0), dtype=DTYPE),
                torch.tensor(np.array(v0), dtype=DTYPE).reshape(B, -1),
            ],
            1,
        )
        z = torch.clamp(z, self.lo, self.hi)
        z = self.restore(z, self.data, torch.ones_like(z))
        z_init = z.clone()
        mu0 = opts.mu0
        rows = _Rows(
            mu=np.full(B, mu0),
            omega=np.full(B, 1.0 / mu0),
            eta=np.full(B, mu0**-0.1),
            done=np.zeros(B, dtype=bool),
            status=[Status.MAX_ITER] * B,
            n_outer=np.zeros(B, dtype=int),
            n_inner=np.zeros(B, dtype=int),
            stall=np.zeros(B, dtype=int),
            best_infeas=np.full(B, np.inf),
            history=[[] for _ in range(B)],
            cpu=np.zeros(B),
            best_z=z.clone(),
            best_viol=np.full(B, np.inf),
            chi=np.full(B, np.inf),
        )
        duals = Duals(
            torch.zeros((B, self.layout.n_ineq), dtype=DTYPE),
            torch.zeros((B, self.layout.n_eq), dtype=DTYPE),
            rows.mu,
        )
        self.warm_rows = np.asarray([w is not None for w in self.warm], dtype=bool)
        if self.warm_rows.any():
            self.warm_duals(z, duals, rows)
            self.step_scale = self.warm_step_scale(z)
        if self.structured:
            self.run_newton(z, duals, rows)
        else:
            self.run_bfgs(z, duals, rows)
        return self.results(rows, z_init, duals.rho)

    def warm_duals(self, z: Tensor, duals: Duals, rows: _Rows) -> None:
        """Multipliers and tolerances of the warm-started rows (see :func:`solve_batch`)."""
        from pkmpipe.ocp.multipliers import kkt_multipliers

        w = np.flatnonzero(self.warm_rows)
        wt = torch.as_tensor(w)
        duals.rho[wt] = kkt_multipliers(self.tr, z[wt], self.data.index(wt), WARM_NEAR_ACTIVE)
        rows.omega[w] = self.opts.omega_star
        rows.eta[w] = max(WARM_ETA, self.opts.eta_star)

    def warm_step_scale(self, z: Tensor) -> Tensor:
        """The trust-region scale ``D`` ``(B, n)`` of a batch with warm-started rows: 1 on
        the cold rows (their steps unchanged, bit for bit), ``WARM_PERIOD_SCALE / h_0`` on the
        periods of the warm rows (``h_0`` their clipped, projected start)."""
        D = torch.ones_like(z)
        w = torch.as_tensor(np.flatnonzero(self.warm_rows))
        D[w, : self.N] = WARM_PERIOD_SCALE / z[w, : self.N]
        return D

    def run_newton(self, z: Tensor, duals: Duals, rows: _Rows) -> None:
        """The outer loop with Newton inner loops, each row at its own pace: every pass takes
        one inner step on every live row, and a row whose subproblem is finished gets its outer
        update at once, so the batch never waits for its slowest row's subproblem."""
        opts = self.opts
        B = z.shape[0]
        radius = torch.full((B,), 0.1, dtype=DTYPE)
        iters = np.zeros(B, dtype=int)  # iterations of each row's current subproblem
        fresh = np.ones(B, dtype=bool)  # the row starts a new subproblem
        cache = NewtonCache.empty(B, self.n, 2 * self.d)
        while True:
            live = np.flatnonzero(~rows.done)
            if live.size == 0:
                break
            t0 = time.process_time()
            start = live[fresh[live]]
            if start.size:
                # a radius that collapsed in the previous subproblem says nothing about this one
                st = torch.as_tensor(start)
                radius[st] = radius[st].clamp(min=MIN_START_RADIUS)
                fresh[start] = False
            omega = np.maximum(rows.omega[live], opts.omega_star)
            chi, stop = self.newton_step(
                live, z, radius, duals, omega, iters, opts.max_inner, cache
            )
            rows.chi[live] = chi
            rows.cpu[live] += (time.process_time() - t0) / live.size
            finished = live[stop]
            if finished.size:
                self.outer_update(finished, z, iters[finished], duals, rows)
                cache.valid[finished] = False  # new multipliers, new function
                iters[finished] = 0
                fresh[finished] = True

    def run_bfgs(self, z: Tensor, duals: Duals, rows: _Rows) -> None:
        """The outer loop with BFGS inner loops, the batch in lockstep (the fallback)."""
        opts = self.opts
        B = z.shape[0]
        Hinv = torch.eye(self.n, dtype=DTYPE).repeat(B, 1, 1)
        for _outer in range(opts.max_outer):
            live = np.flatnonzero(~rows.done)
            if live.size == 0:
                break
            t0 = time.process_time()
            lt = torch.as_tensor(live)
            prm = duals.params(self.data, lt)
            omega = np.maximum(rows.omega[live], opts.omega_star)
            z_l, H_l, it, chi_l = self.inner(z[lt], Hinv[lt], prm, omega, opts.max_inner)
            Hinv[lt] = H_l
            z[lt] = z_l
            rows.chi[live] = chi_l
            rows.cpu[live] += (time.process_time() - t0) / live.size
            self.outer_update(live, z, it, duals, rows)

    def outer_update(
        self, live: np.ndarray, z: Tensor, it: np.ndarray, duals: Duals, rows: _Rows
    ) -> None:
        """Record the outer iteration of ``live`` rows whose subproblems ended at ``z[live]``
        after ``it`` inner iterations, and update their multipliers, penalty and tolerances
        (LANCELOT), statuses and best iterates."""
        t0 = time.process_time()
        opts = self.opts
        lt = torch.as_tensor(live)
        z_l = z[lt]
        rho, sigma = duals.rho, duals.sigma
        mu_t = torch.as_tensor(rows.mu[live], dtype=DTYPE)
        me = self.layout.n_eq
        with torch.no_grad():
            ev = self.evaluate(z_l, self.data.index(lt))
            g_l, s_l = ev.g, ev.s
            rho_l = rho[lt]
            comp = torch.maximum(g_l, -rho_l / mu_t[:, None])
            infeas = torch.cat([comp.abs(), s_l.abs()], 1).amax(-1).numpy()
            viol = (
                torch.cat([torch.clamp(g_l, min=0.0), s_l.abs(), ev.final.abs()], 1)
                .amax(-1)
                .numpy()
            )
        rows.n_outer[live] += 1
        rows.n_inner[live] += it
        rows.cpu[live] += (time.process_time() - t0) / live.size
        for j, r in enumerate(live):
            if viol[j] < rows.best_viol[r] or viol[j] <= opts.eta_star:
                rows.best_viol[r] = viol[j]
                rows.best_z[r] = z_l[j]
            rows.history[r].append(
                OuterRecord(
                    outer=int(rows.n_outer[r]),
                    inner_iterations=int(it[j]),
                    cpu_seconds=float(rows.cpu[r]),
                    travel_time=float(z_l[j, : self.N].sum()),
                    energy=float(ev.cost_energy[j]),
                    cost=float(ev.cost[j]),
                    eq_precision=float(torch.cat([ev.final[j].abs(), s_l[j].abs()]).max()),
                    ineq_precision=float(torch.clamp(g_l[j], min=0.0).max()),
                    kkt=float(rows.chi[r]),
                    mu=float(rows.mu[r]),
                )
            )
        ok = infeas <= rows.eta[live]
        conv = ok & (infeas <= opts.eta_star) & (rows.chi[live] <= opts.omega_star)
        upd = torch.as_tensor(ok)
        new_rho = torch.clamp(rho_l + mu_t[:, None] * g_l, min=0.0)
        rho[lt[upd]] = new_rho[upd]
        if me:
            sigma[lt[upd]] = (sigma[lt] + mu_t[:, None] * s_l)[upd]
        for j, r in enumerate(live):
            if conv[j]:
                rows.done[r] = True
                rows.status[r] = Status.CONVERGED
                rows.best_z[r] = z_l[j]
                continue
            if ok[j]:
                rows.eta[r] = max(rows.eta[r] / rows.mu[r] ** 0.9, opts.eta_star)
                rows.omega[r] = max(rows.omega[r] / rows.mu[r], opts.omega_star)
            else:
                if infeas[j] < PROGRESS * rows.best_infeas[r]:
                    rows.stall[r] = 0
                else:
                    rows.stall[r] += 1
                rows.mu[r] = min(rows.mu[r] * opts.mu_growth, opts.mu_max)
                rows.eta[r] = max(rows.mu[r] ** -0.1, opts.eta_star)
                rows.omega[r] = max(1.0 / rows.mu[r], opts.omega_star)
                at_cap = rows.mu[r] >= opts.mu_max
                if (rows.stall[r] >= STALL_LIMIT or at_cap) and viol[j] > INFEASIBLE_TOL:
                    rows.done[r] = True
                    rows.status[r] = Status.INFEASIBLE
            rows.best_infeas[r] = min(rows.best_infeas[r], infeas[j])
            if rows.n_outer[r] >= opts.max_outer:
                rows.done[r] = True  # status stays max_iter

    def trajectories(self, z: Tensor) -> tuple[list[Trajectory], Evaluation]:
        """The trajectory of every row of ``z`` ``(B, n)`` and their evaluation (one batched
        evaluation; each trajectory owns copies of its rows)."""
        with torch.no_grad():
            ev = self.evaluate(z, self.data)
        h, v = self.split(z)
        arrays = [a.numpy() for a in (h, v, ev.X, ev.Xd, ev.tau_start, ev.tau_end, ev.kappa)]
        trajs = [Trajectory(*(a[r].copy() for a in arrays)) for r in range(z.shape[0])]
        return trajs, ev

    def results(self, rows: _Rows, z_init: Tensor, rho: Tensor) -> list[PlanResult]:
        """Every row's result: its best iterate, evaluated and scored for the whole batch at
        once."""
        trajs, ev = self.trajectories(rows.best_z)
        inits, _ = self.trajectories(z_init)
        h, v = self.split(rows.best_z)
        scores = score(self.tr, h, v, self.data, ev, rho)
        costs = [a.numpy() for a in (ev.cost, ev.cost_energy, ev.cost_kinetic, ev.cost_time)]
        out = []
        for r, (traj, init) in enumerate(zip(trajs, inits, strict=True)):
            violations, active = scores.violations_of(r), scores.active_of(r)
            status = rows.status[r]
            max_violation = max(violations.values())
            if status is not Status.CONVERGED:
                warn_convergence(
                    f"ALD {status.value} after {rows.n_outer[r]} outer iterations "
                    f"(worst scaled violation {max_violation:.2e})"
                )
            p = self.problems[r]
            pass_err = (
                np.hypot.reduce(traj.X[list(p.passage_indices)] - np.array(p.passages), axis=-1)
                if p.passages
                else np.zeros(0)
            )
            out.append(
                PlanResult(
                    status=status,
                    trajectory=traj,
                    initial=init,
                    cost=float(costs[0][r]),
                    cost_energy=float(costs[1][r]),
                    cost_kinetic=float(costs[2][r]),
                    cost_time=float(costs[3][r]),
                    max_violation=float(max_violation),
                    violations=violations,
                    active=active,
                    kkt_residual=float(rows.chi[r]),
                    n_outer=int(rows.n_outer[r]),
                    n_inner=int(rows.n_inner[r]),
                    cpu_seconds=float(rows.cpu[r]),
                    history=tuple(rows.history[r]),
                    passage_errors=pass_err,
                )
            )
        return out
