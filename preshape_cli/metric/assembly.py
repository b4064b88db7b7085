"""Vectorised P1 assembly of the gradient metric (``Eq_LinElasMetric``).

The metric is ``a(U, V) = alpha_LE int mu eps(U):eps(V) + alpha_L2 int U.V`` on the
hold-all cells, with U = 0 on the fixed nodes. The sparsity pattern of the reduced
system (free degrees of freedom only) is computed once; each iteration scatters the
element matrices into the fixed CSR data array (no COO -> CSR rebuild).

Degrees of freedom are node-major: dof = node * d + component.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from preshape_cli.geometry.simplices import barycentric_gradients, cell_volumes


def element_stiffness(grad_lambda: np.ndarray, volumes: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Element matrices of ``int mu eps(U):eps(V)`` by displacement component,
    (d, d, M, k+1, k+1): block [i, j] couples component i of the test function with
    component j of the trial function.

    For basis functions ``phi_a e_i`` and ``phi_b e_j`` the entry is
    ``|C| mu 1/2 (delta_ij grad phi_a . grad phi_b + d_j phi_a d_i phi_b)``.
    """
    m, k1, d = grad_lambda.shape
    scale = (0.5 * volumes * mu)[:, None, None]
    dots = scale * np.einsum("mai,mbi->mab", grad_lambda, grad_lambda)
    blocks = np.empty((d, d, m, k1, k1))
    for i in range(d):
        for j in range(d):
            blocks[i, j] = scale * grad_lambda[:, :, j, None] * grad_lambda[:, None, :, i]
            if i == j:
                blocks[i, j] += dots
    return blocks


#: A metric cell whose measure is at most this times its longest edge^k is flat: it adds
#: no stiffness (``MetricAssembler.assemble``). The input check refuses such cells
#: (1e-8, :func:`~preshape_cli.problem.checks.check_input_cells`); only a mesh to repair has them.
FLAT = 1e-10


def element_mass(volumes: np.ndarray, k1: int, d: int) -> np.ndarray:
    """Element matrices of the vector P1 mass ``int U.V`` by component, (d, d, M, k1, k1):
    ``|C| (1 + delta_ab) / (k1 (k1 + 1))`` on the diagonal blocks, zero off them."""
    scalar = (np.ones((k1, k1)) + np.eye(k1)) / (k1 * (k1 + 1))
    blocks = np.zeros((d, d, len(volumes), k1, k1))
    for i in range(d):
        blocks[i, i] = volumes[:, None, None] * scalar
    return blocks


