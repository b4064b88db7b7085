"""The metric system on PETSc: a distributed AIJ matrix and KSP CG + GAMG.

:class:`PetscMetric` has the interface of :class:`~preshape_cli.metric.solvers.MetricSystem`
(``assemble``, ``restrict``, ``extend``, ``solve``, ``norm``) on the same reduced dof
vectors (node-major free dofs, whole on every rank), so the descent cannot tell them
apart. Each rank computes the element matrices of its own metric cells with the serial
kernels (:func:`~preshape_cli.metric.assembly.element_stiffness`, ``element_mass``), a block
of :data:`~preshape_cli.geometry.simplices.CHUNK` cells at a time, and adds them into the
distributed matrix through a blocked local-to-global map of the nodes of those cells
(fixed nodes map to -1, which PETSc drops); PETSc sums the rows shared between ranks.
No pattern is kept on the Python side, and the element matrices of all the rank's
cells never exist at once.
"""

from __future__ import annotations

import numpy as np

from preshape_cli.errors import ConvergenceError, OptionError
from preshape_cli.geometry.simplices import barycentric_gradients, cell_volumes, row_blocks
from preshape_cli.metric.assembly import element_mass, element_stiffness
from preshape_cli.metric.solvers import AMG_RTOL, CG_RTOL

#: KSP iteration caps: GAMG-preconditioned CG converges in tens of iterations; Jacobi
#: CG gets 10 n as the serial one.
GAMG_MAX_IT = 1000


def node_graph_counts(cells: np.ndarray, petsc_node: np.ndarray, node_start: int,
                      n_owned: int) -> tuple[np.ndarray, np.ndarray]:
    """Block preallocation of this rank's rows: for each owned free node (PETSc order),
    the free nodes sharing a cell with it that this rank owns and that it does not,
    ``(diagonal (n_owned,), off_diagonal (n_owned,))``. ``cells`` (M, k+1) are all the
    metric cells (each rank holds them all)."""
    local = petsc_node[cells] - node_start  # owned free nodes in [0, n_owned)
    touching = ((local >= 0) & (local < n_owned)).any(axis=1)
    nodes = petsc_node[cells[touching]]
    k1 = cells.shape[1]
    rows = np.repeat(nodes, k1, axis=1).ravel()
    cols = np.tile(nodes, (1, k1)).ravel()
    keep = (rows >= node_start) & (rows < node_start + n_owned) & (cols >= 0)
    pairs = np.unique((rows[keep] - node_start) * (petsc_node.max() + 1) + cols[keep])
    row, col = pairs // (petsc_node.max() + 1), pairs % (petsc_node.max() + 1)
    inside = (col >= node_start) & (col < node_start + n_owned)
    return (np.bincount(row[inside], minlength=n_owned),
            np.bincount(row[~inside], minlength=n_owned))


