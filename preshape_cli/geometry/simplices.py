"""Pure geometric functions on P1 simplices, vectorised over cells.

Shapes: ``points`` is (N, d) with ambient dimension d in {2, 3}; ``cells`` is
(M, k+1) integer node indices with intrinsic dimension k <= d (k = d: volume cells,
k = d-1: surface triangles or curve segments). Nothing here loops over cells.
"""

from __future__ import annotations

import math

import numpy as np

from preshape_cli.errors import MeshError

#: Rows (cells, points) per block of the per-cell computations (:func:`row_blocks`,
#: :func:`map_rows`). Whole-array temporaries of a large mesh cost far more per
#: element than ones that stay in cache (page faults of fresh allocations, cache
#: misses); blocks of this size keep the time per cell flat as the mesh grows.
CHUNK = 16384


#: A mesh is planar when its z coordinates spread by at most this fraction of its extent
#: in x and y: noise from a writer or a CAD export (1e-9 of the size, say) is not a
#: third dimension.
PLANAR_TOLERANCE = 1e-6


def is_planar(points: np.ndarray) -> bool:
    """Whether points (N, 2) or (N, 3) lie in a plane z = const, to ``PLANAR_TOLERANCE``
    of their extent in x and y."""
    if points.shape[1] == 2 or len(points) == 0:
        return True
    return float(np.ptp(points[:, 2])) <= PLANAR_TOLERANCE * float(np.ptp(points[:, :2]))


def bounding_box_diagonal(points: np.ndarray) -> float:
    """The diagonal of the axis-aligned bounding box of ``points`` (N, d): the mesh's
    extent, of which the geometric tolerances are fractions."""
    return float(np.linalg.norm(np.ptp(points, axis=0)))


def row_blocks(n_rows: int) -> list[slice]:
    """Consecutive slices of at most ``CHUNK`` rows covering range(n_rows)."""
    return [slice(start, min(start + CHUNK, n_rows)) for start in range(0, n_rows, CHUNK)]


def frozen(points: np.ndarray) -> np.ndarray:
    """``points`` made read-only (in place) and returned: iterates of the descent are
    frozen, so that results cached per iterate (:class:`IterateCache`) cannot go stale."""
    points.flags.writeable = False
    return points


class IterateCache:
    """The last result computed at one iterate, kept for that very array only while it is
    read-only (:func:`frozen`): the descent asks several quantities of one iterate, and
    an array that can be modified in place is never trusted."""

    def __init__(self) -> None:
        self._points: np.ndarray | None = None
        self._value = None

    def get(self, points: np.ndarray):
        """The cached result at ``points``, or None."""
        if points is self._points and not points.flags.writeable:
            return self._value
        return None

    def put(self, points: np.ndarray, value):
        """Remember ``value`` for ``points`` if it is read-only; returns ``value``."""
        if not points.flags.writeable:
            self._points, self._value = points, value
        return value

    def per_row(self, points: np.ndarray, n_rows: int, compute) -> np.ndarray:
        """The cached (n_rows,) array at ``points``, or ``compute(block)`` (one value per
        row of each block of :func:`row_blocks`) assembled and kept."""
        cached = self.get(points)
        if cached is not None:
            return cached
        out = np.empty(n_rows)
        for block in row_blocks(n_rows):
            out[block] = compute(block)
        return self.put(points, out)


def map_rows(function, *arrays: np.ndarray):
    """``function(*arrays)`` -> (M, ...) array, evaluated on blocks of at most ``CHUNK``
    rows of the arrays (all of length M) and assembled."""
    n_rows = len(arrays[0])
    if n_rows <= CHUNK:
        return function(*arrays)
    out = None
    for block in row_blocks(n_rows):
        part = function(*(a[block] for a in arrays))
        if out is None:
            out = np.empty((n_rows, *part.shape[1:]), dtype=part.dtype)
        out[block] = part
    return out


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis of 3-vectors (..., 3), broadcast: the formulas of
    np.cross, so the same values, without its axis moves and copies (hence faster on
    blocks of :data:`CHUNK` rows)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    np.subtract(a1 * b2, a2 * b1, out=out[..., 0])
    np.subtract(a2 * b0, a0 * b2, out=out[..., 1])
    np.subtract(a0 * b1, a1 * b0, out=out[..., 2])
    return out


