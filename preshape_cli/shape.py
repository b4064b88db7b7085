"""A scale-invariant cell-shape term: the mean ratio of triangles and tetrahedra.

For a cell C with edge vectors E (d, k) (column j = x_{j+1} - x_0) and the edge
vectors W (k, k) of the regular reference k-simplex with unit edges, the cell's
deformation from the ideal is ``F = E W^{-1}`` (d, k) and its shape measure is

    eta_C = |F|_F^2 / (k B),    B = det(G)^{1/k},   G = F^T F   (k, k).

For volume cells (k = d) ``B = det(F)^{2/k}``; for surface triangles in 3D (k = 2 < d)
``B = sqrt(det G)^{2/k}`` with the Gram determinant. By the AM-GM inequality on the
eigenvalues of G, eta_C >= 1 with equality exactly for a regular simplex; eta_C is
invariant under translation, rotation and scaling of the cell, and tends to infinity
as the cell degenerates (B -> 0), so it acts as a barrier against flat cells.

The functional (see :class:`MeanRatioShape` for the choice of weights) is

    J_shape(X) = sum_C w_C (eta_C(X) - 1),   w_C fixed at the input X0, sum_C w_C = 1,

and its exact derivative, from ``d|F|^2 = 2 F : dF`` and ``dB = (2/k) B P : dF`` with
``P = F G^{-1}`` (= F^{-T} for k = d, from ``d det F = det F tr(F^{-1} dF)``; from
``d det G = det G tr(G^{-1} dG)`` for surfaces), is

    d eta / dF = Q = 2 eta (F / |F|^2 - P / k)   (d, k),
    d eta / dE = Q W^{-T},   dF = dE W^{-1},

scattered to the nodes: ``d eta/dx_{j+1} = (Q W^{-T})[:, j]``, ``d eta/dx_0 = -sum_j``.
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import cell_volumes, edge_vectors, scatter_to_nodes

WEIGHTINGS = ("volume", "count")


def reference_edges(k: int) -> np.ndarray:
    """Edge vectors W (k, k) of the regular k-simplex with unit edges (columns), k = 2, 3.

    Vertices 0, e_1, (1/2, sqrt(3)/2[, 0]) and, for k = 3, (1/2, sqrt(3)/6, sqrt(2/3)).
    """
    if k == 2:
        return np.array([[1.0, 0.5], [0.0, math.sqrt(3.0) / 2.0]])
    if k == 3:
        return np.array([[1.0, 0.5, 0.5],
                         [0.0, math.sqrt(3.0) / 2.0, math.sqrt(3.0) / 6.0],
                         [0.0, 0.0, math.sqrt(2.0 / 3.0)]])
    raise ValueError(f"the mean ratio is defined for triangles and tetrahedra, not k = {k}")


class MeanRatioShape:
    """The mean-ratio shape functional ``J_shape = sum_C w_C (eta_C - 1)`` (module doc).

    Parameters
    ----------
    points0 : (N, d) the input mesh X0; fixes the weights and the cell orientation.
    cells : (M, k+1) triangles (d = 2, or surface triangles in d = 3) or tetrahedra
        (d = 3).
    weighting : ``"volume"`` (default), ``w_C = |C|(X0) / |Omega0|``; or ``"count"``,
        ``w_C = 1 / M``.

    Notes
    -----
    Weights are frozen at X0 so that the term is a fixed linear combination of the
    eta_C: its gradient is just the weighted eta gradients (no measure-change terms)
    and J_shape(c Q X + b) = J_shape(X) for any scale c, rotation Q and shift b, since
    each eta_C is invariant and the weights do not move. With ``"volume"`` the term is
    the quadrature of the integral ``1/|Omega0| int (eta - 1) dx`` on the input, the same
    kind of volume average as the density term: it is O(1) and independent of the mesh
    resolution, so a weight beta in ``J + beta J_shape`` does not need retuning when the
    mesh is refined. The power p = 1 (rather than ``sum eta^p / M``) suffices because
    eta_C already blows up as a cell degenerates. ``"count"`` treats every cell alike,
    which favours the small cells of an already graded input.

    For volume cells the sign of det F relative to the input is kept: a cell that is
    inverted or flat relative to X0 (det F <= 0 there) has eta_C = +inf, so ``value``
    is +inf and a line search rejects the step (the optimizer never accepts such
    iterates, where the gradient is not defined). Surface triangles have no sign; their
    eta_C is finite unless a triangle is degenerate.
    """

    def __init__(self, points0: np.ndarray, cells: np.ndarray, weighting: str = "volume"):
        if weighting not in WEIGHTINGS:
            raise ValueError(f"weighting must be one of {WEIGHTINGS}, not {weighting!r}")
        self.cells = np.asarray(cells)
        self.k = self.cells.shape[1] - 1
        self.d = points0.shape[1]
        if self.k > self.d or self.k not in (2, 3):
            raise ValueError(f"mean ratio needs triangles or tetrahedra in d >= k, got "
                             f"k = {self.k}, d = {self.d}")
        self.w_inv = np.linalg.inv(reference_edges(self.k))  # (k, k)
        if weighting == "volume":
            volumes0 = cell_volumes(points0, self.cells)
            self.weights = volumes0 / volumes0.sum()
        else:
            self.weights = np.full(len(self.cells), 1.0 / len(self.cells))
        self.volume = self.k == self.d
        if self.volume:
            self.sign0 = np.sign(np.linalg.det(self._jacobians(points0)))

    def _jacobians(self, points: np.ndarray) -> np.ndarray:
        """F = E W^{-1}, (M, d, k)."""
        return edge_vectors(points, self.cells) @ self.w_inv

    def _parts(self, points: np.ndarray):
        """F (M, d, k), |F|^2 (M,), B (M,) and the admissible mask (M,)."""
        f = self._jacobians(points)
        norm2 = np.einsum("mdk,mdk->m", f, f)
        if self.volume:
            det = self.sign0 * np.linalg.det(f)
            ok = det > 0
            b = np.where(ok, np.abs(det), 1.0) ** (2.0 / self.k)
        else:
            gram_det = np.linalg.det(np.einsum("mdi,mdj->mij", f, f))
            ok = gram_det > 0
            b = np.where(ok, gram_det, 1.0) ** (1.0 / self.k)
        return f, norm2, b, ok

    def eta(self, points: np.ndarray) -> np.ndarray:
        """Mean-ratio shape measure per cell, (M,): 1 regular, > 1 distorted, inf inverted."""
        _, norm2, b, ok = self._parts(points)
        return np.where(ok, norm2 / (self.k * b), np.inf)

    def value(self, points: np.ndarray) -> float:
        """J_shape(X) = sum_C w_C (eta_C - 1) for points (N, d); +inf if a cell is inverted."""
        eta = self.eta(points)
        if not np.isfinite(eta).all():
            return float("inf")
        return float(self.weights @ (eta - 1.0))

    def value_and_gradient(self, points: np.ndarray) -> tuple[float, np.ndarray]:
        """J_shape(X) and its exact nodal derivative (N, d), ``DJ[V] = sum_i grad_i . V_i``.

        Raises ValueError at an inverted or degenerate iterate (J = inf there).
        """
        f, norm2, b, ok = self._parts(points)
        if not ok.all():
            raise ValueError(f"mean ratio gradient at an iterate with {int((~ok).sum())}"
                             " inverted or degenerate cells")
        eta = norm2 / (self.k * b)
        if self.volume:
            p = np.swapaxes(np.linalg.inv(f), 1, 2)  # F^{-T}
        else:
            p = f @ np.linalg.inv(np.einsum("mdi,mdj->mij", f, f))  # F G^{-1}
        q = 2.0 * eta[:, None, None] * (f / norm2[:, None, None] - p / self.k)  # (M, d, k)
        d_edges = (self.weights[:, None, None] * q) @ self.w_inv.T  # (M, d, k)
        local = np.concatenate([-d_edges.sum(axis=2, keepdims=True), d_edges], axis=2)
        gradient = scatter_to_nodes(self.cells, np.swapaxes(local, 1, 2), len(points))
        return float(self.weights @ (eta - 1.0)), gradient
