"""Tracked surfaces and curves: normals, tangential projection, closest-point projection.

Shapes: ``points`` (N, d); surface cells (M, d) are triangles in 3D or segments in 2D
(codimension one). The tangential/normal split of a nodal derivative b (N, d) uses
nodal normals n_i (measure-weighted facet normals): ``b_tau = (I - n n^T) b``,
``b_n = (n n^T) b`` (paper ``Eq_PrShpDerivativeTrackingDecompo`` with
``V_tau = V - (V.n) n``); they add up to b exactly. The sign of n does not matter.
"""

from __future__ import annotations

import numpy as np

from preshape_cli.errors import MeshError
from preshape_cli.geometry.cell_search import CellTree, Projections, searched_from
from preshape_cli.geometry.cell_walk import CellWalk
from preshape_cli.geometry.simplices import cell_normals, cell_volumes, cross, unit
from preshape_cli.geometry.topology import facets, unique_rows
from preshape_cli.options import Problem
from preshape_cli.options.spec import check_value


def check_surface(cells: np.ndarray, what: str = "surface") -> None:
    """Refuse non-manifold or inconsistently oriented codimension-one meshes.

    A facet (edge of a triangle, end point of a segment) shared by more than two cells
    is non-manifold; two cells sharing one must traverse it in opposite directions.
    """
    k1 = cells.shape[1]
    if k1 == 3:
        directed = np.concatenate([cells[:, [0, 1]], cells[:, [1, 2]], cells[:, [2, 0]]])
    else:
        directed = cells[:, [0, 1]]
    if k1 == 3:
        undirected = np.sort(directed, axis=1)
        _, inverse, counts = unique_rows(undirected, return_inverse=True, return_counts=True)
        if (counts > 2).any():
            bad = int((counts > 2).sum())
            raise MeshError(f"{what} is non-manifold: {bad} edge{'s' if bad != 1 else ''}"
                            f" belong{'' if bad != 1 else 's'} to more than two triangles,"
                            " split it into manifold pieces")
        _, directed_counts = unique_rows(directed, return_counts=True)
        if (directed_counts > 1).any():
            bad = int((directed_counts > 1).sum())
            raise MeshError(f"{what} is inconsistently oriented: {bad}"
                            f" edge{'s are' if bad != 1 else ' is'} traversed twice in the"
                            " same direction, orient its triangles consistently")
    else:
        starts = np.bincount(directed[:, 0], minlength=directed.max() + 1)
        ends = np.bincount(directed[:, 1], minlength=directed.max() + 1)
        if (starts > 1).any() or (ends > 1).any():
            bad = int(((starts > 1) | (ends > 1)).sum())
            raise MeshError(f"{what} is non-manifold or inconsistently oriented at {bad} nodes"
                            " (a node starts or ends two segments), orient the curve")