def unit(v: np.ndarray) -> np.ndarray:
    """Rows of v (..., d) scaled to unit length (zero rows stay zero)."""
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, length, out=np.zeros_like(v), where=length > 0)


def edge_vectors(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Edge vectors from vertex 0 of each cell: (M, d, k), column j = x_{j+1} - x_0."""
    corners = np.take(points, cells, axis=0)  # (M, k+1, d)
    return np.swapaxes(corners[:, 1:, :] - corners[:, :1, :], 1, 2)


def signed_cell_volumes(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Signed k-volumes (M,) of full-dimensional cells (k = d): det(E) / k!."""
    edges = edge_vectors(points, cells)
    k = edges.shape[2]
    if edges.shape[1] != k:
        raise MeshError("signed volumes need full-dimensional cells (k = d)")
    return determinants(edges) / math.factorial(k)


def determinants(edges: np.ndarray) -> np.ndarray:
    """det E (M,) of square matrices (M, k, k), in closed form for k = 2, 3."""
    k = edges.shape[2]
    if k == 2:
        return edges[:, 0, 0] * edges[:, 1, 1] - edges[:, 0, 1] * edges[:, 1, 0]
    if k == 3:
        return np.einsum("mi,mi->m", edges[:, :, 0], cross(edges[:, :, 1], edges[:, :, 2]))
    return np.linalg.det(edges)


def cell_volumes(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Unsigned k-volumes (M,): |C| = sqrt(det(E^T E)) / k! (length, area or volume)."""
    edges = edge_vectors(points, cells)
    d, k = edges.shape[1:]
    if d == k:
        return np.abs(determinants(edges)) / math.factorial(k)
    if k == 1:
        return np.linalg.norm(edges[:, :, 0], axis=1)
    if k == 2 and d == 3:
        return 0.5 * np.linalg.norm(cross(edges[:, :, 0], edges[:, :, 1]), axis=1)
    gram = np.einsum("mdi,mdj->mij", edges, edges)
    return np.sqrt(np.maximum(np.linalg.det(gram), 0.0)) / math.factorial(k)


def barycentric_gradients(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Gradients of the barycentric coordinates, (M, k+1, d).

    ``grad lambda_{1..k}`` are the rows of ``E^{-1}`` for volume cells (k = d, in
    closed form: adjugate over determinant, several times faster than a batched LAPACK
    inverse) and of the pseudo-inverse ``(E^T E)^{-1} E^T`` for k < d, i.e. the
    tangential gradients on the cell's affine hull; ``grad lambda_0 = -sum`` of the
    others. With them, ``div_Gamma V = sum_a grad lambda_a . V_a`` for a P1 field V,
    and ``d|C|/dX_a = |C| grad lambda_a`` (the exact first variation of the measure).
    """
    edges = edge_vectors(points, cells)
    d, k = edges.shape[1:]
    if d == k:
        grads = inverses(edges)  # (M, k, d)
    else:
        gram = np.swapaxes(edges, 1, 2) @ edges
        grads = np.swapaxes(edges @ np.linalg.inv(gram), 1, 2)
    return np.concatenate([-grads.sum(axis=1, keepdims=True), grads], axis=1)


def inverses(edges: np.ndarray) -> np.ndarray:
    """Inverses (M, k, k) of square matrices E (M, k, k), in closed form for k = 2, 3:
    the rows of E^{-1} are the adjugate rows over det E (for k = 3, e_j x e_l / det);
    several times faster than a batched LAPACK inverse."""
    k = edges.shape[1]
    if k == 2:
        (a, b), (c, d) = edges[:, 0, :].T, edges[:, 1, :].T
        adjugate = np.stack([np.stack([d, -b], axis=1), np.stack([-c, a], axis=1)], axis=1)
        return adjugate / (a * d - b * c)[:, None, None]
    if k == 3:
        e1, e2, e3 = edges[:, :, 0], edges[:, :, 1], edges[:, :, 2]
        adjugate = np.stack([cross(e2, e3), cross(e3, e1), cross(e1, e2)], axis=1)
        det = np.einsum("mi,mi->m", e1, adjugate[:, 0])
        return adjugate / det[:, None, None]
    return np.linalg.inv(edges)


def cell_normals(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Unit normals (M, d) of codimension-one cells: triangles in 3D, segments in 2D.

    Orientation follows the vertex order (right-hand rule; for a counter-clockwise
    closed curve the normal points outwards).
    """
    edges = edge_vectors(points, cells)
    if edges.shape[1:] == (3, 2):
        normal = cross(edges[:, :, 0], edges[:, :, 1])
    elif edges.shape[1:] == (2, 1):
        normal = np.stack([edges[:, 1, 0], -edges[:, 0, 0]], axis=1)
    else:
        raise MeshError("normals need codimension-one cells")
    return normal / np.linalg.norm(normal, axis=1, keepdims=True)


def radius_ratio(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Normalised radius ratio k * r_in / r_circ per cell, (M,): 1 for a regular simplex.

    Triangles (in 2D or 3D) and tetrahedra; segments get 1.
    """
    k = cells.shape[1] - 1
    corners = np.take(points, cells, axis=0)
    if k == 1:
        return np.ones(len(cells))
    if k == 2:
        a, b, c = (np.sqrt(np.einsum("md,md->m", e, e)) for e in
                   (corners[:, 1] - corners[:, 2], corners[:, 2] - corners[:, 0],
                    corners[:, 0] - corners[:, 1]))
        # 2 r / R = 16 A^2 / (a b c (a + b + c)) with 16 A^2 from Heron's formula.
        sixteen_area2 = (a + b + c) * (-a + b + c) * (a - b + c) * (a + b - c)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.maximum(sixteen_area2, 0.0) / (a * b * c * (a + b + c))
        return np.nan_to_num(ratio)
    if k == 3:
        e1, e2, e3 = (corners[:, j] - corners[:, 0] for j in (1, 2, 3))
        c23, c31, c12 = cross(e2, e3), cross(e3, e1), cross(e1, e2)

        def norm(v):
            return np.sqrt(np.einsum("md,md->m", v, v))

        volume = np.abs(np.einsum("md,md->m", e1, c23)) / 6.0
        # Twice the face areas: the three faces at vertex 0, and (e2-e1) x (e3-e1).
        face_area = 0.5 * (norm(c23) + norm(c31) + norm(c12) + norm(c23 + c31 + c12))
        r_in = 3.0 * volume / face_area
        # Circumradius: R = |a^2 (b x c) + b^2 (c x a) + c^2 (a x b)| / (12 V).
        num = (np.einsum("md,md->m", e1, e1)[:, None] * c23
               + np.einsum("md,md->m", e2, e2)[:, None] * c31
               + np.einsum("md,md->m", e3, e3)[:, None] * c12)
        with np.errstate(divide="ignore", invalid="ignore"):
            r_circ = norm(num) / (12.0 * volume)
            ratio = 3.0 * r_in / r_circ
        return np.nan_to_num(ratio)
    raise MeshError(f"radius ratio is defined for k = 1, 2, 3, not {k}")


def triangle_angles(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Interior angles in degrees of triangles (in 2D or 3D), (M, 3)."""
    corners = np.take(points, cells, axis=0)
    angles = []
    for i in range(3):
        u = corners[:, (i + 1) % 3] - corners[:, i]
        v = corners[:, (i + 2) % 3] - corners[:, i]
        cosine = np.einsum("md,md->m", u, v) / (
            np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1)
        )
        angles.append(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))
    return np.stack(angles, axis=1)


def tetra_dihedral_angles(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Dihedral angles in degrees of tetrahedra, (M, 6)."""
    corners = np.take(points, cells, axis=0)
    angles = []
    for i, j in ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)):
        k, m = (v for v in range(4) if v not in (i, j))
        axis = corners[:, j] - corners[:, i]
        axis = axis / np.linalg.norm(axis, axis=1, keepdims=True)
        u = corners[:, k] - corners[:, i]
        v = corners[:, m] - corners[:, i]
        u = u - np.einsum("md,md->m", u, axis)[:, None] * axis
        v = v - np.einsum("md,md->m", v, axis)[:, None] * axis
        cosine = np.einsum("md,md->m", u, v) / (
            np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1)
        )
        angles.append(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))
    return np.stack(angles, axis=1)


