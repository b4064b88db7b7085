"""Smooth surfaces through the nodes of a triangulation: a cubic Bezier triangle per cell.

Surfaces (triangles in 3D): a cubic Bezier triangle per cell from the corner normals,

- ``"arc"`` (default): PN triangles whose edge tangent vectors T_ij (the edge projected
  onto the tangent plane at P_i, unit) get the length of a circular arc's, m = 2 L /
  (1 + cos phi) (L the edge's length, phi its angle with T_ij: the rule of the curves
  in :mod:`.curves`), where PN's are 1/3 of the projection: an edge
  along a great circle of a sphere, with the sphere's normals, is then the curves'
  Hermite segment of that circle;
- ``"pn"``: PN triangles (Vlachos, Peters, Boyd, Mitchell 2001, "Curved PN triangles");
- ``"nagata"``: Nagata's quadratic patch (Nagata 2005, "Simple local interpolation of
  surfaces using normal vectors"), x(l) = sum_i l_i P_i - sum_{i<j} l_i l_j c_ij with
  c_ij the smallest vector with n_i . c = n_i . d and n_j . c = -n_j . d (d = P_j - P_i),
  so that the edge curve P_i + d t - c t (1 - t) is orthogonal to n_i and n_j at its
  ends; stored degree-elevated to cubic.

Corner normals: at each vertex, the weighted mean of the facet normals of the fan of
triangles around it that are joined across smooth edges (normals turning by at most
``feature_angle``); ``"max"`` weights e1 x e2 / (|e1|^2 |e2|^2) (Max 1999, "Weights
for computing vertex normals from facet normals": exact for vertices on a sphere),
``"angle"`` weights the corner angle, ``"fit"`` (default) refines Max's normal by a
quartic height field fitted to the fan's rings
(:func:`~preshape_cli.geometry.normals.fitted_normals`; with it the "arc" patches are
about as accurate as with exact normals, ``bench/reconstruct_accuracy.py``). A feature
edge (between two fans) is made a straight
edge in both triangles, so the patches stay joined.

:class:`SmoothSurface` has the interface of :class:`~preshape_cli.domain.surface.SurfaceProjector`
(``project``, ``distance``); closest points as for curves
(:mod:`preshape_cli.domain.reconstruction.curves`).
"""

from __future__ import annotations

import math

import numpy as np

from preshape_cli.domain.reconstruction.curves import MAX_DEVIATION, NEWTON_STEPS
from preshape_cli.domain.surface import (
    barycentric_uv,
    clamp_to_triangle,
    triangle_candidates,
    triangle_planes,
)
from preshape_cli.errors import MeshError
from preshape_cli.geometry.cell_search import CellTree, Projections, searched_from
from preshape_cli.geometry.cell_walk import CellWalk
from preshape_cli.geometry.normals import corner_normals
from preshape_cli.geometry.simplices import cross, unit

SCHEMES = ("arc", "nagata", "pn")
#: A Newton result with a barycentric coordinate at most this is on its patch's border:
#: the closest point may be on a neighbour (the hand-over).
BORDER = 1e-12
#: A closest point within this fraction of its cell's radius of x is x to rounding.
ROUNDING = 1e-12

#: Exponents (i, j, k) of (l0, l1, l2) = (1 - u - v, u, v) of the cubic Bernstein
#: polynomials 3! / (i! j! k!) l0^i l1^j l2^k, in the order of the control points.
EXPONENTS = np.array([(3, 0, 0), (0, 3, 0), (0, 0, 3), (2, 1, 0), (1, 2, 0), (0, 2, 1),
                      (0, 1, 2), (1, 0, 2), (2, 0, 1), (1, 1, 1)])
MULTINOMIAL = np.array([6.0 / (math.factorial(i) * math.factorial(j) * math.factorial(k))
                        for i, j, k in EXPONENTS])