def element_matrices(points: np.ndarray, cells: np.ndarray, mu: np.ndarray,
                     alpha_le: float, alpha_l2: float, mass_weight: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The element matrices of the metric ``alpha_LE K_mu + alpha_L2 M`` and of the mass
    ``M`` on ``cells`` (m, k1) at ``points`` (local nodes, d), each (m, k1 d, k1 d) with
    rows and columns node-major (node a, component i at a d + i), as PETSc's blocked
    insertion takes them; the serial assembler's entries (``MetricAssembler.assemble``,
    ``mass_weight`` (m,) or None as there)."""
    volumes = cell_volumes(points, cells)
    k1, d = cells.shape[1], points.shape[1]
    mass = element_mass(volumes, k1, d)
    metric_mass = mass if mass_weight is None else element_mass(volumes * mass_weight, k1, d)
    metric = alpha_le * element_stiffness(barycentric_gradients(points, cells), volumes,
                                          mu) + alpha_l2 * metric_mass
    m, size = len(cells), cells.shape[1] * points.shape[1]
    # (d, d, m, k1, k1) [i, j, m, a, b] -> (m, a, i, b, j)
    return tuple(np.ascontiguousarray(blocks.transpose(2, 3, 0, 4, 1)).reshape(m, size, size)
                 for blocks in (metric, mass))


def cg_solver(PETSc, comm, preconditioner: str, warm: bool, prefix: str | None = None):
    """A KSP CG on ``comm`` with PC ``preconditioner`` (``jacobi``, ``gamg``) that
    measures the unpreconditioned residual norm (as scipy's CG and pyamg do), from the
    given guess (``warm``) or from 0, options prefix ``prefix``; the caller sets the
    operator and tolerances, then ``setFromOptions``."""
    ksp = PETSc.KSP().create(comm=comm)
    if prefix is not None:
        ksp.setOptionsPrefix(prefix)
    ksp.setType("cg")
    ksp.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
    ksp.getPC().setType(preconditioner)
    ksp.setInitialGuessNonzero(warm)
    return ksp


class PetscMetric:
    """``(alpha_LE K_mu + alpha_L2 M) U = b`` on the free dofs, distributed over the ranks.

    ``session`` the MPI session, ``problem`` the TrackingProblem, ``layout`` the
    :class:`~preshape_cli.parallel.partition.Layout`; ``solver`` ``auto``/``amg`` (CG +
    GAMG) or ``cg`` (CG + Jacobi); ``rtol`` the relative residual (None: the serial
    default of that solver).
    """

    def __init__(self, session, problem, layout, solver: str = "auto",
                 rtol: float | None = None):
        if solver == "direct":
            raise OptionError("--backend petsc solves the metric iteratively: use --solver"
                              " auto, amg or cg (and --linear-rtol for a tight tolerance)")
        PETSc = self.PETSc = session.PETSc
        self.session, self.layout = session, layout
        n, d = problem.points0.shape
        self.n_points, self.dim = n, d
        self.free_dofs = np.flatnonzero(np.repeat(~problem.fixed, d))
        # Serial reduced dof j <-> PETSc dof: the free nodes in node order, d dofs each.
        free_nodes = np.flatnonzero(~problem.fixed)
        self.to_petsc = (layout.petsc_node[free_nodes][:, None] * d + np.arange(d)).ravel()
        owned = (layout.petsc_node[layout.owned_nodes][:, None] * d + np.arange(d)).ravel()
        self.owned_reduced = np.argsort(self.to_petsc)[owned]  # reduced dofs of own rows
        cells = problem.metric_cells[layout.metric_rows]
        self.local_nodes, local_cells = np.unique(cells, return_inverse=True)
        self.local_cells = local_cells.reshape(cells.shape).astype(PETSc.IntType)
        self.lgmap = PETSc.LGMap().create(
            layout.petsc_node[self.local_nodes].astype(PETSc.IntType), bsize=d,
            comm=session.comm)
        n_owned = len(layout.owned_nodes)
        diagonal, off = node_graph_counts(problem.metric_cells, layout.petsc_node,
                                          layout.node_start, n_owned)
        sizes = ((n_owned * d, layout.n_free * d), (n_owned * d, layout.n_free * d))
        self.matrices = []
        for _ in range(2):  # the metric and the mass matrix
            matrix = PETSc.Mat().createAIJ(sizes, bsize=d, comm=session.comm,
                                           nnz=(np.repeat(d * diagonal, d).astype(PETSc.IntType),
                                                np.repeat(d * off, d).astype(PETSc.IntType)))
            matrix.setLGMap(self.lgmap, self.lgmap)
            self.matrices.append(matrix)
        self.ksp = self._ksp(solver, rtol)
        self.x, self.b = self.matrices[0].createVecs()
        self.y = self.x.duplicate()
        self.gather, self.full = PETSc.Scatter.toAll(self.x)

    def _ksp(self, solver: str, rtol: float | None):
        """CG with GAMG (``auto``, ``amg``) or Jacobi (``cg``) on the metric matrix,
        to ``rtol`` in the unpreconditioned residual norm, warm-started."""
        jacobi = solver == "cg"
        ksp = cg_solver(self.PETSc, self.session.comm, "jacobi" if jacobi else "gamg",
                        warm=True)
        ksp.setOperators(self.matrices[0])
        default = CG_RTOL if jacobi else AMG_RTOL
        ksp.setTolerances(rtol=default if rtol is None else rtol, atol=0.0,
                          max_it=10 * max(self.layout.n_free * self.dim, 1) if jacobi
                          else GAMG_MAX_IT)
        ksp.setFromOptions()
        return ksp

    def assemble(self, points: np.ndarray, mu: np.ndarray, alpha_le: float,
                 alpha_l2: float, mass_weight: np.ndarray | None = None) -> None:
        """Assemble the metric and mass matrices at ``points`` (N, d) from this rank's
        cells and set the rigid motions at ``points`` as GAMG's near-null space.
        ``mu`` and ``mass_weight`` (all metric cells) are taken on this rank's cells."""
        PETSc = self.PETSc
        local_points = points[self.local_nodes]
        rows = self.layout.metric_rows
        mu = mu[rows]
        mass_weight = None if mass_weight is None else mass_weight[rows]
        for target in self.matrices:
            target.zeroEntries()
        for block in row_blocks(len(self.local_cells)):
            cells = self.local_cells[block]
            for target, values in zip(self.matrices, element_matrices(
                    local_points, cells, mu[block], alpha_le, alpha_l2,
                    None if mass_weight is None else mass_weight[block])):
                target.setValuesBlockedLocalRCV(cells, cells, values,
                                                addv=PETSc.InsertMode.ADD_VALUES)
        for target in self.matrices:
            target.assemble()
        coordinates = self.matrices[0].createVecRight()
        coordinates.setBlockSize(self.dim)
        coordinates.array[:] = points[self.layout.owned_nodes].ravel()
        self.matrices[0].setNearNullSpace(PETSc.NullSpace().createRigidBody(coordinates))
        self.ksp.setOperators(self.matrices[0])
        self.ksp.setUp()

    def restrict(self, nodal: np.ndarray) -> np.ndarray:
        """Nodal vectors (N, d) -> reduced dof vector (n_free,)."""
        return nodal.reshape(-1)[self.free_dofs]

    def extend(self, reduced: np.ndarray) -> np.ndarray:
        """Reduced dof vector -> nodal vectors (N, d), zero on fixed nodes."""
        full = np.zeros(self.n_points * self.dim)
        full[self.free_dofs] = reduced
        return full.reshape(self.n_points, self.dim)

    def whole(self, vector) -> np.ndarray:
        """The distributed ``vector`` as a reduced dof vector on every rank."""
        self.gather.scatter(vector, self.full, addv=self.PETSc.InsertMode.INSERT_VALUES,
                            mode=self.PETSc.ScatterMode.FORWARD)
        return self.full.array[self.to_petsc].copy()

    def solve(self, rhs: np.ndarray, guess: np.ndarray | None = None) -> np.ndarray:
        """U (reduced dofs, on every rank) for a reduced right-hand side; 0 for a zero
        one. Raises ConvergenceError when KSP diverges or hits its cap."""
        if not rhs.any():
            return np.zeros_like(rhs)
        self.b.array[:] = rhs[self.owned_reduced]
        self.x.array[:] = 0.0 if guess is None else guess[self.owned_reduced]
        self.ksp.solve(self.b, self.x)
        reason = self.ksp.getConvergedReason()
        if reason < 0:
            raise ConvergenceError(
                f"PETSc CG did not converge (KSP reason {reason} after"
                f" {self.ksp.getIterationNumber()} iterations), try a larger --linear-rtol")
        return self.whole(self.x)

    def norm(self, reduced: np.ndarray) -> float:
        """||U||_L2 = sqrt(U^T M U), the same on every rank."""
        self.x.array[:] = reduced[self.owned_reduced]
        self.matrices[1].mult(self.x, self.y)
        local = float(self.x.array @ self.y.array)
        return float(max(self.session.sum(local), 0.0)) ** 0.5

    @property
    def iterations(self) -> int:
        """KSP iterations of the last solve."""
        return self.ksp.getIterationNumber()