class MetricAssembler:
    """Assembles the reduced metric ``alpha_LE K_mu + alpha_L2 M`` on a fixed pattern.

    Parameters
    ----------
    cells : (M, k+1) hold-all cells.
    n_points : number of nodes N.
    dim : ambient dimension d.
    fixed : (N,) bool, nodes whose displacement is zero.
    """

    def __init__(self, cells: np.ndarray, n_points: int, dim: int, fixed: np.ndarray):
        self.cells = cells
        self.dim = dim
        d, k1 = dim, cells.shape[1]
        self.free_dofs = np.flatnonzero(np.repeat(~fixed, d))
        # The pattern is built on node pairs and every node pair is a full d x d block:
        # d^2 times fewer keys to sort than dof pairs (1e6 tetrahedra: 1.6e7, not 1.4e8).
        reduced = np.full(n_points, -1, dtype=np.int64)
        reduced[~fixed] = np.arange(int(np.count_nonzero(~fixed)))
        cell_nodes = reduced[cells]  # (M, k1)
        rows = np.repeat(cell_nodes, k1, axis=1).ravel()  # pair (alpha, beta) at alpha*k1+beta
        cols = np.tile(cell_nodes, (1, k1)).ravel()
        keep = (rows >= 0) & (cols >= 0)
        n_nodes = int(reduced.max(initial=-1)) + 1
        unique, pair_slot = np.unique(rows[keep] * n_nodes + cols[keep], return_inverse=True)
        del rows, cols
        self.n_pairs = len(unique)
        # Entries touching a fixed node go to one extra slot, dropped after summing.
        self.pair_slot = np.full(len(keep), self.n_pairs,
                                 dtype=np.int32 if self.n_pairs < 2**31 - 1 else np.int64)
        self.pair_slot[keep] = pair_slot
        pair_row, pair_col = unique // n_nodes, unique % n_nodes
        # The slot of pair (j, i) for each pair (i, j): the pattern is symmetric.
        self.pair_transpose = np.searchsorted(unique, pair_col * n_nodes + pair_row)
        node_indptr = np.searchsorted(pair_row, np.arange(n_nodes + 1))
        row_length = np.diff(node_indptr)
        # Dof row i*d + a holds, for each node pair (i, j) in order, columns j*d + b:
        # entry (i, a; j, b) sits at d^2 ptr[i] + a d len[i] + position(j in row i) d + b.
        position = np.arange(self.n_pairs) - node_indptr[pair_row]
        self.pair_start = d * d * node_indptr[pair_row] + d * position  # (pairs,)
        self.pair_stride = d * row_length[pair_row]  # offset of component a: a * stride
        self.indptr = np.append(
            (d * d * node_indptr[:-1, None] + np.arange(d) * (d * row_length)[:, None]).ravel(),
            d * d * self.n_pairs).astype(np.int32)
        self.indices = np.empty(d * d * self.n_pairs, dtype=np.int32)
        for a in range(d):
            for b in range(d):
                self.indices[self.pair_start + a * self.pair_stride + b] = pair_col * d + b
        n = len(self.free_dofs)
        self.shape = (n, n)

    def scatter(self, blocks: np.ndarray) -> sp.csr_matrix:
        """CSR matrix of symmetric element matrices by component (d, d, M, k1, k1)
        (``blocks[a, b, m, i, j] = blocks[b, a, m, j, i]``) summed on the fixed pattern.
        Component (b, a) of node pair (i, j) is component (a, b) of pair (j, i), so only
        the components a <= b are summed."""
        d = self.dim
        data = np.empty(len(self.indices))
        for a in range(d):
            for b in range(a, d):
                sums = np.bincount(self.pair_slot, weights=blocks[a, b].reshape(-1),
                                   minlength=self.n_pairs + 1)[:-1]
                data[self.pair_start + a * self.pair_stride + b] = sums
                if b != a:
                    data[self.pair_start + b * self.pair_stride + a] = sums[self.pair_transpose]
        return sp.csr_matrix((data, self.indices, self.indptr), shape=self.shape)

    def assemble(
        self, points: np.ndarray, mu: np.ndarray, alpha_le: float, alpha_l2: float,
        mass_weight: np.ndarray | None = None
    ) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """The reduced metric matrix A and mass matrix M on ``points`` (N, d).

        ``mu`` is the Lamé parameter per cell (M,), ``mass_weight`` (M,) or None a
        factor of each cell's mass in A (the graded metric; M itself is unweighted).
        """
        volumes = cell_volumes(points, self.cells)
        grad_lambda = barycentric_gradients(points, self.cells)
        k1 = self.cells.shape[1]
        mass_local = element_mass(volumes, k1, self.dim)
        metric_mass = (mass_local if mass_weight is None
                       else element_mass(volumes * mass_weight, k1, self.dim))
        local = alpha_le * element_stiffness(grad_lambda, volumes, mu) + alpha_l2 * metric_mass
        # A cell of (nearly) zero measure (a mesh to repair: collinear vertices) has an
        # (almost) infinite stiffness across itself, which would freeze its nodes: it adds
        # none, its nodes are held by their other cells.
        corners = np.take(points, self.cells, axis=0)
        longest = np.max([np.linalg.norm(corners[:, i] - corners[:, j], axis=1)
                          for i in range(k1) for j in range(i)], axis=0)
        flat = ~(volumes > FLAT * longest ** (k1 - 1))
        flat |= ~np.isfinite(local).all(axis=(0, 1, 3, 4))  # local: (d, d, M, k1, k1)
        if flat.any():
            local[:, :, flat] = 0.0
        matrix = self.scatter(local)
        if flat.any():  # a free node of flat cells only: decoupled, U = rhs / mean diagonal
            diagonal = matrix.diagonal()
            alone = diagonal <= 0.0
            if alone.any():
                matrix = matrix + sp.diags(np.where(alone, diagonal[~alone].mean(), 0.0))
        return matrix, self.scatter(mass_local)

    def restrict(self, nodal: np.ndarray) -> np.ndarray:
        """Nodal vectors (N, d) -> reduced dof vector (n_free,)."""
        return nodal.reshape(-1)[self.free_dofs]

    def extend(self, reduced: np.ndarray, n_points: int) -> np.ndarray:
        """Reduced dof vector -> nodal vectors (N, d), zero on fixed nodes."""
        full = np.zeros(n_points * self.dim)
        full[self.free_dofs] = reduced
        return full.reshape(n_points, self.dim)


def laplace_matrix(points: np.ndarray, cells: np.ndarray) -> sp.csr_matrix:
    """Scalar P1 stiffness ``int grad u . grad v`` on the cells, (N, N) CSR."""
    volumes = cell_volumes(points, cells)
    grad_lambda = barycentric_gradients(points, cells)
    local = volumes[:, None, None] * np.einsum("mai,mbi->mab", grad_lambda, grad_lambda)
    k1 = cells.shape[1]
    rows = np.repeat(cells, k1, axis=1).ravel()
    cols = np.tile(cells, (1, k1)).ravel()
    n = len(points)
    return sp.csr_matrix((local.ravel(), (rows, cols)), shape=(n, n))
