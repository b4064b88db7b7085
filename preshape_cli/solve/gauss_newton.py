"""Gauss-Newton steps regularised by the elasticity metric (Levenberg-Marquardt).

DESIGN, "Second order": the density term is a sum of squares

    J = 1/2 sum_C sum_p r_Cp^2,   r_Cp = sqrt(w_p |C|) (g_p rho_C - f(x_p)),   f = s q / Q,

and each r_Cp depends on the k+1 nodes of C and, through Q = int q, on one global
scalar. With P1 cells (``d|C| = |C| div V``, ``d rho = -rho div V``) its derivative with
Q frozen is, per vertex a of C,

    dr_Cp/dx_a = sqrt(w_p |C|) [ -1/2 (g_p rho_C + f_p) grad lambda_a
                                 - (s / Q) lambda_a(x_p) grad q(x_p) ],

and ``sum r dr`` is the exact DJ but for the normalisation's term. The Gauss-Newton
matrix ``H = sum_Cp grad r grad r^T`` then has the sparsity of the metric (node pairs
of a cell). **Q is frozen within a step**: its derivative is
``dQ[V] = int div(q V) = int_boundary q V.n`` (up to quadrature), zero for every
admissible V of a volume mesh (boundary nodes fixed or sliding tangentially) and of a
closed surface (tangential V), so the rank-one (two) correction it would add vanishes
on the directions the descent takes; the line search uses the exact J anyway.

The angle term ``sum_C w_C (1/n) sum_a x_a^q``, ``x_a = (sin theta0 / sin theta_a - 1)_+``,
is a function phi(L) = x^q of each corner's ``L_a = log sin theta_a``; its Gauss-Newton
part keeps phi'' and drops the curvature of L:
``H_angle = sum_C sum_a w_C / n phi''(L_a) grad L_a grad L_a^T`` with
``phi'' = q (q-1) x^(q-2) (x+1)^2 + q x^(q-1) (x+1) >= 0``. The radius-ratio
barrier is the same phi of ``L_C = log rr_C`` per cell, and gets the same part.

The step solves ``(P H P + lambda A) U = b`` on the free dofs (A the metric
``alpha_LE K_mu + alpha_L2 M``, b the split derivative, P the per-node projection of
``TrackingProblem.split``: the tangential part at sliding and tracked surface nodes),
and ``lambda = damping * tr(PHP) / tr(A)`` with ``damping`` adapted by the ratio of the
actual to the predicted decrease ``t b.U - t^2/2 U.PHP.U`` of the accepted step t.
"""

from __future__ import annotations

from functools import partial

import numpy as np

from preshape_cli.geometry.simplices import row_blocks
from preshape_cli.metric.assembly import MetricAssembler
from preshape_cli.metric.solvers import (
    PatternLDL,
    ReorderedDirect,
    choose_solver,
    factor_direct,
    factor_ldl,
    rigid_motions,
)
from preshape_cli.terms.ratio_barrier import barrier_curvature

#: Initial damping: lambda = DAMPING * tr(H) / tr(A).
DAMPING = 1e-2
#: Bounds of the damping, and its factors after a poor / a good step.
DAMPING_RANGE = (1e-6, 1e4)
GROW, SHRINK = 4.0, 1.0 / 3.0
#: ``auto`` in 2D: direct factors up to this many unknowns; beyond, and in 3D, the
#: inexact Jacobi-CG of :func:`inexact_cg`: a new matrix every iteration, so a
#: factorisation or an AMG set-up per iteration would cost far more than the CG
#: solves (a 2e5-tetrahedron artery: 1.5 s an AMG set-up, 0.05-0.15 s a CG solve).
GN_DIRECT_2D = 50_000
#: The forcing term of the inexact solves (Eisenstat-Walker): relative residual
#: ``eta = ETA_MAX sqrt(|b| / |b_0|)`` within ``[ETA_MIN, ETA_MAX]``, b the reduced
#: derivative: loose far from the minimiser, where the step only needs the model's
#: main decrease (1e-2 gets 99.6% of it on the artery's first step), tighter as J
#: converges.
ETA_MIN, ETA_MAX = 1e-4, 1e-2
#: CG iterations of an inexact solve at most: CG from 0 is a descent direction at
#: every iteration, so a truncated solve still gives a step the line search can take.
CG_MAX_ITERATIONS = 500
#: A step is poor below this ratio of actual to predicted decrease, good above the other.
POOR, GOOD = 0.25, 0.75


