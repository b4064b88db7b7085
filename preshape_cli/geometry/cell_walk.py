"""Which triangle is nearest to each of many points, proved from a start triangle per point.

Nodes move little between two projections, so the triangle each was put on is mostly
its nearest again, or a neighbour of it is: :class:`CellWalk` proves that from a few
distances per point (one triangle and some planes, or the triangles sharing a node with
it), walking on to the nearest of those when the start is not it. A point it cannot
prove the answer of is left to the k-d tree search of
:class:`~preshape_cli.geometry.cell_search.CellTree`
(:func:`~preshape_cli.geometry.cell_search.searched_from` combines both).
"""

from __future__ import annotations

import numpy as np

from preshape_cli.geometry.simplices import cross, unit

#: A triangle sharing a node with more than this many others is never walked from (a
#: high-valence fan, served by the k-d tree search): its planes stay (M, W) arrays.
MAX_WALK_NEIGHBOURS = 32
#: Triangles a point walks through at most (the start, then the nearest of the ring).
WALK_STEPS = 3
#: The separation of a triangle from those sharing no node with it is computed up to
#: this fraction of its radius (a point nearer to it than half of that is certified).
SEPARATION_CAP = 0.25
#: Size classes of the separation's pair search: radii within a factor sqrt(2), at most
#: this many classes (all smaller triangles share the last).
MAX_CLASSES = 16
#: Pairs a class pair of the separation's search may give per triangle at most (a
#: damaged mesh: far-away nodes, huge cells); beyond, its triangles are not walked.
PAIR_BUDGET = 64
#: At most this many pairs are bounded at once.
MAX_PAIRS = 1 << 18


