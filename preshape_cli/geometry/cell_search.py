"""Which cell of a triangulation (or polygon) is nearest to each of many points.

:class:`CellTree` searches a KD-tree of samples of the cells (with the cells too big to
sample as candidates of every query); :class:`~preshape_cli.geometry.cell_walk.CellWalk`
proves from a start triangle per point which triangle is its nearest, so that most
nodes of a descent skip the search (:func:`searched_from` combines both). Used by the
projectors
onto the input triangulation (:class:`~preshape_cli.domain.surface.SurfaceProjector`) and onto
the smooth reconstruction (:class:`~preshape_cli.domain.reconstruction.patches.SmoothSurface`).
"""

from __future__ import annotations

import numpy as np

from preshape_cli.geometry.cell_walk import next_hints

#: Samples per cell on average at most (plus ``SAMPLE_SPARE``): a far-away node of a
#: damaged mesh must not make millions of them; beyond, the biggest cells get fewer
#: pieces and the search only widens more.
SAMPLE_BUDGET = 4
SAMPLE_SPARE = 10_000
#: At most this many cells are candidates of every query (``CellTree.big``).
MAX_BIG = 64
#: At most this many (point, candidate cell) pairs are evaluated at once.
MAX_PAIRS = 1 << 18
#: Searches per point at most: k, 4 k, 16 k nearest samples (``CellTree.nearest``).
MAX_ROUNDS = 3
#: Work of all widenings at most this many times the first search's (pairs).
MAX_WORK = 4


def level_cap(wanted: np.ndarray, k: int, budget: int) -> float:
    """The largest integer cap c >= 1 with sum(min(wanted, c)^k) <= budget (bisection)."""
    lo, hi = 1.0, float(wanted.max())
    if np.sum(np.minimum(wanted, hi) ** k) <= budget:
        return hi
    while hi - lo > 1:
        mid = np.floor((lo + hi) / 2)
        if np.sum(np.minimum(wanted, mid) ** k) <= budget:
            lo = mid
        else:
            hi = mid
    return lo


