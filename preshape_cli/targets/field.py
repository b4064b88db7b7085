"""Targets from data: the P1 interpolant of a point or cell field (of the mesh or of a
background mesh) and a Python callable.
"""

from __future__ import annotations

import numpy as np

from preshape_cli.errors import MeshError
from preshape_cli.geometry.simplices import barycentric_gradients, row_blocks
from preshape_cli.targets.density import facet_neighbours, smallest_column


class P1Interpolant:
    """Nodal fields on a simplex mesh, evaluated at any points as P1 interpolants.

    ``points`` (N, d), ``cells`` (M, k+1), ``values`` (N,) or (N, F). At a point x in
    cell C with barycentric coordinates lambda (k+1,), the fields are
    ``v(x) = sum_a lambda_a(x) v_{C_a}`` (F,) and their gradients, constant per cell,
    ``grad v = sum_a v_{C_a} grad lambda_a`` (F, d): the exact derivative of v at x
    inside C. For cells of lower dimension than the space (k < d, surfaces) lambda is
    that of x's projection onto the cell's affine hull and the gradients are tangential.

    Location (:meth:`locate`): from a start cell per point (the cell found for the same
    ``key`` the last time, else the cell with the nearest centroid to it or to a point
    shortly before it, :meth:`_starts`), walk to the
    neighbour across the facet with the most negative barycentric coordinate until the
    point is inside (a few steps when points moved a little; vectorised over all
    points). Points that leave the mesh through a boundary facet, or that are still
    outside after ``WALK_STEPS`` steps, are searched among the ``CANDIDATES`` cells with
    the nearest centroids (k-d tree), taking the one the point is least outside of, and
    walk on from there if it does not contain them. Points outside the mesh thus get the
    P1 extrapolation of a nearby cell (the best candidate).
    """

    #: Walk steps per evaluation before the search takes over.
    WALK_STEPS = 8
    #: Cells (nearest centroids) the search tries per point.
    CANDIDATES = 12
    #: Points per nearest-centroid query of the walks' starts (:meth:`_starts`).
    STRIDE = 8
    #: A point is inside a cell when its smallest barycentric coordinate is >= -INSIDE.
    INSIDE = 1e-10

    def __init__(self, points: np.ndarray, cells: np.ndarray, values: np.ndarray):
        from scipy.spatial import cKDTree

        values = np.asarray(values, dtype=float)
        self.values = values[:, None] if values.ndim == 1 else values  # (N, F)
        self.cells = np.asarray(cells)
        corners = points[self.cells]
        self.centroid = corners.mean(axis=1)  # (M, d)
        spoke = corners - self.centroid[:, None]
        #: Squared largest distance from each centroid to a corner (M,).
        self.radius2 = np.einsum("mad,mad->ma", spoke, spoke).max(axis=1)
        try:
            # (M, k+1, d), contiguous: np.take of rows of a strided array is 4x slower
            self.grad_lambda = np.ascontiguousarray(barycentric_gradients(points, self.cells))
        except np.linalg.LinAlgError as error:  # a damaged mesh (found by fuzzing)
            raise MeshError("a field in space (the target's g or h, --target-field,"
                            " --target-mesh) needs cells of nonzero measure: the mesh has"
                            " degenerate cells") from error
        self.corner_values = self.values[self.cells]  # (M, k+1, F)
        self.cell_gradient = np.ascontiguousarray(np.einsum(
            "maf,mad->mfd", self.corner_values, self.grad_lambda))  # (M, F, d)
        self.neighbours = facet_neighbours(self.cells)
        self.tree = cKDTree(self.centroid)
        self._previous: dict = {}

    def barycentric(self, x: np.ndarray, cell: np.ndarray) -> np.ndarray:
        """Barycentric coordinates (n, k+1) of points x (n, d) in cells ``cell`` (n,):
        ``lambda_a = 1/(k+1) + grad lambda_a . (x - centroid)``."""
        lam = np.einsum("nad,nd->na", np.take(self.grad_lambda, cell, axis=0),
                        x - np.take(self.centroid, cell, axis=0))
        lam += 1.0 / self.cells.shape[1]
        return lam

    def _starts(self, x: np.ndarray) -> np.ndarray:
        """Start cells (n,) of the walks of points x (n, d): the cell with the nearest
        centroid to every ``STRIDE``-th point, for it and the points after it that lie
        within that cell's radius of it (callers give points in runs, a cell's
        quadrature points: one k-d tree query a run), its own nearest for any other."""
        every = np.arange(0, len(x), self.STRIDE)
        found = self.tree.query(x[every], k=1)[1].reshape(len(every))
        first = np.repeat(every, self.STRIDE)[:len(x)]
        start = np.repeat(found, self.STRIDE)[:len(x)]
        offset = x - x[first]
        far = np.flatnonzero(np.einsum("nd,nd->n", offset, offset) > self.radius2[start])
        if len(far):
            start[far] = self.tree.query(x[far], k=1)[1].reshape(len(far))
        return start

    def _walk(self, x: np.ndarray, start: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cells (n,), barycentric coordinates (n, k+1) and a mask (n,) of the points
        the walk from ``start`` did not bring inside a cell."""
        cell = np.array(start, dtype=np.intp)
        lam = self.barycentric(x, cell)
        lost = np.zeros(len(x), dtype=bool)
        todo = np.flatnonzero(smallest_column(lam) < -self.INSIDE)
        coordinates = lam[todo]
        for _ in range(self.WALK_STEPS):
            if not len(todo):
                break
            step = self.neighbours[cell[todo], coordinates.argmin(axis=1)]
            leaves = step < 0
            lost[todo[leaves]] = True
            todo, step = todo[~leaves], step[~leaves]
            cell[todo] = step
            coordinates = self.barycentric(x[todo], step)
            inside = smallest_column(coordinates) >= -self.INSIDE
            lam[todo[inside]] = coordinates[inside]
            todo, coordinates = todo[~inside], coordinates[~inside]
        lost[todo] = True
        return cell, lam, lost

    def _search(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cell (n,) and barycentric coordinates (n, k+1) of points x (n, d) by the k-d
        tree: among the nearest-centroid candidates, the cell whose smallest coordinate
        is largest (containing x if any does)."""
        cell = np.empty(len(x), dtype=np.intp)
        lam = np.empty((len(x), self.cells.shape[1]))
        k = min(self.CANDIDATES, len(self.cells))
        for block in row_blocks(len(x)):
            _, candidates = self.tree.query(x[block], k=k)
            candidates = candidates.reshape(-1, k)
            n = len(candidates)
            coordinates = self.barycentric(np.repeat(x[block], k, axis=0),
                                           candidates.ravel()).reshape(n, k, -1)
            best = np.argmax(coordinates.min(axis=2), axis=1)
            rows = np.arange(n)
            cell[block], lam[block] = candidates[rows, best], coordinates[rows, best]
        return cell, lam

    def locate(self, x: np.ndarray, key=None) -> tuple[np.ndarray, np.ndarray]:
        """Cell (n,) and barycentric coordinates (n, k+1) of points x (n, d).

        With a ``key`` the walk starts from the cells found for that key the last time
        (when there were as many points), and the cells found are kept for the next; a
        call at the very points of the last one for that key (the value, then the
        gradient, at one iterate) reuses its result."""
        previous = self._previous.get(key) if key is not None else None
        if previous is not None and previous[0].shape == x.shape:
            last_x, last_cell, last_lam = previous
            if np.array_equal(last_x, x):
                return last_cell, last_lam
            start = last_cell
        else:
            start = self._starts(x)
        cell, lam, lost = self._walk(x, start)
        if lost.any():
            cell[lost], lam[lost] = self._search(x[lost])
            outside = np.flatnonzero(lost)[smallest_column(lam[lost]) < -self.INSIDE]
            if len(outside):  # no candidate contains them: walk on from the best one
                again, found, still = self._walk(x[outside], cell[outside])
                inside = outside[~still]
                cell[inside], lam[inside] = again[~still], found[~still]
        if key is not None:
            self._previous[key] = (x.copy(), cell, lam)
        return cell, lam

    def evaluate(self, x: np.ndarray, key=None, gradient: bool = False
                 ) -> tuple[np.ndarray, np.ndarray | None]:
        """Field values (n, F) at points x (n, d) and, with ``gradient``, their
        gradients (n, F, d) (else None)."""
        cell, lam = self.locate(x, key)
        values = np.einsum("na,naf->nf", lam, np.take(self.corner_values, cell, axis=0))
        return values, (np.take(self.cell_gradient, cell, axis=0) if gradient else None)


class FieldTarget:
    """q from a nodal field on a mesh: its P1 interpolant and that interpolant's gradient.

    The field lives on the mesh (points0 (N, d), cells (M, k+1)): the input mesh X0 for
    ``--target-field``, or a background mesh (``--target-mesh``); q(x) is evaluated by
    locating x in a cell of that mesh (:class:`P1Interpolant`) and interpolating. The
    gradient is that of the P1 interpolant, constant per cell.
    """

    def __init__(self, name: str, values: np.ndarray, points0: np.ndarray, cells: np.ndarray,
                 description: str | None = None):
        self.description = description or f"field {name}"
        self.values = np.asarray(values, dtype=float)
        self.field = P1Interpolant(points0, cells, self.values)

    def value(self, x: np.ndarray, key=None) -> np.ndarray:
        return self.field.evaluate(x, key)[0][:, 0]

    def value_and_gradient(self, x: np.ndarray, key=None) -> tuple[np.ndarray, np.ndarray]:
        values, gradients = self.field.evaluate(x, key, gradient=True)
        return values[:, 0], gradients[:, 0]


class CallableTarget:
    """q from Python: ``function(x, y, z)`` -> q on arrays (n,), with the gradient from
    ``gradient(x, y, z)`` -> (dq/dx, dq/dy, dq/dz) when given, else by central finite
    differences with step ``1e-6 * scale`` (error O(step^2) times q's third derivative:
    ``optimize`` warns once that the derivative is then approximate)."""

    def __init__(self, function, gradient=None, scale: float = 1.0):
        self.function, self.gradient = function, gradient
        self.step = 1e-6 * scale
        self.description = getattr(function, "__name__", "callable")

    def _call(self, function, x: np.ndarray):
        z = x[:, 2] if x.shape[1] == 3 else np.zeros(len(x))
        return function(x[:, 0], x[:, 1], z)

    def value(self, x: np.ndarray, key=None) -> np.ndarray:
        return np.broadcast_to(np.asarray(self._call(self.function, x), dtype=float),
                               (len(x),))

    def value_and_gradient(self, x: np.ndarray, key=None) -> tuple[np.ndarray, np.ndarray]:
        d = x.shape[1]
        if self.gradient is not None:
            parts = self._call(self.gradient, x)
            gradient = np.column_stack([np.broadcast_to(np.asarray(p, dtype=float), (len(x),))
                                        for p in parts[:d]])
            return self.value(x), gradient
        gradient = np.empty((len(x), d))
        for axis in range(d):  # d columns, each one vectorised call pair
            shift = np.zeros(d)
            shift[axis] = self.step
            gradient[:, axis] = (self.value(x + shift) - self.value(x - shift)) / (2 * self.step)
        return self.value(x), gradient