class CellWalk:
    """Certificates that a point's nearest triangle is a given one, from its distance.

    For triangle c (``corners`` (M, 3, 3), ``triangles`` (M, 3) node numbers), its
    *ring* is the triangles sharing a node with it (``ring`` (M, W), -1 padding):

    - each ring triangle j lies in the half-space (y - a_c) . w <= o for any unit w
      (a_c c's first corner, o the largest (q - a_c) . w over j's corners q), so
      dist(x, j) >= (x - a_c) . w - o. w is the bisector of the directions from the
      shared node (across the shared edge) to the centroids of c and j, so that the
      bound is large inside c. ``planes`` (M, W, 3), ``offsets`` (M, W); padding w = 0,
      o = -inf (no bound needed);
    - each triangle outside the ring is at least ``separation[c]`` away from c
      (:func:`separations`, capped at ``SEPARATION_CAP`` times c's radius).

    So x at distance d from c is farther than d from every other triangle when all the
    plane bounds exceed d and 2 d < separation[c] (:meth:`certified`); and the nearest
    of c's ring (c included), at distance d' from x, is x's nearest triangle when d' +
    d < separation[c] (the triangles outside are at least separation[c] - d away).
    """

    def __init__(self, corners: np.ndarray, triangles: np.ndarray):
        import scipy.sparse as sp

        m = len(triangles)
        incidence = sp.csr_matrix((np.ones(3 * m), (np.repeat(np.arange(m), 3),
                                                    triangles.ravel())))
        shared = (incidence @ incidence.T).tocsr()
        shared.setdiag(0)
        shared.eliminate_zeros()
        shared.sort_indices()
        counts = np.diff(shared.indptr)
        rows, cols = np.repeat(np.arange(m), counts), shared.indices
        centroids = corners.mean(axis=1)
        self.origin = corners[:, 0]
        spoke = corners - centroids[:, None]
        self.radius = np.sqrt(np.einsum("mvd,mvd->mv", spoke, spoke).max(axis=1))
        # The shared node, or the ends of the shared edge (first and last shared corner
        # of c); the directions to the centroids are taken across that edge.
        mine, theirs = triangles[rows], triangles[cols]
        common = np.stack([(mine[:, u] == theirs[:, 0]) | (mine[:, u] == theirs[:, 1])
                           | (mine[:, u] == theirs[:, 2]) for u in range(3)], axis=1)
        first = np.argmax(common, axis=1)
        last = 2 - np.argmax(common[:, ::-1], axis=1)
        start, end = corners[rows, first], corners[rows, last]
        along = unit_rows(end - start)
        middle = (start + end) / 2.0

        def away(g: np.ndarray) -> np.ndarray:
            d = g - middle
            return unit_rows(d - np.einsum("pd,pd->p", d, along)[:, None] * along)

        w = unit_rows(away(centroids[rows]) - away(centroids[cols]))
        offset = np.einsum("pvd,pd->pv", corners[cols], w) - np.einsum(
            "pd,pd->p", self.origin[rows], w)[:, None]
        offset = np.maximum(np.maximum(offset[:, 0], offset[:, 1]), offset[:, 2])
        width = min(int(counts.max(initial=0)), MAX_WALK_NEIGHBOURS)
        #: Triangles with at most MAX_WALK_NEIGHBOURS neighbours, the ones walked from.
        self.walkable = counts <= MAX_WALK_NEIGHBOURS
        rank = np.arange(len(rows)) - shared.indptr[rows]
        keep = self.walkable[rows]
        self.planes = np.zeros((m, width, 3))
        self.offsets = np.full((m, width), -np.inf)
        self.ring = np.full((m, width), -1, dtype=np.intp)
        self.planes[rows[keep], rank[keep]] = w[keep]
        self.offsets[rows[keep], rank[keep]] = offset[keep]
        self.ring[rows[keep], rank[keep]] = cols[keep]
        self.separation = separations(corners, triangles, centroids, self.radius)

    def margins(self, x: np.ndarray, cell: np.ndarray) -> np.ndarray:
        """Lower bounds (n, W) of the distances from x (n, 3) to the ring triangles of
        ``cell`` (n,) (the plane bounds of the class docstring; +inf on padding)."""
        rel = x - self.origin[cell]
        return np.einsum("nwd,nd->nw", self.planes[cell], rel) - self.offsets[cell]

    def certified(self, x: np.ndarray, cell: np.ndarray, distance: np.ndarray,
                  margin: np.ndarray | None = None) -> np.ndarray:
        """(n,) True where triangle ``cell`` (n,), at ``distance`` (n,) from x (n, 3),
        is provably nearer to x than every other triangle (by more than rounding);
        ``margin`` (n, W) is :meth:`margins` if already computed."""
        margin = self.margins(x, cell) if margin is None else margin
        slack = 1e-10 * self.radius[cell]
        return (self.walkable[cell] & (margin.min(axis=1, initial=np.inf) > distance + slack)
                & (2.0 * distance + slack < self.separation[cell]))

    def nearest(self, x: np.ndarray, start: np.ndarray, flat
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The nearest triangle (n,) of each x (n, 3) where it is proved from the start
        triangles (n,) in at most ``WALK_STEPS`` steps, -1 elsewhere, with the closest
        points (n, 3) and distances (n,) on it (undefined where -1).

        ``flat(x, near)`` with near (n', k) gives the closest points (n', k, 3) and
        distances (n', k) of x (n', 3) on those triangles. Each step tries
        :meth:`certified` on the current triangle c at distance d; else the ring
        triangles whose plane bound does not exceed d (the others are farther than c)
        are measured, and their nearest (or c) at d' is x's nearest when d' + d <
        separation[c] (class docstring); a point whose nearest there is another
        triangle walks on to it.
        """
        n = len(x)
        cell, closest, distance = np.full(n, -1), np.empty_like(x), np.empty(n)
        todo, current = np.arange(n), np.asarray(start)
        for _ in range(WALK_STEPS):
            if not len(todo):
                break
            xs = x[todo]
            point, dist = flat(xs, current[:, None])
            point, dist = point[:, 0], dist[:, 0]
            margin = self.margins(xs, current)
            ok = self.certified(xs, current, dist, margin)
            done = todo[ok]
            cell[done], closest[done], distance[done] = current[ok], point[ok], dist[ok]
            # The ring proves answers nearer than the separation, and leads on from a
            # start within its radius; a point farther off is left to the search.
            rest = ~ok & self.walkable[current] & (
                (dist < self.separation[current]) | (dist < self.radius[current]))
            todo, current, xs = todo[rest], current[rest], xs[rest]
            found, found_point, found_distance = current.copy(), point[rest], dist[rest]
            slack = 1e-10 * self.radius[current]
            row, col = np.nonzero(margin[rest] <= (found_distance + slack)[:, None])
            if len(row):
                other = self.ring[current[row], col]
                pair_point, pair_distance = flat(xs[row], other[:, None])
                # The nearest measured triangle of each row (rows sorted), if nearer.
                order = np.lexsort((pair_distance[:, 0], row))
                first = order[np.r_[True, row[order][1:] != row[order][:-1]]]
                nearer = first[pair_distance[first, 0] < found_distance[row[first]]]
                at = row[nearer]
                found[at], found_distance[at] = other[nearer], pair_distance[nearer, 0]
                found_point[at] = pair_point[nearer, 0]
            ok = found_distance + dist[rest] + slack < self.separation[current]
            done = todo[ok]
            cell[done], closest[done] = found[ok], found_point[ok]
            distance[done] = found_distance[ok]
            walk = ~ok & (found != current)
            todo, current = todo[walk], found[walk]
        return cell, closest, distance


def unit_rows(v: np.ndarray) -> np.ndarray:
    """Rows of v (p, 3) scaled to unit length (zero rows stay zero); as
    :func:`~preshape_cli.geometry.simplices.unit`, with the squared lengths by einsum
    (a reduction over an axis of 3 is slow)."""
    length = np.sqrt(np.einsum("pd,pd->p", v, v))[:, None]
    return np.divide(v, length, out=np.zeros_like(v), where=length > 0)


def size_classes(radius: np.ndarray) -> list[np.ndarray]:
    """The triangles (lists of indices) whose radii lie within a factor sqrt(2) of one
    another, largest first; at most ``MAX_CLASSES`` (the smallest, and zero radii,
    share the last)."""
    top = float(radius.max(initial=0.0))
    if not top > 0:
        return [np.arange(len(radius))]
    ratio = top / np.maximum(radius, top * 2.0 ** (-MAX_CLASSES))
    level = np.minimum(np.floor(2.0 * np.log2(ratio)), MAX_CLASSES - 1).astype(int)
    return [np.flatnonzero(level == k) for k in np.unique(level)]


def close_pairs(centroids: np.ndarray, radius: np.ndarray, cap: np.ndarray):
    """Yields the pairs (i, j) (each (p,), i != j, each unordered pair once) of triangles
    whose bounding spheres about the centroids come within max(cap_i, cap_j) of each
    other, and the arrays of triangles (q,) whose search exceeded ``PAIR_BUDGET`` (as
    (None, cells)). Triangles are grouped by :func:`size_classes`, one k-d tree each."""
    from scipy.spatial import cKDTree

    classes = size_classes(radius)
    trees = [cKDTree(centroids[c]) for c in classes]
    largest = [float(radius[c].max()) for c in classes]
    caps = [float(cap[c].max()) for c in classes]
    for a, cells_a in enumerate(classes):
        for b in range(a, len(classes)):
            cells_b = classes[b]
            limit = max(caps[a], caps[b]) + largest[a] + largest[b]
            count = trees[a].count_neighbors(trees[b], limit)
            if count > PAIR_BUDGET * (len(cells_a) + len(cells_b)):
                yield None, np.concatenate([cells_a, cells_b])
                continue
            found = trees[a].sparse_distance_matrix(trees[b], limit, output_type="ndarray")
            i, j = cells_a[found["i"]], cells_b[found["j"]]
            keep = found["v"] <= np.maximum(cap[i], cap[j]) + radius[i] + radius[j]
            if a == b:
                keep &= i < j
            yield i[keep], j[keep]


def separations(corners: np.ndarray, triangles: np.ndarray, centroids: np.ndarray,
                radius: np.ndarray) -> np.ndarray:
    """Lower bounds (M,) of the distance from each triangle to every triangle sharing no
    node with it, capped at ``SEPARATION_CAP`` times its radius (-inf for the triangles
    of a class pair over the budget, :func:`close_pairs`).

    For a pair (i, j) the bound is the largest of the gap of the bounding spheres about
    the centroids and the gaps of the projections of the two triangles onto the unit
    axes w: the line of the centroids, both normals and the six in-plane edge normals
    (|y - z| >= (y - z) . w >= min_j q . w - max_i p . w for y in j, z in i, and the
    same with i and j swapped). For two triangles in one plane the edge normals separate
    them exactly (planar SAT); on a curved surface nearly so.
    """
    cap = SEPARATION_CAP * radius
    separation = cap.copy()
    a, b, c = np.swapaxes(corners, 0, 1)
    normals = unit(cross(b - a, c - a))
    # (M, 3, 3): the in-plane normals of the edges (a, b), (b, c), (c, a).
    edges = np.stack([unit(cross(normals, q - p)) for p, q in ((a, b), (b, c), (c, a))],
                     axis=1)
    for i, j in close_pairs(centroids, radius, cap):
        if i is None:
            separation[j] = -np.inf
            continue
        for part in np.array_split(np.arange(len(i)), max(1, -(-len(i) // MAX_PAIRS))):
            pi, pj = i[part], j[part]
            ti, tj = triangles[pi], triangles[pj]
            share = np.zeros(len(pi), dtype=bool)
            for u in range(3):
                for v in range(3):
                    share |= ti[:, u] == tj[:, v]
            pi, pj = pi[~share], pj[~share]
            between = centroids[pj] - centroids[pi]
            length = np.sqrt(np.einsum("pd,pd->p", between, between))
            axes = np.concatenate([(between / np.maximum(length, 1e-300)[:, None])[:, None],
                                   normals[pi][:, None], normals[pj][:, None], edges[pi],
                                   edges[pj]], axis=1)
            bound = np.maximum(length - radius[pi] - radius[pj],
                               projection_gap(corners[pi], corners[pj], axes))
            np.minimum.at(separation, pi, bound)
            np.minimum.at(separation, pj, bound)
    return separation


def projection_gap(first: np.ndarray, second: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """The largest gap (p,) between the projections of triangles ``first`` and
    ``second`` (p, 3, 3) onto any of the axes (p, a, 3): max over the axes of
    max(min second . w - max first . w, min first . w - max second . w). Coordinates
    one at a time on contiguous (p,) rows (the reductions over axes of 3 are slow)."""
    one = np.ascontiguousarray(first.transpose(1, 2, 0))  # (corner, coordinate, p)
    two = np.ascontiguousarray(second.transpose(1, 2, 0))
    gap = np.full(len(first), -np.inf)
    for w in np.ascontiguousarray(axes.transpose(1, 2, 0)):  # (3, p) each
        on_one = [t[0] * w[0] + t[1] * w[1] + t[2] * w[2] for t in one]
        on_two = [t[0] * w[0] + t[1] * w[1] + t[2] * w[2] for t in two]
        low_one = np.minimum(np.minimum(on_one[0], on_one[1]), on_one[2])
        high_one = np.maximum(np.maximum(on_one[0], on_one[1]), on_one[2])
        low_two = np.minimum(np.minimum(on_two[0], on_two[1]), on_two[2])
        high_two = np.maximum(np.maximum(on_two[0], on_two[1]), on_two[2])
        gap = np.maximum(gap, np.maximum(low_two - high_one, low_one - high_two))
    return gap


def next_hints(hint: np.ndarray | None, cell: np.ndarray, distance: np.ndarray,
               radius: np.ndarray) -> np.ndarray:
    """The cells (n,) the next projection of as many points starts from: the cells
    found (n,), except where a point was farther from its cell than the cell's radius
    (M,) (a wild line-search trial, far off the surface): those keep their start
    ``hint`` (n,), the cell of an earlier, saner point (the accepted iterate's, which
    the next trials come back towards)."""
    if hint is None:
        return cell.copy()
    return np.where(distance <= radius[cell], cell, hint)
