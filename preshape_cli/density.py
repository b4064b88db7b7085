"""Densities: the initial node density g and the target density f = s q.

Implements the paper's numerical section: ``g`` is the P1 function whose vertex value
is the mean of ``1/|C|(X0)`` over the vertex's cells, scaled to total mass 1; the
target is a positive function ``q`` normalised on the current mesh,
``f = (int g / int q) q`` (``Eq_ExternalForceNormed``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .errors import ExpressionError
from .expression import Expression
from .geometry import cell_volumes, quadrature_rule, row_blocks


def initial_density(points0: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Initial node density g (N,): mean of 1/|C|(X0) over each vertex's cells.

    Scaled so that ``int_M g = 1`` (exact for P1: ``sum_C |C| mean_a g_a``). Nodes
    outside the cells get 0.
    """
    n = len(points0)
    volumes = cell_volumes(points0, cells)
    k1 = cells.shape[1]
    sums = np.bincount(cells.ravel(), weights=np.repeat(1.0 / volumes, k1), minlength=n)
    counts = np.bincount(cells.ravel(), minlength=n)
    g = np.divide(sums, counts, out=np.zeros(n), where=counts > 0)
    mass = np.sum(volumes * g[cells].mean(axis=1))
    return g / mass


class Target(Protocol):
    """A positive target function q in space: values (n,) and gradients (n, d)."""

    description: str

    def value(self, x: np.ndarray) -> np.ndarray: ...

    def value_and_gradient(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class ExpressionTarget:
    """q from a parsed expression in x, y, z with its exact gradient."""

    expression: Expression

    @classmethod
    def parse(cls, source: str) -> ExpressionTarget:
        return cls(Expression.parse(source))

    @property
    def description(self) -> str:
        return self.expression.source

    def value(self, x: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self.expression.value(x), (len(x),))

    def value_and_gradient(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        value, gradient = self.expression.value_and_gradient(x)
        return np.broadcast_to(value, (len(x),)), gradient[:, : x.shape[1]]


UNIFORM = "1"


def check_target_values(q: np.ndarray, where: np.ndarray, what: str, description: str) -> None:
    """Raise ExpressionError unless every q is finite and > 0.

    ``where`` (n, d) are the points at which q (n,) was evaluated; ``what`` names
    them ("nodes", "quadrature points").
    """
    bad = ~(np.isfinite(q) & (q > 0))
    if not bad.any():
        return
    first = int(np.flatnonzero(bad)[0])
    point = ", ".join(f"{c:.6g}" for c in where[first])
    kind = "not finite" if not np.isfinite(q[first]) else f"{q[first]:.6g}"
    n_bad = int(bad.sum())
    raise ExpressionError(
        f"target {description!r} is not finite and positive at {n_bad} of {len(q)} {what}"
        f" (e.g. {kind} at ({point})), use a target that is > 0 on the whole mesh"
    )


def check_target_on_mesh(
    target: Target, points: np.ndarray, cells: np.ndarray
) -> None:
    """Check q (and its gradient) is finite and > 0 on every node and quadrature point."""
    used = np.unique(cells)
    nodes = points[used]
    q, dq = target.value_and_gradient(nodes)
    check_target_values(np.where(np.isfinite(dq).all(axis=1), q, np.nan), nodes, "nodes",
                        target.description)
    bary, _ = quadrature_rule(cells.shape[1] - 1)
    xq = (bary @ np.take(points, cells, axis=0)).reshape(-1, points.shape[1])
    q, dq = target.value_and_gradient(xq)
    check_target_values(np.where(np.isfinite(dq).all(axis=1), q, np.nan), xq,
                        "quadrature points", target.description)


class FieldTarget:
    """q from a nodal field of the input mesh: its P1 interpolant on X0 and gradient.

    The field lives on the input mesh (points0, cells); q(x) is evaluated by locating x
    in a cell of X0 (nearest centroids, then barycentric test) and interpolating.
    The gradient is that of the P1 interpolant, constant per cell.
    """

    def __init__(self, name: str, values: np.ndarray, points0: np.ndarray, cells: np.ndarray):
        from scipy.spatial import cKDTree

        self.description = f"field {name}"
        self.values = np.asarray(values, dtype=float)
        self.points0 = points0
        self.cells = cells
        self.tree = cKDTree(points0[cells].mean(axis=1))
        from .geometry import barycentric_gradients

        self.grad_lambda = barycentric_gradients(points0, cells)  # (M, k+1, d)
        self.cell_gradient = np.einsum("ma,mad->md", self.values[cells], self.grad_lambda)

    def _locate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cell index (n,) and barycentric coordinates (n, k+1) of points x (n, d), in
        blocks of points (each point holds 12 candidate cells while it is located)."""
        cell = np.empty(len(x), dtype=np.intp)
        lam = np.empty((len(x), self.cells.shape[1]))
        for block in row_blocks(len(x)):
            cell[block], lam[block] = self._locate_block(x[block])
        return cell, lam

    def _locate_block(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = min(12, len(self.cells))
        _, candidates = self.tree.query(x, k=k)
        candidates = candidates.reshape(len(x), k)
        corner0 = self.points0[self.cells[candidates, 0]]  # (n, k, d)
        lam_rest = np.einsum("nkad,nkd->nka", self.grad_lambda[candidates][:, :, 1:, :],
                             x[:, None, :] - corner0)
        lam = np.concatenate([1 - lam_rest.sum(axis=2, keepdims=True), lam_rest], axis=2)
        best = np.argmax(lam.min(axis=2), axis=1)  # most inside candidate
        rows = np.arange(len(x))
        return candidates[rows, best], lam[rows, best]

    def value(self, x: np.ndarray) -> np.ndarray:
        cell, lam = self._locate(x)
        return np.einsum("na,na->n", self.values[self.cells[cell]], lam)

    def value_and_gradient(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cell, lam = self._locate(x)
        value = np.einsum("na,na->n", self.values[self.cells[cell]], lam)
        return value, self.cell_gradient[cell]