def nagata_coefficients(d: np.ndarray, n0: np.ndarray, n1: np.ndarray) -> np.ndarray:
    """Nagata's curvature vectors c (n, 3) of edges d = P1 - P0 with end normals n0, n1.

    c = alpha n0 + beta n1 solves n0 . c = n0 . d, n1 . c = -n1 . d (Gram system with
    gamma = n0 . n1); for (nearly) parallel normals, 1 - gamma^2 < 1e-12, the average
    ((n0 . d) n0 - (n1 . d) n1) / 2.
    """
    gamma = np.einsum("nd,nd->n", n0, n1)
    r0 = np.einsum("nd,nd->n", n0, d)
    r1 = -np.einsum("nd,nd->n", n1, d)
    det = 1.0 - gamma * gamma
    ok = det > 1e-12
    safe = np.where(ok, det, 1.0)
    alpha = np.where(ok, (r0 - gamma * r1) / safe, 0.5 * r0)
    beta = np.where(ok, (r1 - gamma * r0) / safe, 0.5 * r1)
    return alpha[:, None] * n0 + beta[:, None] * n1


def control_points(corners: np.ndarray, normals: np.ndarray, straight: np.ndarray,
                   scheme: str) -> np.ndarray:
    """Cubic Bezier control points (M, 10, 3) in the order of ``EXPONENTS``.

    corners (M, 3, 3), corner normals (M, 3, 3), straight (M, 3): edge (i, i+1) is kept
    straight (feature edges). PN (Vlachos 2001): b_{2 e_i + e_j} = P_i + t_ij / 3 with
    t_ij = d - (d . N_i) N_i, d = P_j - P_i, b111 = E + (E - V) / 2 (E: mean of the six
    edge points, V: of the corners); arc: t_ij scaled to length 2 |d| / (1 + cos phi),
    cos phi = t_ij . d / (|t_ij| |d|) clipped to [0.5, 1] (module docstring). Nagata:
    quadratic edge points Q_ij = (P_i + P_j) / 2 - c_ij / 2, elevated: b_{2 e_i + e_j} =
    (P_i + 2 Q_ij) / 3, b111 = mean of the Q. A straight edge's points are (2 P_i + P_j)
    / 3.
    """
    if scheme not in SCHEMES:
        raise ValueError(f"scheme must be one of {SCHEMES}, not {scheme!r}")
    p = [corners[:, i] for i in range(3)]
    nn = [normals[:, i] for i in range(3)]
    keep = [~straight[:, i][:, None] for i in range(3)]  # edge (i, i+1) curved
    # Edge (i, j) -> index of edge (min, max) in the (i, i+1) numbering: 01 -> 0,
    # 12 -> 1, 20 -> 2.
    edge_of = {(0, 1): 0, (1, 0): 0, (1, 2): 1, (2, 1): 1, (2, 0): 2, (0, 2): 2}
    # Control point order after the corners: 210, 120, 021, 012, 102, 201 as (i, j):
    # the point near P_i on edge (i, j).
    near_pairs = [(0, 1), (1, 0), (1, 2), (2, 1), (2, 0), (0, 2)]
    if scheme in ("pn", "arc"):
        edge_points = []
        for i, j in near_pairs:
            d = p[j] - p[i]
            # The edge in the tangent plane at P_i: PN's edge point is P_i + tangent / 3.
            tangent = d - np.einsum("md,md->m", d, nn[i])[:, None] * nn[i]
            if scheme == "arc":
                length = np.linalg.norm(d, axis=1)
                tangent = unit(tangent)
                cos_phi = np.clip(np.einsum("md,md->m", tangent, d)
                                  / np.maximum(length, 1e-300), 0.5, 1.0)
                tangent *= (2.0 * length / (1.0 + cos_phi))[:, None]
            edge_points.append(np.where(keep[edge_of[i, j]], p[i] + tangent / 3.0,
                                        (2 * p[i] + p[j]) / 3.0))
        e = sum(edge_points) / 6.0
        v = (p[0] + p[1] + p[2]) / 3.0
        centre = e + (e - v) / 2.0
    else:
        q = {}
        for i, j in ((0, 1), (1, 2), (2, 0)):
            c = nagata_coefficients(p[j] - p[i], nn[i], nn[j]) * keep[edge_of[i, j]]
            q[edge_of[i, j]] = (p[i] + p[j]) / 2.0 - c / 2.0
        edge_points = [(p[i] + 2 * q[edge_of[i, j]]) / 3.0 for i, j in near_pairs]
        centre = (q[0] + q[1] + q[2]) / 3.0
    return np.stack(p + edge_points + [centre], axis=1)


