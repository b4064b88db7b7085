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

from .geometry import barycentric_gradients, cell_volumes


def element_stiffness(grad_lambda: np.ndarray, volumes: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Element matrices of ``int mu eps(U):eps(V)``, (M, (k+1)d, (k+1)d).

    For basis functions ``phi_a e_i`` and ``phi_b e_j`` the entry is
    ``|C| mu 1/2 (delta_ij grad phi_a . grad phi_b + d_j phi_a d_i phi_b)``.
    """
    m, k1, d = grad_lambda.shape
    dots = np.einsum("mai,mbi->mab", grad_lambda, grad_lambda)
    term = np.einsum("mab,ij->maibj", dots, np.eye(d))
    term += np.einsum("maj,mbi->maibj", grad_lambda, grad_lambda)
    return (0.5 * volumes * mu)[:, None, None] * term.reshape(m, k1 * d, k1 * d)


def element_mass(volumes: np.ndarray, k1: int, d: int) -> np.ndarray:
    """Element matrices of the vector P1 mass ``int U.V``, (M, k1 d, k1 d)."""
    scalar = (np.ones((k1, k1)) + np.eye(k1)) / (k1 * (k1 + 1))
    local = np.kron(scalar, np.eye(d))
    return volumes[:, None, None] * local[None, :, :]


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
        k1 = cells.shape[1]
        dofs = (cells[:, :, None] * dim + np.arange(dim)).reshape(len(cells), k1 * dim)
        free_dofs = np.repeat(~fixed, dim)
        self.free_dofs = np.flatnonzero(free_dofs)
        reduced = np.full(n_points * dim, -1)
        reduced[self.free_dofs] = np.arange(len(self.free_dofs))
        rows = np.repeat(reduced[dofs], k1 * dim, axis=1).ravel()
        cols = np.tile(reduced[dofs], (1, k1 * dim)).ravel()
        self.keep = (rows >= 0) & (cols >= 0)
        n = len(self.free_dofs)
        keys = rows[self.keep].astype(np.int64) * n + cols[self.keep]
        unique, self.slot = np.unique(keys, return_inverse=True)
        self.indices = (unique % n).astype(np.int32)
        self.indptr = np.searchsorted(unique // n, np.arange(n + 1)).astype(np.int32)
        self.shape = (n, n)

    def _scatter(self, local: np.ndarray) -> sp.csr_matrix:
        data = np.bincount(self.slot, weights=local.reshape(-1)[self.keep],
                           minlength=len(self.indices))
        return sp.csr_matrix((data, self.indices, self.indptr), shape=self.shape)

    def assemble(
        self, points: np.ndarray, mu: np.ndarray, alpha_le: float, alpha_l2: float
    ) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """The reduced metric matrix A and mass matrix M on ``points`` (N, d).

        ``mu`` is the Lamé parameter per cell (M,).
        """
        volumes = cell_volumes(points, self.cells)
        grad_lambda = barycentric_gradients(points, self.cells)
        k1 = self.cells.shape[1]
        mass_local = element_mass(volumes, k1, self.dim)
        local = alpha_le * element_stiffness(grad_lambda, volumes, mu) + alpha_l2 * mass_local
        return self._scatter(local), self._scatter(mass_local)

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
