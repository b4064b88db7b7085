"""Gauss-Newton (Levenberg-Marquardt) on PETSc: the serial damped step, distributed.

:class:`PetscLevenbergMarquardt` is the serial
:class:`~preshape_cli.solve.gauss_newton.LevenbergMarquardt` with another assembly and
solve of ``(P H P + lambda A) U = b``:

- each rank computes the element Gauss-Newton matrices of its own tracked cells with the
  serial kernels (:meth:`~preshape_cli.solve.gauss_newton.LevenbergMarquardt.element_blocks`:
  density, angle term, radius-ratio barrier, projected at sliding nodes; the density
  term's normalisation is summed over the ranks);
- the damped system is a distributed AIJ matrix with the metric's rows and pattern
  (:class:`~preshape_cli.parallel.metric.PetscMetric`'s preallocation; the tracked
  cells' node pairs are node pairs of metric cells): a copy of A scaled by
  ``lambda = damping tr(PHP) / tr(A)``, the traces summed over the ranks, plus the
  element matrices added through PETSc's global block numbering (fixed nodes are -1,
  which PETSc drops; rows of other ranks are sent at assembly);
- KSP CG solves it from U = 0 to the serial forcing term (Eisenstat-Walker within
  ``[ETA_MIN, ETA_MAX]``, at most ``CG_MAX_ITERATIONS``, a truncated solve kept as the
  serial one is: CG from 0 gives a descent direction at every iteration) or to
  ``--linear-rtol`` when given, in the unpreconditioned residual norm as scipy's CG
  measures it. The preconditioner is Jacobi: the matrix is new every iteration, a
  GAMG set-up per iteration costs more than the CG iterations it saves on the sample
  cube and the distorted square, and GAMG's smoothers can make CG fail
  (:data:`PRECONDITIONER`);
- U is gathered onto every rank as the metric solve's is, so the predicted decrease
  ``t b.U - t^2/2 U.PHP.U`` (``b.U`` on the replicated vectors, ``U.PHP.U`` summed
  element by element over the ranks) and the damping's updates are the same on all
  ranks.
"""

from __future__ import annotations

import numpy as np

from preshape_cli.errors import ConvergenceError
from preshape_cli.parallel.metric import cg_solver
from preshape_cli.parallel.terms import PartitionedTerm
from preshape_cli.solve.gauss_newton import LevenbergMarquardt

#: The preconditioner of the damped system's CG, whatever ``--solver``: Jacobi. Measured
#: on one rank (docs/large-meshes.md): a direction on the sample cube 0.25 s with Jacobi
#: (36 CG iterations) against 0.36 s with GAMG (6), on the distorted square 0.017 s
#: against 0.025 s: the matrix is new every iteration, and GAMG's set-up costs more
#: than the iterations it saves. GAMG's Chebyshev smoothers also stop CG with an
#: indefinite preconditioner on these systems (the square's first step; with the
#: boundary fixed, even with the eigenvalue bound at 1.2 times its estimate).
#: ``PETSC_OPTIONS="-gn_pc_type gamg"`` still selects it (the rigid motions are then
#: its near-null space).
PRECONDITIONER = "jacobi"