def node_normals(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Unit nodal normals (N, d), measure-weighted mean of facet normals; 0 off the surface."""
    weighted = cell_normals(points, cells) * cell_volumes(points, cells)[:, None]
    n, d = points.shape
    normals = np.stack([np.bincount(cells.ravel(), weights=np.repeat(weighted[:, j],
                        cells.shape[1]), minlength=n) for j in range(d)], axis=1)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)


def split_component(gradient: np.ndarray, normals: np.ndarray, component: str) -> np.ndarray:
    """The tangential, normal or full part of a nodal derivative (N, d)."""
    check_value("component", component, str, Problem.metadata("component"))
    if component == "full":
        return gradient
    normal_part = np.einsum("nd,nd->n", gradient, normals)[:, None] * normals
    return normal_part if component == "normal" else gradient - normal_part


def enclosed_measure(points: np.ndarray, cells: np.ndarray) -> float:
    """Signed volume enclosed by a closed triangle surface, or area by a closed curve."""
    corners = np.take(points, cells, axis=0)
    if cells.shape[1] == 3:
        return float(np.einsum("md,md->m", corners[:, 0],
                               cross(corners[:, 1], corners[:, 2])).sum() / 6.0)
    return float(0.5 * np.sum(corners[:, 0, 0] * corners[:, 1, 1]
                              - corners[:, 0, 1] * corners[:, 1, 0]))


def is_closed(cells: np.ndarray) -> bool:
    """True when every facet of the surface (edge, or curve end) is shared by two cells."""
    _, counts = unique_rows(facets(cells), return_counts=True)
    return bool((counts == 2).all())


def closest_points_on_segments(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Closest points (n, d) on segments [a, b] (n, d) to x (n, d)."""
    ab = b - a
    t = np.einsum("nd,nd->n", x - a, ab) / np.maximum(np.einsum("nd,nd->n", ab, ab), 1e-300)
    return a + np.clip(t, 0.0, 1.0)[:, None] * ab


#: :func:`facet_distance` compares every point with every cell up to this many pairs
#: (and searches a KD-tree of cells beyond, whose scipy.spatial import alone is a
#: noticeable share of a small run).
ALL_PAIRS = 2_000_000


def facet_distance(points: np.ndarray, cells: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Distances (n,) of x (n, d) from the union of the segments or triangles ``cells``
    (M, 2 | 3) of ``points``: every pair for few of them (``ALL_PAIRS``), a
    :class:`SurfaceProjector` search otherwise."""
    m = len(cells)
    if len(x) * m > ALL_PAIRS:
        return SurfaceProjector(points, cells).distance(x)
    corners = np.take(points, cells, axis=0)  # (M, k+1, d)
    out = np.empty(len(x))
    rows = max(1, ALL_PAIRS // (8 * max(m, 1)))
    for start in range(0, len(x), rows):
        block = x[start:start + rows]
        xs = np.repeat(block, m, axis=0)
        ends = [np.tile(corners[:, j], (len(block), 1)) for j in range(cells.shape[1])]
        closest = (closest_points_on_segments(xs, *ends) if cells.shape[1] == 2
                   else closest_points_on_triangles(xs, *ends))
        out[start:start + rows] = np.linalg.norm(closest - xs, axis=1).reshape(
            len(block), m).min(axis=1)
    return out


def closest_points_on_triangles(x: np.ndarray, a: np.ndarray, b: np.ndarray,
                                c: np.ndarray) -> np.ndarray:
    """Closest points (n, 3) on triangles (a, b, c) to x, each (n, 3).

    The plane projection when it falls inside the triangle, otherwise the closest of
    the three edge projections (where the closest point must then lie).
    """
    normal = cross(b - a, c - a)
    normal2 = np.maximum(np.einsum("nd,nd->n", normal, normal), 1e-300)
    p = x - (np.einsum("nd,nd->n", x - a, normal) / normal2)[:, None] * normal
    # Barycentric signs from sub-triangle orientations.
    wa = np.einsum("nd,nd->n", cross(c - b, p - b), normal)
    wb = np.einsum("nd,nd->n", cross(a - c, p - c), normal)
    wc = np.einsum("nd,nd->n", cross(b - a, p - a), normal)
    inside = (wa >= 0) & (wb >= 0) & (wc >= 0)
    candidates = np.stack([closest_points_on_segments(x, a, b),
                           closest_points_on_segments(x, b, c),
                           closest_points_on_segments(x, c, a)])
    distance = np.linalg.norm(candidates - x[None], axis=2)
    edge_best = candidates[np.argmin(distance, axis=0), np.arange(len(x))]
    return np.where(inside[:, None], p, edge_best)


def clamp_to_triangle(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) moved into {u >= 0, v >= 0, u + v <= 1}: clipped at 0, then shifted
    back along (1, 1) onto u + v = 1 and clipped to [0, 1]."""
    u, v = np.maximum(u, 0.0), np.maximum(v, 0.0)
    excess = np.maximum(u + v - 1.0, 0.0) / 2.0
    return np.clip(u - excess, 0.0, 1.0), np.clip(v - excess, 0.0, 1.0)


def barycentric_uv(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) with p ~ a + u (b - a) + v (c - a) (least squares), each (n,)."""
    e1, e2, r = b - a, c - a, p - a
    d11 = np.einsum("nd,nd->n", e1, e1)
    d12 = np.einsum("nd,nd->n", e1, e2)
    d22 = np.einsum("nd,nd->n", e2, e2)
    r1 = np.einsum("nd,nd->n", r, e1)
    r2 = np.einsum("nd,nd->n", r, e2)
    det = np.maximum(d11 * d22 - d12 * d12, 1e-300)
    return clamp_to_triangle((d22 * r1 - d12 * r2) / det, (d11 * r2 - d12 * r1) / det)


def triangle_planes(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What :func:`triangle_candidates` needs of triangles ``corners`` (M, 3, 3):
    normals n = (b - a) x (c - a) (M, 3), n / |n|^2 (M, 3), and the unit in-plane
    inward edge normals n x (q - p) / (|n| |q - p|) of the edges (a, b), (b, c), (c, a)
    (M, 3, 3): a point y of the plane is inside when (y - p) . e >= 0 on all three, and
    max(0, -min (y - p) . e) is a lower bound of its distance to the triangle."""
    a, b, c = np.swapaxes(corners, 0, 1)
    normal = cross(b - a, c - a)
    norm2 = np.einsum("md,md->m", normal, normal)
    scaled = normal / np.maximum(norm2, 1e-300)[:, None]
    edges = np.stack([cross(normal, q - p) for p, q in ((a, b), (b, c), (c, a))], axis=1)
    length = np.linalg.norm(edges, axis=2, keepdims=True)
    edges = np.divide(edges, length, out=np.zeros_like(edges), where=length > 0)
    return normal, scaled, edges


def triangle_candidates(x: np.ndarray, corners: np.ndarray, normals: np.ndarray,
                        scaled_normals: np.ndarray, edge_normals: np.ndarray,
                        slack: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Closest points (n, k, 3) and distances (n, k) of x (n, 3) on candidate triangles.

    ``corners`` (n, k, 3, 3); ``normals``, ``scaled_normals``, ``edge_normals`` of
    :func:`triangle_planes` for them, (n, k, [3,] 3). Where the plane projection y = x -
    ((x - a).n) n / |n|^2 lies inside it is the closest point. Elsewhere the closest
    point is on an edge, and hypot(|x - y|, distance of y outside its farthest edge
    line) is a lower bound: the edges are searched for every candidate whose lower
    bound minus ``slack`` (n, k) is below the best distance plus slack found inside any
    candidate, the others get inf (they cannot win by more than the slack). A point
    near a vertex whose own triangles fail the inside test by rounding therefore still
    finds its vertex instead of a triangle farther away whose plane projection passes.
    """
    a = corners[:, :, 0]
    height = np.einsum("nkd,nkd->nk", x[:, None] - a, scaled_normals)
    closest = x[:, None] - height[:, :, None] * normals
    signed = np.einsum("nkvd,nkvd->nkv", closest[:, :, None] - corners, edge_normals)
    inside = (signed >= 0).all(axis=2)
    inside &= np.einsum("nkd,nkd->nk", normals, normals) > 0  # zero-area: edges only
    plane = np.linalg.norm(closest - x[:, None], axis=2)
    lower = np.hypot(plane, np.maximum(-signed.min(axis=2), 0.0))
    slack = np.broadcast_to(slack, plane.shape)
    distance = np.where(inside, plane, np.inf)
    bound = (distance + slack).min(axis=1, keepdims=True)
    edges = ~inside & (lower - slack <= bound)
    if edges.any():
        rows, cols = np.nonzero(edges)
        co = corners[rows, cols]
        xe = x[rows]
        # The plane projection is outside: the closest point is on one of the edges.
        on_edges = np.stack([closest_points_on_segments(xe, co[:, i], co[:, (i + 1) % 3])
                             for i in range(3)])
        lengths = np.linalg.norm(on_edges - xe[None], axis=2)
        best = np.argmin(lengths, axis=0)
        rows_e = np.arange(len(rows))
        closest[rows, cols] = on_edges[best, rows_e]
        distance[rows, cols] = lengths[best, rows_e]
    return closest, distance


class SurfaceProjector:
    """Closest-point projection onto a fixed input triangulation or polyline.

    A KD-tree of cell centroids gives ``candidates`` nearest cells per query point; the
    exact closest point over those cells is returned, so a node may slide across
    facets, and the search widens where a cell outside the candidates could still be
    closer (:meth:`CellTree.nearest`): large or sliver cells cannot hide the closest one.
    On triangles, points whose previous cell is provably still the nearest
    (:class:`CellWalk`) skip the search.
    """

    def __init__(self, points: np.ndarray, cells: np.ndarray, candidates: int = 10):
        self.corners = np.take(points, cells, axis=0)  # (M, k+1, d)
        self.cells = np.asarray(cells)
        self.tree = CellTree(self.corners)
        self.candidates = min(candidates, len(cells))
        if self.corners.shape[1:] == (3, 3):  # triangles in 3D: what project() reuses
            self.normals, self.scaled_normals, self.edge_normals = triangle_planes(
                self.corners)
        self._walk: CellWalk | None = None  # built at the first projection with hints
        #: The last projection and each point's next start cell.
        self.memory = Projections(self.tree.radius)

    def distance(self, x: np.ndarray) -> np.ndarray:
        """Distances (n,) of x from the surface. For the points the last projection
        returned, the distance to the cell each was put on, which bounds the distance
        to the surface from above (and is rounding-small): no new search."""
        if self.memory.closest is not None and np.array_equal(self.memory.closest, x):
            corners = self.corners[self.memory.cell]
            if corners.shape[1] == 2:
                closest = closest_points_on_segments(x, corners[:, 0], corners[:, 1])
            else:
                closest = closest_points_on_triangles(x, *np.swapaxes(corners, 0, 1))
            return np.linalg.norm(closest - x, axis=1)
        return self.project(x)[1]

    def candidate_points(self, x: np.ndarray, near: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray]:
        """Closest points (n, k, d) and distances (n, k) of x (n, d) on cells near (n, k)."""
        n, k = near.shape
        corners = np.take(self.corners, near, axis=0)  # (n, k, k1, d)
        if corners.shape[2] == 2:
            xs = np.repeat(x, k, axis=0)
            flat = corners.reshape(n * k, 2, -1)
            closest = closest_points_on_segments(xs, flat[:, 0], flat[:, 1]).reshape(n, k, -1)
            return closest, np.linalg.norm(closest - x[:, None], axis=2)
        return triangle_candidates(x, corners, np.take(self.normals, near, axis=0),
                                   np.take(self.scaled_normals, near, axis=0),
                                   np.take(self.edge_normals, near, axis=0))

    def walked(self, x: np.ndarray, hint: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """ok (n,) where the nearest triangle to x (n, 3) is proved from triangle
        ``hint`` (n,) (:meth:`CellWalk.nearest`), and the closest points (ok, 3),
        distances (ok,) and triangles (ok,) of those."""
        if self._walk is None:
            self._walk = CellWalk(self.corners, self.cells)
        cell, closest, distance = self._walk.nearest(x, hint, self.candidate_points)
        ok = cell >= 0
        return ok, closest[ok], distance[ok], cell[ok]

    def project(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest points (n, d) on the input surface and their distances (n,).

        The exact closest point over all cells (:meth:`CellTree.nearest`,
        :func:`triangle_candidates`); a point of the surface is returned unchanged (to
        rounding). When the last projection had as many points, only the rows that
        changed are searched (:class:`Projections`), on triangles each from the cell
        its namesake was put on (:meth:`walked`).
        """
        return self.memory.project(x, self._search, self.on_cells)

    def surface_normals(self, x: np.ndarray) -> np.ndarray | None:
        """Unit normals (n, 3) of the triangles the last projection put x (n, 3) on, None
        when it projected another number of points (or the cells are segments)."""
        cells = self.memory.cell
        if cells is None or len(cells) != len(x) or self.corners.shape[1:] != (3, 3):
            return None
        return unit(self.normals[cells])

    def on_cells(self, x: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest points (n, d) of x (n, d) on ``cells`` (n,) and their distances (n,)."""
        closest, distance = self.candidate_points(x, cells[:, None])
        return closest[:, 0], distance[:, 0]

    def _search(self, x: np.ndarray, hint: np.ndarray | None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest points (n, d), distances (n,) and cells (n,) of x (n, d), from the
        hint cells (n,) where given (:func:`searched_from`)."""
        # One projection (no hint, no walk yet) is cheaper by the tree alone.
        walk = self.corners.shape[1:] == (3, 3) and (hint is not None
                                                      or self._walk is not None)
        return searched_from(x, hint, self.walked if walk else None, self.tree,
                             self.candidates, self.candidate_points)
