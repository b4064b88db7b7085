"""Unit normals at the corners of a triangulation, for the smooth surface patches
(:mod:`preshape_cli.domain.reconstruction.patches`) and the creases of tracked surfaces.

A corner's normal is a weighted sum over its *fan*: the triangles around its vertex
joined across smooth edges (facet normals turning by at most ``feature_angle``); an edge
between two fans is a feature edge. ``"max"`` weights e1 x e2 / (|e1|^2 |e2|^2) (Max
1999, "Weights for computing vertex normals from facet normals": exact for vertices on
a sphere), ``"angle"`` weights the corner angle, ``"fit"`` refines Max's normal by a
polynomial height field fitted to the fan's rings (:func:`fitted_normals`).
"""

from __future__ import annotations

import math

import numpy as np

from preshape_cli.geometry.simplices import cross, unit
from preshape_cli.geometry.topology import connected_components, paired_rows

NORMAL_WEIGHTS = ("fit", "max", "angle")


def corner_fans(start: np.ndarray, r1: np.ndarray, r2: np.ndarray, m: int) -> np.ndarray:
    """Fan label (3 M,) of each corner (row 3 m + i: vertex i of triangle m): corners of
    one vertex joined across the smooth edges given as edge-row pairs ``r1``, ``r2``
    (row 3 m + i is edge (i, i+1) of triangle m, ``start`` (3 M,) its first vertex)."""
    end1 = (r1 // 3) * 3 + (r1 % 3 + 1) % 3  # corner of the edge's end vertex
    end2 = (r2 // 3) * 3 + (r2 % 3 + 1) % 3
    same = start[r1] == start[r2]  # inconsistent orientation: match by vertex anyway
    a = np.concatenate([r1, end1])
    b = np.concatenate([np.where(same, r2, end2), np.where(same, end2, r2)])
    return connected_components(3 * m, a, b)[1]


def corner_normals(points: np.ndarray, triangles: np.ndarray, feature_angle: float = 40.0,
                   weights: str = "max") -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (M, 3, 3) at the corners of each triangle, and (M, 3) bool: edge
    (i, i+1) is a feature edge.

    A corner's normal is the weighted sum over its *fan*: the corners of the same vertex
    connected through edges whose two facet normals turn by at most ``feature_angle``
    (connected components of that corner graph). Weights (module docstring): ``max``
    e1 x e2 / (|e1|^2 |e2|^2), ``angle`` angle(e1, e2) n_facet; ``fit``: Max's normal
    refined by :func:`fitted_normals`.
    """
    if weights not in NORMAL_WEIGHTS:
        raise ValueError(f"weights must be one of {NORMAL_WEIGHTS}, not {weights!r}")
    fit = weights == "fit"
    weights = "max" if fit else weights
    m = len(triangles)
    corners = points[triangles]  # (M, 3, 3)
    e1 = np.roll(corners, -1, axis=1) - corners  # P_{i+1} - P_i
    e2 = np.roll(corners, -2, axis=1) - corners  # P_{i+2} - P_i
    products = cross(e1, e2)
    facet = unit(products[:, 0])
    if weights == "max":
        w = products / (np.einsum("mcd,mcd->mc", e1, e1)
                     * np.einsum("mcd,mcd->mc", e2, e2))[:, :, None]
    else:
        cos = np.einsum("mcd,mcd->mc", unit(e1), unit(e2))
        w = np.arccos(np.clip(cos, -1.0, 1.0))[:, :, None] * facet[:, None]
    # Edges: row 3 m + i is edge (i, i+1) of triangle m.
    start = triangles.reshape(-1)
    end = np.roll(triangles, -1, axis=1).reshape(-1)
    pairs = paired_rows(np.sort(np.column_stack([start, end]), axis=1))
    r1, r2 = pairs.first, pairs.second
    smooth = (np.einsum("nd,nd->n", facet[r1 // 3], facet[r2 // 3])
              >= math.cos(math.radians(feature_angle)))
    feature = pairs.counts[pairs.inverse] > 2  # non-manifold edges
    feature[r1[~smooth]] = feature[r2[~smooth]] = True
    fan = corner_fans(start, r1[smooth], r2[smooth], m)
    flat_w = w.reshape(-1, 3)
    summed = np.stack([np.bincount(fan, weights=flat_w[:, j]) for j in range(3)], axis=1)
    fan_normals = unit(summed)
    if fit:
        fan_normals = fitted_normals(points, triangles, fan, fan_normals)
    normals = fan_normals[fan].reshape(m, 3, 3)
    # Orientation: a fan's normal points to the side of its facets.
    flip = np.einsum("mcd,md->mc", normals, facet) < 0
    normals[flip] *= -1.0
    return normals, feature.reshape(m, 3)


#: Exponents (i, j) of the height fields z = sum c_ij a^i b^j of :func:`fitted_normals`
#: (no constant: through the node): quartic, and cubic for fans with fewer neighbours.
QUARTIC_TERMS = np.array([(i, d - i) for d in range(1, 5) for i in range(d, -1, -1)])
CUBIC_TERMS = QUARTIC_TERMS[:9]
#: A fan's quartic fit reaches 3 rings of triangles when no chord from its node to
#: those nodes leaves the first normal's tangent plane by more than this slope (a height
#: field still describes the surface there), else 2 rings.
WIDE_SLOPE = 0.5


def fitted_normals(points: np.ndarray, triangles: np.ndarray, fan: np.ndarray,
                   first: np.ndarray) -> np.ndarray:
    """Fan normals (F, 3) from a polynomial height field fitted to each fan's rings.

    For fan f at node p with first normal n0 (``first``, (F, 3)) and a tangent frame
    (t1, t2): the nodes q of its rings (the triangles of the fan, then those sharing a
    node with them, ..., never across a feature: fans only join through smooth edges)
    give (a, b, z) = ((q - p).t1, (q - p).t2, (q - p).n0) / s (s: their RMS distance);
    the least-squares z = sum c_ij a^i b^j has slope (c_10, c_01), the normal is
    unit(n0 - c_10 t1 - c_01 t2). A quartic on 3 rings (2 where the surface turns
    too much for a height field over 3, ``WIDE_SLOPE``) where there are at least 20
    nodes and the fit is well conditioned, else a cubic on 2 rings (at least 12 nodes),
    else ``first``: the quartic where it can be fitted has a smaller largest normal
    error than a cubic on 2 rings everywhere (``bench/reconstruct_accuracy.py``).
    ``fan`` (3 M,) is the fan of each corner (row 3 m + i).
    """
    import scipy.sparse as sp

    m, n, f = len(triangles), len(points), len(first)
    corner_rows = np.arange(3 * m)
    fan_triangle = sp.csr_matrix((np.ones(3 * m), (fan, corner_rows // 3)), shape=(f, m))
    triangle_node = sp.csr_matrix((np.ones(3 * m), (corner_rows // 3, triangles.ravel())),
                                  shape=(m, n))
    node_of_fan = np.empty(f, dtype=int)
    node_of_fan[fan] = triangles.ravel()
    helper = np.where(np.abs(first[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = unit(cross(first, helper))
    t2 = cross(first, t1)
    step = (fan_triangle.T @ fan_triangle).tocsr()  # triangles sharing a fan
    two = (fan_triangle @ step).tocsr()  # fan -> its 2 rings of triangles
    three = two @ step

    def ring(reach):
        """(fan, node) pairs of the rings ``reach`` (F x M), without the fan's own node."""
        nodes = (reach @ triangle_node).tocoo()
        keep = nodes.col != node_of_fan[nodes.row]
        return nodes.row[keep], nodes.col[keep]

    rows2, cols2 = ring(two)
    rows3, cols3 = ring(three)
    rel = points[cols3] - points[node_of_fan[rows3]]
    normal = first[rows3]
    z = np.einsum("kd,kd->k", rel, normal)
    rel -= z[:, None] * normal  # the tangential part
    slope = np.abs(z) / np.maximum(np.sqrt(np.einsum("kd,kd->k", rel, rel)), 1e-300)
    wide = np.bincount(rows3, weights=slope > WIDE_SLOPE, minlength=f) == 0
    pick3, pick2 = wide[rows3], ~wide[rows2]
    rows = np.concatenate([rows3[pick3], rows2[pick2]])
    cols = np.concatenate([cols3[pick3], cols2[pick2]])
    out = first.copy()
    done = height_fit_normals(points, node_of_fan, first, t1, t2, rows, cols,
                              QUARTIC_TERMS, 20, out)
    rest = ~done[rows2]
    height_fit_normals(points, node_of_fan, first, t1, t2, rows2[rest], cols2[rest],
                       CUBIC_TERMS, 12, out)
    return out


#: Pairs of :func:`height_fit_normals` at once (whole fans): the arrays of a block stay
#: in the cache.
FIT_BLOCK = 1 << 16


def height_fit_normals(points: np.ndarray, node_of_fan: np.ndarray, n0: np.ndarray,
                       t1: np.ndarray, t2: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                       terms: np.ndarray, min_neighbours: int, out: np.ndarray
                       ) -> np.ndarray:
    """The height-field normals of :func:`fitted_normals` for the fans f that have at
    least ``min_neighbours`` pairs (rows == f, node cols) and a well-conditioned fit
    (condition number below 1e10) over ``terms`` (T, 2), written into ``out`` (F, 3);
    returns that mask (F,). The Gram matrices (F, T, T) are summed moment by moment
    (bincount), for blocks of whole fans of about ``FIT_BLOCK`` pairs."""
    f = len(n0)
    if np.any(rows[1:] < rows[:-1]):
        order = np.argsort(rows, kind="stable")
        rows, cols = rows[order], cols[order]
    # Gram entry (i, j) is the moment sum a^(i_a + j_a) b^(i_b + j_b) over the fan's
    # pairs: one bincount per distinct exponent pair (42 for the quartic, not 105).
    moments, entry = np.unique((terms[:, None] + terms[None]).reshape(-1, 2), axis=0,
                               return_inverse=True)
    start = np.searchsorted(rows, np.arange(f + 1))  # pairs of fan i: start[i]:start[i+1]
    ok = np.zeros(f, dtype=bool)
    low = 0
    while low < f:
        high = max(low + 1, int(np.searchsorted(start, start[low] + FIT_BLOCK, "right")) - 1)
        high = min(high, f)
        block = slice(start[low], start[high])
        ok[low:high] = _fit_block(points, node_of_fan[low:high], n0[low:high], t1[low:high],
                                  t2[low:high], rows[block] - low, cols[block], terms,
                                  moments, entry, min_neighbours, out[low:high])
        low = high
    return ok


def _fit_block(points, node, n0, t1, t2, rows, cols, terms, moments, entry,
               min_neighbours, out) -> np.ndarray:
    """:func:`height_fit_normals` on fans 0 .. f-1 of a block (``rows`` local)."""
    f, t = len(n0), len(terms)
    count = np.bincount(rows, minlength=f)
    rel = points[cols] - points[node[rows]]
    scale = np.sqrt(np.bincount(rows, weights=np.einsum("kd,kd->k", rel, rel), minlength=f)
                    / np.maximum(count, 1))
    rel = rel / np.maximum(scale[rows], 1e-300)[:, None]
    a = np.einsum("kd,kd->k", rel, t1[rows])
    b = np.einsum("kd,kd->k", rel, t2[rows])
    z = np.einsum("kd,kd->k", rel, n0[rows])
    powers_a, powers_b = [np.ones_like(a)], [np.ones_like(b)]
    for _ in range(int(moments.max())):
        powers_a.append(powers_a[-1] * a)
        powers_b.append(powers_b[-1] * b)
    summed = np.stack([np.bincount(rows, weights=powers_a[i] * powers_b[j], minlength=f)
                       for i, j in moments], axis=1)  # (f, moments)
    gram = summed[:, entry.reshape(-1)].reshape(f, t, t)
    rhs = np.stack([np.bincount(rows, weights=powers_a[i] * powers_b[j] * z, minlength=f)
                    for i, j in terms], axis=1)
    ok = count >= min_neighbours
    if ok.any():
        eigenvalues = np.linalg.eigvalsh(gram[ok])  # ascending; the Gram matrix is symmetric
        ok[ok] = eigenvalues[:, 0] > 1e-10 * eigenvalues[:, -1]
    if ok.any():
        coef = np.linalg.solve(gram[ok], rhs[ok][:, :, None])[:, :, 0]
        out[ok] = unit(n0[ok] - coef[:, :1] * t1[ok] - coef[:, 1:2] * t2[ok])
    return ok