def bernstein(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, ...]:
    """The cubic Bernstein basis B (n, 10) and its derivatives B_u, B_v, B_uu, B_uv,
    B_vv in (u, v), with l0 = 1 - u - v, l1 = u, l2 = v.

    d/du = d/dl1 - d/dl0 and d/dv = d/dl2 - d/dl0 applied to the monomials
    l0^i l1^j l2^k (exponents ``EXPONENTS``). At a corner the basis is exactly one
    1 and zeros, so a corner evaluates to its node exactly.
    """
    lam = np.stack([1.0 - u - v, u, v], axis=1)  # (n, 3)
    powers = lam[:, :, None] ** np.arange(4)  # (n, 3, 4): l^0 .. l^3
    i, j, k = EXPONENTS.T

    def mono(a: int, b: int, c: int) -> np.ndarray:
        """d^a/dl0^a d^b/dl1^b d^c/dl2^c of the basis, (n, 10)."""
        coef = MULTINOMIAL.copy()
        for exps, order in ((i, a), (j, b), (k, c)):
            for step in range(order):
                coef = coef * np.maximum(exps - step, 0)
        return (coef * powers[:, 0, np.maximum(i - a, 0)] * powers[:, 1, np.maximum(j - b, 0)]
                * powers[:, 2, np.maximum(k - c, 0)])

    b = mono(0, 0, 0)
    b_u = mono(0, 1, 0) - mono(1, 0, 0)
    b_v = mono(0, 0, 1) - mono(1, 0, 0)
    b_uu = mono(0, 2, 0) - 2 * mono(1, 1, 0) + mono(2, 0, 0)
    b_vv = mono(0, 0, 2) - 2 * mono(1, 0, 1) + mono(2, 0, 0)
    b_uv = mono(0, 1, 1) - mono(1, 1, 0) - mono(1, 0, 1) + mono(2, 0, 0)
    return b, b_u, b_v, b_uu, b_uv, b_vv


#: Exponents (i, j) of the monomials u^i v^j of a cubic, in ``closest_on``'s order.
MONOMIALS = np.array([(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2), (3, 0), (2, 1),
                      (1, 2), (0, 3)])


def bernstein_to_monomial() -> np.ndarray:
    """T (10, 10) with B_I(u, v) = sum_a T[I, a] u^i_a v^j_a: the cubic Bernstein basis
    interpolated at the 10 points (i/3, j/3), i + j <= 3 (unisolvent for cubics; a
    10 x 10 solve, once)."""
    u, v = (MONOMIALS / 3.0).T
    values = bernstein(u, v)[0]  # (10 points, 10 basis)
    powers = u[:, None] ** MONOMIALS[:, 0] * v[:, None] ** MONOMIALS[:, 1]
    return np.linalg.solve(powers, values).T