def block_index(term, block) -> int:
    """The index in ``term.blocks`` of ``block``: an index itself, or the slice of rows
    of one block (with the plain rule the blocks are ``row_blocks`` of the cells)."""
    if not isinstance(block, slice):
        return int(block)
    for i, b in enumerate(term.blocks):
        if isinstance(b.rows, slice) and b.rows == block:
            return i
    raise ValueError(f"no quadrature block of rows {block}")


def density_jacobian(term, points: np.ndarray, block) -> np.ndarray:
    """dr_Cp/dx_a (m, P, k+1, d) of the density residuals of the cells of quadrature
    block ``block`` (an index into ``term.blocks``, or its slice of rows) at ``points``
    (N, d), Q frozen (module docstring); ``term`` a
    :class:`~preshape_cli.terms.objective.DensityTracking`."""
    i = block_index(term, block)
    b = term.blocks[i]
    st = term.state(points)
    g_rho = b.g_quad * st.rho[b.rows, None]  # (m, P)
    f = st.scale * st.q_quad[i]
    dq, grad_lambda = term.quadrature_gradients(points, i, st.q_integral)
    jac = (-0.5 * (g_rho + f))[:, :, None, None] * grad_lambda[:, None]
    jac -= st.scale * b.bary[None, :, :, None] * dq[:, :, None, :]
    root = np.sqrt(st.volumes[b.rows, None] * b.weights)  # (m, P)
    return root[:, :, None, None] * jac


def block_residuals(term, points: np.ndarray, q_integral: float) -> list[np.ndarray]:
    """r_Cp = sqrt(w_p |C|) (g_p rho_C - s q(x_p) / Q) per quadrature block (m, P) at
    ``points`` with Q = ``q_integral`` held fixed (what :func:`density_jacobian`
    differentiates)."""
    from preshape_cli.geometry.simplices import cell_volumes

    d = points.shape[1]
    out = []
    for b in term.blocks:
        cells = term.cells[b.rows]
        volumes = cell_volumes(points, cells)
        x_quad = b.bary @ np.take(points, cells, axis=0)
        q = term.target.value(x_quad.reshape(-1, d)).reshape(len(cells), -1)
        residual = (b.g_quad * (term.volumes0[b.rows] / volumes)[:, None]
                    - term.g_integral * q / q_integral)
        out.append(np.sqrt(volumes[:, None] * b.weights) * residual)
    return out


def density_residuals(term, points: np.ndarray, q_integral: float) -> np.ndarray:
    """:func:`block_residuals` as one array: (M, P) with the plain rule (blocks of
    consecutive cells), the blocks' residuals one after the other (flat) otherwise."""
    parts = block_residuals(term, points, q_integral)
    if all(isinstance(b.rows, slice) for b in term.blocks):
        return np.concatenate(parts, axis=0)
    return np.concatenate([p.ravel() for p in parts])