class CellTree:
    """A KD-tree of sample points of cells with a bound on what each sample stands for.

    Cell j (corners (k+1, d), reach r_j = max distance from its centroid to a corner,
    plus ``extra[j]`` for a curved patch that leaves the flat cell by at most extra[j])
    is cut into L_j^k similar pieces (L_j = ceil(r_j / r0), r0 = 1.5 times the median
    r_j, capped by :func:`level_cap` to a budget of samples), and the centroid of each
    piece is a sample of j; every point of cell j is within
    ``reach`` = max_j (r_j / L_j + extra_j) <= r0 + max extra of one of j's samples. Big
    or sliver cells thus get more samples instead of inflating the bound for all.
    """

    def __init__(self, corners: np.ndarray, extra: np.ndarray | None = None):
        from scipy.spatial import cKDTree

        m, k1, _ = corners.shape
        centroids = corners.mean(axis=1)
        radius = np.linalg.norm(corners - centroids[:, None], axis=2).max(axis=1)
        extra = np.zeros(m) if extra is None else extra
        r0 = max(1.5 * float(np.median(radius)), 1e-300)
        wanted = np.clip(np.nan_to_num(np.ceil(radius / r0 - 1e-9)), 1, 1e6)
        level = np.minimum(wanted, level_cap(wanted, k1 - 1, SAMPLE_BUDGET * m + SAMPLE_SPARE))
        level = level.astype(int)
        piece = radius / level + extra  # what one sample of each cell stands for
        # Cells whose samples would still stand for far more than typical (a spike, a
        # far-away node, a patch leaving its flat cell a lot) are always candidates
        # instead of inflating the reach of all, when there are at most MAX_BIG.
        big = np.flatnonzero(piece > 2 * (r0 + float(np.median(extra))))
        #: Searches per point: one on a badly damaged mesh (more big cells than MAX_BIG:
        #: the reach is then no bound worth searching by, and no cell is always tried).
        self.rounds = MAX_ROUNDS if len(big) <= MAX_BIG else 1
        if len(big) > MAX_BIG:  # and the centroids alone are the samples
            big, level = big[:0], np.ones(m, dtype=int)
            piece = radius + extra
        self.big = np.sort(big)
        small = np.ones(m, dtype=bool)
        small[self.big] = False
        if not small.any():  # every cell is big: one sample each, they are all candidates
            small[:] = True
        samples, owners = [], []
        for L in np.unique(level[small]):
            cells = np.flatnonzero(small & (level == L))
            if k1 == 2:
                weights = (np.arange(L) + 0.5)[:, None] / L * np.array([-1.0, 1.0]) + [1.0, 0.0]
            else:
                up = [(i + 1 / 3, j + 1 / 3) for i in range(L) for j in range(L - i)]
                down = [(i + 2 / 3, j + 2 / 3) for i in range(L - 1) for j in range(L - 1 - i)]
                uv = np.array(up + down) / L
                weights = np.column_stack([1.0 - uv.sum(axis=1), uv])
            pieces = np.einsum("sv,mvd->msd", weights, corners[cells])
            samples.append(pieces.reshape(-1, corners.shape[2]))
            owners.append(np.repeat(cells, len(weights)))
        self.owner = np.concatenate(owners)
        self.tree = cKDTree(np.concatenate(samples))
        self.reach = float(piece[small].max())
        #: The same bound for the flat cells (without ``extra``).
        self.flat_reach = float((radius / level)[small].max())
        self.n_cells = m
        #: Each cell's largest distance from its centroid to a corner (M,).
        self.radius = radius

    def start(self, x: np.ndarray) -> np.ndarray:
        """The owner (n,) of each point's nearest sample: a cell near x (n, d) to walk
        from (:func:`searched_from`); -1 where no sample is within twice the reach (x
        more than a cell's size off the cells: no walk would prove its answer, and the
        bound keeps the query of such points cheap)."""
        _, sample = self.tree.query(x, k=1, distance_upper_bound=2.0 * self.reach)
        found = sample < self.tree.n
        return np.where(found, self.owner[np.minimum(sample, self.tree.n - 1)], -1)

    def nearest(self, x: np.ndarray, candidates: int, exact
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The closest point of x (n, d) over all cells.

        ``exact(x_sub, near)`` with near (n', k) cell indices returns the closest points
        (n', k, d) on those cells and their distances (n', k) (inf for a cell that
        provably cannot win). The candidates are the owners of the k nearest samples
        and the ``big`` cells. Any other cell is at distance >= |x - s_k| - reach from
        x; the search widens (k -> 4 k) for the points where that bound does not
        exclude every other cell, so the answer is the exact closest cell; once k
        reaches the number of samples, all cells are tried. At most ``MAX_ROUNDS``
        searches (up to 16 k samples), one on a badly damaged mesh (more than ``MAX_BIG``
        cells far bigger than the median, nodes far away), and no widening that would
        take the work beyond ``MAX_WORK`` times the first search's: the answer is then
        the closest over the candidates searched. Points go
        in chunks of at most ``MAX_PAIRS`` (point, candidate) pairs. Returns closest (n,
        d), distance (n,), cell (n,).
        """
        n = len(x)
        closest = np.empty_like(x)
        distance = np.empty(n)
        cell = np.empty(n, dtype=int)
        todo = np.arange(n)
        k = min(candidates, self.tree.n)
        budget, spent = None, 0
        for _ in range(self.rounds):
            everything = k >= self.tree.n or k + len(self.big) >= self.n_cells
            width = self.n_cells if everything else k + len(self.big)
            if budget is None:
                budget = MAX_WORK * len(todo) * width
            elif spent + len(todo) * width > budget:
                break  # a mesh where most cells are far too big: no bound worth it
            spent += len(todo) * width
            unresolved = []
            for chunk in np.array_split(todo, max(1, -(-len(todo) * width // MAX_PAIRS))):
                if everything:
                    near = np.broadcast_to(np.arange(self.n_cells), (len(chunk), self.n_cells))
                else:
                    sample_distance, near = self.tree.query(x[chunk], k=k)
                    near = self.owner[near.reshape(len(chunk), k)]
                    near = np.concatenate([near, np.broadcast_to(self.big, (len(chunk),
                                                                            len(self.big)))],
                                          axis=1)
                points, dist = exact(x[chunk], near)
                best = np.argmin(dist, axis=1)
                rows = np.arange(len(chunk))
                closest[chunk] = points[rows, best]
                distance[chunk] = dist[rows, best]
                cell[chunk] = near[rows, best]
                if not everything:
                    far = sample_distance.reshape(len(chunk), k)[:, -1]
                    unresolved.append(chunk[far - self.reach < distance[chunk]])
            if everything or not unresolved:
                break
            todo = np.concatenate(unresolved)
            if not len(todo):
                break
            k = min(4 * k, self.tree.n)
        return closest, distance, cell


def searched_from(x: np.ndarray, hint: np.ndarray | None, walked, tree: CellTree,
                  candidates: int, exact) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest points (n, d), distances (n,) and cells (n,) of x (n, d).

    ``walked(x, start)`` -> (ok (n,) bool, closest (ok, d), distance (ok,), cell (ok,))
    answers the points whose answer it proves from start cells (n,): first from their
    hint cells (n,) (None: none), then from the owner of their nearest sample
    (:meth:`CellTree.start`: a point that moved too far for its hint, or has none, but
    lies near the surface); :meth:`CellTree.nearest` answers the others. Without
    ``walked`` (None), :meth:`CellTree.nearest` answers all."""
    n = len(x)
    closest, distance, cell = np.empty_like(x), np.empty(n), np.full(n, -1)
    if walked is not None:
        rest = np.arange(n)
        for start in ([] if hint is None else [hint]) + [None]:
            if not len(rest):
                break
            if start is None:
                start = tree.start(x[rest])
                rest, start = rest[start >= 0], start[start >= 0]
            ok, closest_ok, distance_ok, cell_ok = walked(x[rest], start)
            done = rest[ok]
            closest[done], distance[done], cell[done] = closest_ok, distance_ok, cell_ok
            rest = rest[~ok]
    rest = np.flatnonzero(cell < 0)
    if len(rest):
        closest[rest], distance[rest], cell[rest] = tree.nearest(x[rest], candidates, exact)
    return closest, distance, cell


class Projections:
    """What a projector keeps of its last projection of n points: the points x (n, d),
    their closest points (n, d), distances (n,) and cells (n,), and the cell each starts
    from next time (``hint``, :func:`~preshape_cli.geometry.cell_walk.next_hints` with
    the cells' ``radius`` (M,)).

    :meth:`project` searches only the rows that changed since (a line search's repair
    retries the same step with a few nodes held: the other rows are the same points,
    and get the same answers back).

    :meth:`anchor` keeps the last projection as points known to lie on the surface (a
    descent's accepted iterate). A search that is not exact (a damaged mesh, where the
    tree's work is capped, or a patch that bulges far from its flat triangle) may put x
    on a farther point than such a known one; then ``refine(x', cells')`` ->
    (closest, distance) on the anchor's cells answers, or the anchor point itself when
    that is nearer still. So a projection is never farther from x than the anchor,
    and trial points near the iterate project near it: ``P(X - t D) -> X`` as t -> 0,
    the line search's premise (a jump there makes every short step fail).
    """

    def __init__(self, radius: np.ndarray):
        self.radius = radius
        self.x = self.closest = self.distance = self.cell = self.hint = None
        self.anchored: tuple[np.ndarray, np.ndarray] | None = None

    def anchor(self) -> None:
        """Keep the last projection's closest points and cells as the anchor."""
        if self.closest is not None:
            self.anchored = (self.closest.copy(), self.cell.copy())

    def project(self, x: np.ndarray, search, refine=None) -> tuple[np.ndarray, np.ndarray]:
        """Closest points (n, d) and distances (n,) of x (n, d) by ``search(x', hint')``
        -> (closest, distance, cell) for the rows that changed, from their hints (None:
        all rows, the first time or for another number of points); no farther than the
        anchor (class docstring) where ``refine`` is given."""
        if self.x is None or self.x.shape != x.shape:
            closest, distance, cell = search(x, None)
            self.hint = next_hints(None, cell, distance, self.radius)
            changed = np.arange(len(x))
        else:
            changed = np.flatnonzero((x != self.x).any(axis=1))
            closest, distance, cell = self.closest.copy(), self.distance.copy(), self.cell.copy()
            if len(changed):
                hint = self.hint[changed]
                closest[changed], distance[changed], cell[changed] = search(x[changed], hint)
                self.hint[changed] = next_hints(hint, cell[changed], distance[changed],
                                                self.radius)
        if refine is not None and self.anchored is not None and len(changed):
            self._bound_by_anchor(x, changed, closest, distance, cell, refine)
        self.x, self.closest, self.distance, self.cell = x.copy(), closest, distance, cell
        return closest, distance

    def _bound_by_anchor(self, x, rows, closest, distance, cell, refine) -> None:
        """Where the answer of a row (of ``rows``) is farther from x than its anchor
        point, the nearer of ``refine`` on the anchor's cell and the anchor point
        (in place)."""
        points, cells = self.anchored
        if len(points) != len(x):
            return
        known = np.linalg.norm(x[rows] - points[rows], axis=1)
        rows = rows[distance[rows] > known * (1.0 + 1e-12) + 1e-300]
        if not len(rows):
            return
        known = np.linalg.norm(x[rows] - points[rows], axis=1)
        refined, refined_distance = refine(x[rows], cells[rows])
        better = refined_distance < known
        closest[rows] = np.where(better[:, None], refined, points[rows])
        distance[rows] = np.where(better, refined_distance, known)
        cell[rows] = cells[rows]