class SmoothSurface:
    """Cubic-patch reconstruction of a triangulated surface in 3D (module docstring).

    points (N, 3); triangles (M, 3), consistently oriented; ``scheme`` ``arc``
    (default), ``pn`` or ``nagata``; ``weights`` of the corner normals ``fit``
    (default), ``max`` or ``angle``. Of the largest distance of the patches from the
    exact shape (``bench/reconstruct_accuracy.py``): arc with fitted normals is the
    smallest and converges at a higher order than the triangulation's second order;
    PN with the same normals is less accurate (exact normals do not help it: its edge
    tangents are too short); Nagata's Gram system blows up on a few edges of a torus.
    """

    def __init__(self, points: np.ndarray, triangles: np.ndarray, scheme: str = "arc",
                 weights: str = "fit", feature_angle: float = 40.0, candidates: int = 10):
        points = np.asarray(points, dtype=float)
        triangles = np.asarray(triangles)
        if points.shape[1] != 3 or triangles.shape[1] != 3:
            raise MeshError("smooth surface reconstruction needs triangles in 3D")
        self.corners = points[triangles]
        normals, straight = corner_normals(points, triangles, feature_angle, weights)
        self.control = control_points(self.corners, normals, straight, scheme)  # (M, 10, 3)
        flat = np.einsum("cv,mvd->mcd", EXPONENTS / 3.0, self.corners)
        #: |patch(l) - flat(l)| <= deviation (convex combination of control offsets)
        self.deviation = np.linalg.norm(self.control - flat, axis=2).max(axis=1)
        # Meaningless normals (a damaged mesh, a node far away): the flat triangle.
        edge = np.linalg.norm(self.corners - np.roll(self.corners, 1, axis=1), axis=2)
        wild = ~(self.deviation <= MAX_DEVIATION * edge.max(axis=1))
        self.control[wild] = flat[wild]
        self.deviation[wild] = 0.0
        #: X(u, v) = sum_a C_a u^i v^j over ``MONOMIALS``, (10, 3, M): each C_a[d] a
        #: contiguous row, so that Newton works on (3, n) arrays (``closest_on``)
        self.monomial = np.ascontiguousarray(
            np.einsum("ia,mid->adm", BERNSTEIN_TO_MONOMIAL, self.control))
        self.normals, self.scaled_normals, self.edge_normals = triangle_planes(self.corners)
        self.tree = CellTree(self.corners, self.deviation)
        self.candidates = min(candidates, len(triangles))
        self.triangles = triangles
        self._walk: CellWalk | None = None  # built at the first projection with hints
        #: The last projection and each point's next start cell.
        self.memory = Projections(self.tree.radius)

    def evaluate(self, cell: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Patch points (n, 3) of cells (n,) at (u, v): the monomial form, and the
        corner node itself where (u, v) is a corner (so a node projects to itself)."""
        c = np.take(self.monomial, cell, axis=2)  # (10, 3, n), contiguous
        point = (c[0] + c[1] * u + c[2] * v + c[3] * u * u + c[4] * u * v + c[5] * v * v
                 + (c[6] * u + c[7] * v) * u * u + (c[8] * u + c[9] * v) * v * v).T
        corner = np.select([(u == 0) & (v == 0), (u == 1) & (v == 0), (u == 0) & (v == 1)],
                           [0, 1, 2], -1)
        at = np.flatnonzero(corner >= 0)
        point[at] = self.corners[cell[at], corner[at]]
        return point

    def flat_offset(self) -> np.ndarray:
        """(M,) largest distance of each patch from its flat triangle's plane, sampled
        at the centroid, the edge midpoints and the three points like (2/3, 1/6, 1/6)."""
        samples = np.array([[2, 2], [3, 0], [0, 3], [3, 3], [4, 1], [1, 4], [1, 1]]) / 6.0
        m = len(self.corners)
        cell = np.tile(np.arange(m), len(samples))
        u, v = np.repeat(samples[:, 0], m), np.repeat(samples[:, 1], m)
        a, b, c = (self.corners[cell, i] for i in range(3))
        normal = cross(b - a, c - a)
        normal /= np.maximum(np.linalg.norm(normal, axis=1), 1e-300)[:, None]
        height = np.abs(np.einsum("nd,nd->n", self.evaluate(cell, u, v) - a, normal))
        return height.reshape(len(samples), m).max(axis=0)

    def closest_on(self, x: np.ndarray, cell: np.ndarray, u: np.ndarray, v: np.ndarray
                   ) -> np.ndarray:
        """Newton on grad (1/2)|X(u, v) - x|^2 = (X_u . r, X_v . r), r = X - x, with the
        Hessian X_a . X_b + X_ab . r (Gauss-Newton X_a . X_b where that is not positive
        definite), clamped to the triangle after each step; X in the monomial form
        ``monomial`` (the corners exactly, :meth:`evaluate`).
        Returns points (n, 3) and their parameters u, v (n,)."""
        c0, c1, c2, c3, c4, c5, c6, c7, c8, c9 = np.take(self.monomial, cell, axis=2)
        x = x.T
        for _ in range(NEWTON_STEPS):
            uu, uv, vv = u * u, u * v, v * v
            r = (c0 + c1 * u + c2 * v + c3 * uu + c4 * uv + c5 * vv
                 + (c6 * u + c7 * v) * uu + (c8 * u + c9 * v) * vv) - x
            xu = c1 + 2 * c3 * u + c4 * v + 3 * c6 * uu + 2 * c7 * uv + c8 * vv
            xv = c2 + c4 * u + 2 * c5 * v + c7 * uu + 2 * c8 * uv + 3 * c9 * vv
            g_u, g_v = (xu * r).sum(axis=0), (xv * r).sum(axis=0)
            h_uu, h_uv, h_vv = (xu * xu).sum(axis=0), (xu * xv).sum(axis=0), (xv * xv).sum(axis=0)
            f_uu = h_uu + ((2 * c3 + 6 * c6 * u + 2 * c7 * v) * r).sum(axis=0)
            f_uv = h_uv + ((c4 + 2 * c7 * u + 2 * c8 * v) * r).sum(axis=0)
            f_vv = h_vv + ((2 * c5 + 2 * c8 * u + 6 * c9 * v) * r).sum(axis=0)
            newton = (f_uu * f_vv - f_uv * f_uv > 0) & (f_uu > 0)
            f_uu = np.where(newton, f_uu, h_uu)
            f_uv = np.where(newton, f_uv, h_uv)
            f_vv = np.where(newton, f_vv, h_vv)
            det = np.maximum(f_uu * f_vv - f_uv * f_uv, 1e-300)
            u, v = clamp_to_triangle(u - (f_vv * g_u - f_uv * g_v) / det,
                                     v - (f_uu * g_v - f_uv * g_u) / det)
        return self.evaluate(cell, u, v), u, v

    def candidate_points(self, x: np.ndarray, near: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray]:
        """Closest points (n, k, 3) and distances (n, k) on the patches near (n, k), inf
        for those that need not be searched.

        Newton first on the patch of the nearest flat triangle, giving distance D; a
        patch j is within ``deviation`` d_j of its flat triangle, so it can only be
        nearer when its flat distance f_j - d_j < D. Those are searched too where the
        first result lies on the border of its triangle (the closest point may be on
        the neighbour: the hand-over); a result inside its triangle is a stationary
        point of the distance there and is kept.
        """
        n, k = near.shape
        slack = self.deviation[near]
        corners = self.corners[near]
        flat, flat_distance = triangle_candidates(
            x, corners, self.normals[near], self.scaled_normals[near],
            self.edge_normals[near], slack)
        rows = np.arange(n)
        first = np.argmin(flat_distance, axis=1)
        co = corners[rows, first]
        u, v = barycentric_uv(flat[rows, first], co[:, 0], co[:, 1], co[:, 2])
        point, u, v = self.closest_on(x, near[rows, first], u, v)
        closest = np.zeros((n, k, 3))
        distance = np.full((n, k), np.inf)
        closest[rows, first] = point
        distance[rows, first] = best = np.linalg.norm(point - x, axis=1)
        border = np.minimum(np.minimum(u, v), 1.0 - u - v) <= BORDER
        lower = flat_distance - slack
        lower[rows, first] = np.inf
        refine = border[:, None] & (lower <= best[:, None])
        r, c = np.nonzero(refine)
        if len(r):
            co = corners[r, c]
            u, v = barycentric_uv(flat[r, c], co[:, 0], co[:, 1], co[:, 2])
            point = self.closest_on(x[r], near[r, c], u, v)[0]
            closest[r, c] = point
            distance[r, c] = np.linalg.norm(point - x[r], axis=1)
        return closest, distance

    def flat(self, x: np.ndarray, near: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest points (n, k, 3) and distances (n, k) of x (n, 3) on the flat
        triangles near (n, k) (:func:`triangle_candidates`)."""
        return triangle_candidates(x, self.corners[near], self.normals[near],
                                   self.scaled_normals[near], self.edge_normals[near])

    def walked(self, x: np.ndarray, hint: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The answers of :meth:`candidate_points` found from the hint cells (n,) alone:
        ok (n,) where x's nearest flat triangle is proved from its hint
        (:meth:`CellWalk.nearest`) and Newton on its patch ends inside it (so the tree
        search would keep that very result) or at x to rounding (a node on a corner), their
        closest points (ok, 3), distances (ok,) and cells (ok,)."""
        if self._walk is None:
            self._walk = CellWalk(self.corners, self.triangles)
        cell, flat, _ = self._walk.nearest(x, hint, self.flat)
        found = np.flatnonzero(cell >= 0)
        cell = cell[found]
        co = self.corners[cell]
        u, v = barycentric_uv(flat[found], co[:, 0], co[:, 1], co[:, 2])
        point, u, v = self.closest_on(x[found], cell, u, v)
        distance = np.linalg.norm(point - x[found], axis=1)
        # On the border the closest point may be on a neighbour (the tree's hand-over),
        # nearer by at most the distance: one at rounding from x (a node on a corner,
        # which Newton leaves by 1e-14) is kept.
        keep = ((np.minimum(np.minimum(u, v), 1.0 - u - v) > BORDER)
                | (distance <= ROUNDING * self.tree.radius[cell]))
        ok = np.zeros(len(x), dtype=bool)
        ok[found[keep]] = True
        return ok, point[keep], distance[keep], cell[keep]

    def _search(self, x: np.ndarray, hint: np.ndarray | None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest points (n, 3), distances (n,) and cells (n,) of x (n, 3), from the
        hint cells (n,) where given (:func:`searched_from`)."""
        # Walked from the tree's nearest samples even the first time: the reconstruction
        # is a descent's projector (the walk is built once; its search alone costs as
        # much on the blade, and is not exact there).
        return searched_from(x, hint, self.walked, self.tree, self.candidates,
                             self.candidate_points)

    def project(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest points (n, 3) on the reconstruction and their distances (n,).

        When the last projection had as many points, only the rows that changed are
        searched, each from the cell its namesake was put on (:class:`Projections`,
        :meth:`walked`); the KD-tree search (:meth:`CellTree.nearest`) answers what the
        walks do not prove.
        """
        return self.memory.project(x, self._search, self.on_cells)

    def surface_normals(self, x: np.ndarray) -> np.ndarray | None:
        """Unit normals (n, 3) of the reconstruction at points x (n, 3) that the last
        projection put on it (its rows' cells; Newton gives their parameters), None when
        it projected another number of points."""
        cells = self.memory.cell
        if cells is None or len(cells) != len(x):
            return None
        flat = self.flat(x, cells[:, None])[0][:, 0]
        co = self.corners[cells]
        u, v = barycentric_uv(flat, co[:, 0], co[:, 1], co[:, 2])
        u, v = self.closest_on(x, cells, u, v)[1:]
        _, c1, c2, c3, c4, c5, c6, c7, c8, c9 = np.take(self.monomial, cells, axis=2)
        uu, uv, vv = u * u, u * v, v * v
        xu = c1 + 2 * c3 * u + c4 * v + 3 * c6 * uu + 2 * c7 * uv + c8 * vv
        xv = c2 + c4 * u + 2 * c5 * v + c7 * uu + 2 * c8 * uv + 3 * c9 * vv
        normal = cross(xu.T, xv.T)
        length = np.linalg.norm(normal, axis=1, keepdims=True)
        # a degenerate parameterisation (a collapsed patch corner): the flat triangle's
        return np.where(length > 0, normal / np.where(length > 0, length, 1.0),
                        unit(self.normals[cells]))

    def on_cells(self, x: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest points (n, 3) of x (n, 3) on the patches of ``cells`` (n,) (Newton from
        the closest point of each flat triangle) and their distances (n,)."""
        flat = self.flat(x, cells[:, None])[0][:, 0]
        co = self.corners[cells]
        u, v = barycentric_uv(flat, co[:, 0], co[:, 1], co[:, 2])
        point = self.closest_on(x, cells, u, v)[0]
        return point, np.linalg.norm(point - x, axis=1)

    def distance(self, x: np.ndarray) -> np.ndarray:
        """Distances (n,) of x from the reconstruction: 0 for the rows that are the
        points the last projection returned (they lie on it), a search from their last
        cells for the other rows (nodes moved since, e.g. onto a crease line)."""
        last = self.memory
        if last.closest is None or len(last.closest) != len(x):
            return self.project(x)[1]
        moved = np.flatnonzero((last.closest != x).any(axis=1))
        out = np.zeros(len(x))
        if len(moved):
            # The patch each was put on bounds the distance too, where the search is not
            # exact (a patch bulging far from its flat triangle: gmsh t13's STL read 0.8
            # for nodes within rounding of the surface).
            out[moved] = np.minimum(self._search(x[moved], last.cell[moved])[1],
                                    self.on_cells(x[moved], last.cell[moved])[1])
        return out


BERNSTEIN_TO_MONOMIAL = bernstein_to_monomial()