def density_blocks(term, points: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """Element Gauss-Newton matrices ``scale sum_p dr_p/dx_a (dr_p/dx_b)^T``
    (M, k+1, d, k+1, d) of the density term at ``points``, each cell with its own rule
    (``scale`` is applied to the Jacobians: no pass over the element matrices)."""
    m, k1 = term.cells.shape
    d = points.shape[1]
    local = np.empty((m, k1, d, k1, d))
    for i, b in enumerate(term.blocks):
        jac = np.sqrt(scale) * density_jacobian(term, points, i)
        flat = jac.reshape(len(jac), jac.shape[1], k1 * d)  # (m, P, (k+1) d)
        local[b.rows] = (np.swapaxes(flat, 1, 2) @ flat).reshape(-1, k1, d, k1, d)
    return local


def angle_blocks(term, points: np.ndarray, weight: float) -> tuple[np.ndarray, np.ndarray]:
    """The cells with a corner below the threshold (rows (m,)) and their element
    Gauss-Newton matrices (m, k+1, d, k+1, d) of ``weight`` times the angle term
    (:class:`~preshape_cli.terms.shape.AngleShape`; module docstring)."""
    per_cell = term.cell_values(points)
    rows = np.flatnonzero(np.isfinite(per_cell) & (per_cell > 0))
    k1, d, n, q = term.k + 1, term.d, len(term.pairs), term.exponent
    local = np.zeros((len(rows), k1, d, k1, d))
    for block in row_blocks(len(rows)):
        log_sin, grads = term.corner_gradients(points, rows[block])
        x = np.maximum(term.sin0 * np.exp(-log_sin) - 1.0, 0.0)
        c = (weight / n) * term.weights[rows[block], None] * barrier_curvature(x, q)
        # sum_n c_n g_n g_n^T as one batched product (a quarter of einsum's time)
        flat = grads.reshape(len(c), n, k1 * d)
        local[block] = (np.swapaxes(c[:, :, None] * flat, 1, 2) @ flat).reshape(-1, k1, d, k1, d)
    return rows, local


def ratio_blocks(term, points: np.ndarray, weight: float) -> tuple[np.ndarray, np.ndarray]:
    """The cells below the barrier's start (rows (m,)) and their element Gauss-Newton
    matrices (m, 3, d, 3, d) of ``weight`` times the radius-ratio barrier
    (:class:`~preshape_cli.terms.ratio_barrier.RadiusRatioBarrier`): ``w_C phi''(L) grad L
    grad L^T`` with L = log rr, as for the angle term's corners."""
    per_cell = term.cell_values(points)
    rows = np.flatnonzero(np.isfinite(per_cell) & (per_cell > 0))
    log_rr, _, grads = term.log_ratio(points, rows, gradient=True)
    c = weight * term.weights[rows] * term.curvature(log_rr)
    return rows, np.einsum("m,mai,mbj->maibj", c, grads, grads, optimize=True)


def split_projection(problem, points: np.ndarray) -> np.ndarray | None:
    """The per-node linear map P (N, d, d) of ``problem.split`` at ``points`` (columns:
    the split of each unit field), or None where split is the identity."""
    if problem.slider is None and (not problem.is_surface or problem.component == "full"):
        return None
    n, d = points.shape
    columns = []
    for c in range(d):
        unit = np.zeros((n, d))
        unit[:, c] = 1.0
        columns.append(problem.split(unit, points))
    return np.stack(columns, axis=2)


def project_blocks(local: np.ndarray, cells: np.ndarray, projection: np.ndarray | None
                   ) -> np.ndarray:
    """``P_a H_ab P_b^T`` per element (M, k+1, d, k+1, d) for the node maps P (N, d, d),
    in place: only the elements with a node whose P is not the identity (a sliding or
    fixed boundary node) change, a few percent of them."""
    if projection is None:
        return local
    d = projection.shape[1]
    moved = ~np.all(projection == np.eye(d), axis=(1, 2))
    rows = np.flatnonzero(moved[cells].any(axis=1))
    p = projection[cells[rows]]  # (R, k+1, d, d)
    part = np.einsum("maij,majbk->maibk", p, local[rows], optimize=True)
    local[rows] = np.einsum("maibk,mblk->maibl", part, p, optimize=True)
    return local


def damped_system(hessian, metric, damping: float):
    """``hessian + damping * metric`` (CSR). Both come from one
    :class:`~preshape_cli.metric.assembly.MetricAssembler` pattern on a volume mesh, and
    then the sum keeps it, explicit zeros included (a sparse sum drops exact zeros,
    which would change the pattern a factorisation reuses)."""
    import scipy.sparse as sp

    if (hessian.shape == metric.shape and np.array_equal(hessian.indptr, metric.indptr)
            and np.array_equal(hessian.indices, metric.indices)):
        return sp.csr_matrix((hessian.data + damping * metric.data, hessian.indices,
                              hessian.indptr), shape=hessian.shape)
    return (hessian + damping * metric).tocsr()


def inexact_cg(matrix, rhs: np.ndarray, rtol: float,
               max_iterations: int = CG_MAX_ITERATIONS) -> tuple[np.ndarray, int]:
    """U (n,) with ``|matrix U - rhs| <= rtol |rhs|`` by Jacobi-preconditioned CG from
    U = 0, or its last iterate after ``max_iterations`` (each iterate of CG from 0 on an
    SPD system decreases the quadratic model, so ``rhs . U > 0``: a descent direction
    whatever the truncation); and the iterations taken."""
    import scipy.sparse.linalg as spla

    inverse_diagonal = 1.0 / matrix.diagonal()
    count = [0]

    def counted(_):
        count[0] += 1

    u, _ = spla.cg(matrix, rhs, rtol=rtol, atol=0.0, maxiter=max_iterations,
                   M=spla.LinearOperator(matrix.shape, matvec=lambda r: inverse_diagonal * r),
                   callback=counted)
    return u, count[0]


class LevenbergMarquardt:
    """The damped Gauss-Newton direction of a descent and its damping (module docstring).

    ``problem`` a :class:`~preshape_cli.problem.tracking.TrackingProblem`, ``objective`` its
    :class:`~preshape_cli.terms.objective.Objective` (the density term, and the angle term and
    the radius-ratio barrier when they are on, give Gauss-Newton parts; other terms
    none), ``solver`` a name of
    :data:`~preshape_cli.metric.solvers.SOLVERS` or ``auto``, ``linear_rtol`` the
    relative residual of the iterative solves (None: :func:`inexact_cg`'s forcing term
    with ``auto``, the solver's default with ``cg`` and ``amg``). The matrices live on
    the free dofs of ``problem.fixed``, in the order of the metric's.

    The PETSc backend's :class:`~preshape_cli.parallel.gauss_newton.PetscLevenbergMarquardt`
    shares the element matrices (:meth:`element_blocks`), the forcing term
    (:meth:`forcing`) and the damping (:meth:`update`); it assembles and solves the
    damped system on PETSc instead.
    """

    def __init__(self, problem, objective, solver: str = "auto",
                 linear_rtol: float | None = None):
        self.use_terms(problem, objective, linear_rtol)
        n, d = problem.points0.shape
        self.assembler = MetricAssembler(problem.tracked_cells, n, d, problem.fixed)
        n_free = len(self.assembler.free_dofs)
        #: ``auto`` on large or 3D systems: :func:`inexact_cg`, no factors.
        self.inexact = solver == "auto" and (d == 3 or n_free > GN_DIRECT_2D)
        self.factor = None if self.inexact else choose_solver(solver, n_free, d)
        if self.factor in (factor_direct, factor_ldl):  # one pattern, a new matrix a step
            self.factor = PatternLDL() if d == 2 else ReorderedDirect()
        elif linear_rtol is not None and self.factor is not None:  # cg, amg
            self.factor = partial(self.factor, rtol=linear_rtol)

    def use_terms(self, problem, objective, linear_rtol: float | None) -> None:
        """Take the terms of ``objective`` that have Gauss-Newton parts (their kernels:
        :meth:`kernel`) and start the damping and the forcing term."""
        self.problem = problem
        self.density_weight, density = objective.density
        self.density = self.kernel(density)
        self.density.keep_quadrature_gradients = True
        self.angle = [(w, self.kernel(t)) for w, t in objective.of_role("angle")]
        for _, term in self.angle:
            term.keep_gradients = True
        self.barrier = [(w, self.kernel(t)) for w, t in objective.of_role("ratio_barrier")]
        self.linear_rtol = linear_rtol
        self.rhs_norm0: float | None = None
        #: CG iterations of the last inexact solve.
        self.cg_iterations = 0
        self.damping = DAMPING
        self.predicted = None

    @staticmethod
    def kernel(term):
        """The term whose cells the element matrices are computed on (serial: itself)."""
        return term

    def element_blocks(self, points: np.ndarray) -> np.ndarray:
        """The element matrices of P H P (m, k+1, d, k+1, d) on the density term's cells
        at ``points`` (N, d): the density term's Gauss-Newton blocks (with its weight in
        J) plus those of the angle term and the radius-ratio barrier on the same cells,
        projected by the nodes' split maps, with respect to the descent's scaled
        coordinates ``points / problem.length`` (a factor length^2)."""
        problem = self.problem
        squared_length = problem.length ** 2
        local = density_blocks(self.density, points, self.density_weight * squared_length)
        for weight, term in self.angle:
            rows, part = angle_blocks(term, points, weight * squared_length)
            local[rows] += part
        for weight, term in self.barrier:
            rows, part = ratio_blocks(term, points, weight * squared_length)
            local[rows] += part
        return project_blocks(local, self.density.cells, split_projection(problem, points))

    def matrix(self, points: np.ndarray):
        """P H P (reduced CSR) at ``points``: :meth:`element_blocks` summed on the
        assembler's pattern."""
        return self.assembler.scatter(np.moveaxis(self.element_blocks(points), (2, 4), (0, 1)))

    def forcing(self, rhs_norm: float) -> tuple[float, int | None]:
        """The relative residual of an inexact solve for a right-hand side of norm
        ``rhs_norm`` and its iteration cap: ``linear_rtol`` when given (cap None: the
        solver's own), else Eisenstat-Walker's ``ETA_MAX sqrt(|b| / |b_0|)`` within
        ``[ETA_MIN, ETA_MAX]`` (``b_0`` the first right-hand side) and
        :data:`CG_MAX_ITERATIONS`."""
        if self.rhs_norm0 is None:
            self.rhs_norm0 = max(rhs_norm, 1e-300)
        if self.linear_rtol is not None:
            return self.linear_rtol, None
        eta = ETA_MAX * np.sqrt(rhs_norm / self.rhs_norm0)
        return float(np.clip(eta, ETA_MIN, ETA_MAX)), CG_MAX_ITERATIONS

    def direction(self, points: np.ndarray, rhs: np.ndarray, metric) -> np.ndarray:
        """The reduced step U of ``(P H P + lambda A) U = rhs`` at ``points``, with
        ``metric`` the assembled :class:`~preshape_cli.metric.solvers.MetricSystem` (A); keeps
        what :meth:`update` needs for the predicted decrease."""
        hessian = self.matrix(points)
        scale = hessian.diagonal().sum() / max(metric.matrix.diagonal().sum(), 1e-300)
        system = damped_system(hessian, metric.matrix, self.damping * scale)
        if self.inexact:
            rtol, cap = self.forcing(float(np.linalg.norm(rhs)))
            u, self.cg_iterations = inexact_cg(system, rhs, rtol,
                                               cap or 10 * max(len(rhs), 1))
        else:
            solve = self.factor(system, rigid_motions(points / self.problem.length,
                                                      self.assembler.free_dofs))
            u = solve(rhs, None)
        self.predicted = (float(rhs @ u), float(u @ (hessian @ u)))
        return u

    def predicted_decrease(self, step: float) -> float:
        """``t b.U - t^2/2 U.PHP.U`` for the last direction and step t."""
        slope, curvature = self.predicted
        return step * slope - 0.5 * step * step * curvature

    def refused(self) -> None:
        """Grow the damping twice over (up to its bound) after a direction the line
        search found no step along."""
        self.damping = min(self.damping * GROW**2, DAMPING_RANGE[1])

    def update(self, actual: float, step: float) -> float:
        """Adapt the damping to the accepted step t and its actual decrease of J: grow it
        after a poor step (ratio < POOR) or a shortened one (t < 1), shrink it after a
        good full step (ratio > GOOD); returns the ratio."""
        predicted = self.predicted_decrease(step)
        ratio = actual / predicted if predicted > 0 else 0.0
        if ratio < POOR or step < 1.0:
            self.damping *= GROW
        elif ratio > GOOD:
            self.damping *= SHRINK
        self.damping = float(np.clip(self.damping, *DAMPING_RANGE))
        return ratio