class PetscLevenbergMarquardt(LevenbergMarquardt):
    """The damped Gauss-Newton direction on PETSc (module docstring).

    ``session`` the MPI session, ``problem`` the TrackingProblem (whole on every rank),
    ``objective`` the :class:`~preshape_cli.parallel.terms.ParallelObjective` (its terms on
    this rank's cells), ``metric`` the :class:`~preshape_cli.parallel.metric.PetscMetric`
    whose matrix A damps the step, ``layout`` the
    :class:`~preshape_cli.parallel.partition.Layout`, ``linear_rtol`` as serial (the
    preconditioner is :data:`PRECONDITIONER` whatever ``--solver``). Directions are
    reduced dof vectors (node-major free dofs), whole on every rank.
    """

    def __init__(self, session, problem, objective, metric, layout,
                 linear_rtol: float | None = None):
        self.use_terms(problem, objective, linear_rtol)
        self.session, self.PETSc = session, session.PETSc
        cells = self.density.cells  # this rank's tracked cells
        #: PETSc block rows (= columns) of the nodes of each of this rank's cells (m, k+1).
        self.cell_rows = layout.petsc_node[cells].astype(self.PETSc.IntType)
        self.cell_free = layout.petsc_node[cells] >= 0
        self.owned_nodes = layout.owned_nodes
        self.system = None
        self.ksp = cg_solver(self.PETSc, session.comm, PRECONDITIONER, warm=False,
                             prefix="gn_")
        self.ksp.setFromOptions()

    @staticmethod
    def kernel(term):
        """The rank's restricted term inside a :class:`PartitionedTerm` (the density term
        is itself the rank's)."""
        return term.term if isinstance(term, PartitionedTerm) else term

    def damped_matrix(self, local: np.ndarray, metric):
        """``P H P + lambda A`` (a distributed Mat, the metric's rows and pattern) from
        the rank's element matrices ``local`` (m, k+1, d, k+1, d) and the assembled
        metric, ``lambda = damping tr(PHP) / tr(A)`` with both traces global."""
        PETSc = self.PETSc
        a = metric.matrices[0]
        trace_h = self.session.sum(float(np.sum(np.einsum("maiai->ma", local)
                                                 * self.cell_free)))
        trace_a = self.session.sum(float(a.getDiagonal().array.sum()))
        damping = self.damping * trace_h / max(trace_a, 1e-300)
        if self.system is None:
            self.system = a.duplicate(copy=False)
        a.copy(self.system, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
        self.system.scale(damping)
        m, size = len(local), local.shape[1] * local.shape[2]
        self.system.setValuesBlockedRCV(self.cell_rows, self.cell_rows,
                                        local.reshape(m, size, size),
                                        addv=PETSc.InsertMode.ADD_VALUES)
        self.system.assemble()
        return self.system

    def direction(self, points: np.ndarray, rhs: np.ndarray, metric) -> np.ndarray:
        """The reduced step U of ``(P H P + lambda A) U = rhs`` at ``points`` (N, d), on
        every rank, with ``metric`` the assembled PetscMetric (A); keeps the predicted
        decrease's slope and curvature for :meth:`update`."""
        local = self.element_blocks(points)
        system = self.damped_matrix(local, metric)
        rtol, cap = self.forcing(float(np.linalg.norm(rhs)))
        ksp = self.ksp
        ksp.setOperators(system)
        if ksp.getPC().getType() == "gamg":
            coordinates = system.createVecRight()
            coordinates.setBlockSize(points.shape[1])
            coordinates.array[:] = (points[self.owned_nodes] / self.problem.length).ravel()
            system.setNearNullSpace(self.PETSc.NullSpace().createRigidBody(coordinates))
        ksp.setTolerances(rtol=rtol, atol=0.0,
                          max_it=cap or 10 * max(len(rhs), 1))
        metric.b.array[:] = rhs[metric.owned_reduced]
        ksp.solve(metric.b, metric.x)
        reason = ksp.getConvergedReason()
        self.cg_iterations = ksp.getIterationNumber()
        truncated = reason == self.PETSc.KSP.ConvergedReason.DIVERGED_MAX_IT and cap is not None
        if reason < 0 and not truncated:
            raise ConvergenceError(
                f"PETSc CG on the Gauss-Newton system did not converge (KSP reason"
                f" {reason} after {self.cg_iterations} iterations), try a larger"
                " --linear-rtol")
        u = metric.whole(metric.x)
        nodal = metric.extend(u)[self.density.cells]  # (m, k+1, d)
        flat = nodal.reshape(len(nodal), -1)
        m, size = len(local), flat.shape[1]
        curvature = self.session.sum(float(np.einsum(
            "mi,mij,mj->", flat, local.reshape(m, size, size), flat, optimize=True)))
        self.predicted = (float(rhs @ u), curvature)
        return u