def cell_angles(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Angles per cell in degrees: triangle angles, or tetrahedron dihedral angles."""
    k = cells.shape[1] - 1
    if k == 2:
        return triangle_angles(points, cells)
    if k == 3:
        return tetra_dihedral_angles(points, cells)
    raise MeshError("angles are defined for triangles and tetrahedra")


def reference_orientation(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """What :func:`orientation_changed` compares with: signed volumes (M,) of
    full-dimensional cells, or measure-scaled normals (M, d) of codimension-one cells."""
    if cells.shape[1] - 1 == points.shape[1]:
        return signed_cell_volumes(points, cells)
    return cell_normals(points, cells) * cell_volumes(points, cells)[:, None]


def orientation_ratio(points: np.ndarray, cells: np.ndarray,
                      reference_volumes: np.ndarray) -> np.ndarray:
    """(M,) what :func:`orientation_changed` compares with its floor: signed volume over
    reference signed volume for full-dimensional cells; for a surface or curve cell the
    measure-scaled normal projected onto the reference one over the reference measure
    squared (NaN for a collapsed cell: 0/0 normal)."""
    k = cells.shape[1] - 1
    if k == points.shape[1]:
        return signed_cell_volumes(points, cells) / reference_volumes
    with np.errstate(invalid="ignore", divide="ignore"):
        normals = cell_normals(points, cells) * cell_volumes(points, cells)[:, None]
        ref_measure = np.linalg.norm(reference_volumes, axis=1)
        return np.einsum("md,md->m", normals, reference_volumes) / ref_measure**2


def orientation_changed(
    points: np.ndarray, cells: np.ndarray, reference_volumes: np.ndarray, floor: float
) -> np.ndarray:
    """Boolean (M,): cells inverted or degenerate relative to their reference.

    A full-dimensional cell is bad when ``signed_volume / reference_signed_volume``
    is <= ``floor``; a surface or curve cell when its normal turned by more than 90
    degrees or its measure ratio is <= ``floor`` (``reference_volumes`` then holds the
    reference normals scaled by the reference measure, (M, d)). NaN (a collapsed cell)
    counts as bad, hence not (ratio > floor).
    """
    return ~(orientation_ratio(points, cells, reference_volumes) > floor)


def quadrature_rule(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Degree-2 quadrature on the reference k-simplex.

    Returns barycentric coordinates (P, k+1) of the points and weights (P,) that sum
    to 1, so that ``integral over C of h = |C| * sum_p w_p h(x_p)``.
    """
    if k == 1:
        a = 0.5 - 0.5 / math.sqrt(3.0)
        bary = np.array([[1 - a, a], [a, 1 - a]])
    elif k == 2:
        bary = np.array([[2 / 3, 1 / 6, 1 / 6], [1 / 6, 2 / 3, 1 / 6], [1 / 6, 1 / 6, 2 / 3]])
    elif k == 3:
        a, b = 0.5854101966249685, 0.1381966011250105
        bary = np.full((4, 4), b) + np.eye(4) * (a - b)
    else:
        raise MeshError(f"no quadrature rule for k = {k}")
    return bary, np.full(len(bary), 1.0 / len(bary))


def scatter_to_nodes(cells: np.ndarray, local: np.ndarray, n_points: int) -> np.ndarray:
    """Sum per-cell-vertex vectors (M, k+1, d) into nodal vectors (N, d)."""
    flat = cells.ravel()
    return np.stack(
        [np.bincount(flat, weights=local[:, :, j].ravel(), minlength=n_points)
         for j in range(local.shape[2])],
        axis=1,
    )


def node_sizes(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """The local cell size at each node (N,): the smallest altitude of the cells around
    it, ``min_C 1 / max_a |grad lambda_a|`` (the distance of a vertex to its opposite
    facet, the move that flattens the cell); inf at nodes in no cell."""
    heights = 1.0 / np.linalg.norm(barycentric_gradients(points, cells), axis=2).max(axis=1)
    sizes = np.full(len(points), np.inf)
    np.minimum.at(sizes, cells.ravel(), np.repeat(heights, cells.shape[1]))
    return sizes
