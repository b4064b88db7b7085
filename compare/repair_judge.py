"""The measures of the repair comparison (docs/COMPARE.md, "Repair"), one judge for
every tool: numpy and scipy only, like compare/judge.py (nothing of preshape_cli).

IN is points0 (N0, d) with cells0 (M0, k+1), OUT is points (N, d) with cells (M, k+1);
a tool that kept the connectivity has N = N0 and cells = cells0, but the measures do
not need it (a row whose tool changed the cells is measured all the same and says so).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .judge import (
    _point_segment_distance,
    _point_triangle_distance,
    angles,
    boundary_facets,
    signed_volumes,
)


def folded(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Boolean (M,): cells (k = d) folded over a neighbour, whatever their numbering.

    Two cells that share a facet must lie on opposite sides of it: the facet is folded
    when the opposite vertices of both lie on the same side (or on it); a facet of more
    than two cells is folded too. Marked are the cells with more folded than unfolded
    shared facets, or, when there is none, every cell with a folded facet (the rule of
    preshape's ``folded_cells``, written again here so that the judge does not use the
    code it judges).
    """
    m, k1 = cells.shape
    local = np.array([[j for j in range(k1) if j != i] for i in range(k1)])
    facets = np.sort(cells[:, local].reshape(-1, k1 - 1), axis=1)  # (M (k+1), k)
    opposite = cells.reshape(-1)  # vertex i of a cell is opposite its facet i
    side = np.sign(signed_volumes(points, np.column_stack([facets, opposite])))
    order = np.lexsort(facets.T[::-1])
    ordered = facets[order]
    starts = np.flatnonzero(np.r_[True, (ordered[1:] != ordered[:-1]).any(axis=1)])
    sizes = np.diff(np.r_[starts, len(facets)])
    two = starts[sizes == 2]
    pairs = np.column_stack([order[two], order[two + 1]])
    same = side[pairs[:, 0]] * side[pairs[:, 1]] >= 0
    many = order[np.repeat(sizes > 2, sizes)]
    bad = (np.bincount(pairs[same].ravel() // k1, minlength=m)
           + np.bincount(many // k1, minlength=m))
    good = np.bincount(pairs[~same].ravel() // k1, minlength=m)
    marked = bad > good
    return marked if marked.any() or not bad.any() else bad > 0


def normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unit normals (M, 3) of triangles in 3D, in their node order (0 for a
    degenerate triangle)."""
    p = points[triangles]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def flipped(points0, points, triangles) -> np.ndarray:
    """Boolean (M,): surface triangles whose normal turned by 90 degrees or more from
    the same triangle's normal in IN (the folds of a surface: none in IN itself)."""
    return np.einsum("md,md->m", normals(points0, triangles), normals(points, triangles)) <= 0


def triangle_angles(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Angles (M, 3) of triangles in 2D or 3D, degrees."""
    p = points[triangles]
    out = []
    for i in range(3):
        a = p[:, (i + 1) % 3] - p[:, i]
        b = p[:, (i + 2) % 3] - p[:, i]
        norms = np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1)
        cos = np.divide(np.einsum("md,md->m", a, b), norms, out=np.ones(len(p)),
                        where=norms > 0)
        out.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.stack(out, axis=1)


def smallest_angle(points, cells, bad: np.ndarray) -> float:
    """Smallest angle (triangles) or dihedral angle (tetrahedra) in degrees over the
    cells not marked in ``bad`` (M,) (a folded cell's angles say nothing); NaN when
    every cell is marked."""
    keep = cells[~bad]
    if not len(keep):
        return float("nan")
    if cells.shape[1] == 3:
        return float(triangle_angles(points, keep).min())
    return float(angles(points, keep).min())


def _distance(x, corners):
    """Distance from x (P, d) to simplices corners (P, K, k, d), segments (k = 2) or
    triangles (k = 3) -> (P, K)."""
    if corners.shape[2] == 2:
        return _point_segment_distance(x, corners[:, :, 0], corners[:, :, 1])
    return _point_triangle_distance(x, corners[:, :, 0], corners[:, :, 1], corners[:, :, 2])


def distance_to_simplices(x, corners, candidates: int = 16) -> np.ndarray:
    """Distance of points x (P, d) from the nearest of the simplices corners (F, k, d)
    (segments or triangles), (P,), exact: the ``candidates`` simplices with the nearest
    centroids give an upper bound u, then every simplex whose centroid is within u
    plus the largest centroid-to-vertex distance is measured (long slivers included)."""
    centroids = corners.mean(axis=1)
    reach = float(np.linalg.norm(corners - centroids[:, None], axis=2).max())
    tree = cKDTree(centroids)
    _, near = tree.query(x, k=min(candidates, len(corners)))
    bound = _distance(x, corners[near.reshape(len(x), -1)]).min(axis=1)
    exact = bound.copy()
    for i, found in enumerate(tree.query_ball_point(x, bound + reach)):
        exact[i] = _distance(x[i : i + 1], corners[found][None]).min()
    return exact


def boundary_deviation(points0, cells0, points, cells) -> float:
    """Largest distance of OUT's boundary nodes from IN's boundary, over IN's
    bounding-box diagonal. For a standalone surface: of every node of OUT from IN's
    triangles."""
    diagonal = float(np.linalg.norm(points0.max(axis=0) - points0.min(axis=0)))
    if cells0.shape[1] == 3 and points0.shape[1] == 3:
        return float(distance_to_simplices(points, points0[cells0]).max() / diagonal)
    x = points[np.unique(boundary_facets(cells))]
    return float(distance_to_simplices(x, points0[boundary_facets(cells0)]).max() / diagonal)


def same_simplices(cells0: np.ndarray, cells: np.ndarray) -> bool:
    """True when both hold the same simplices (as sets of nodes), in any order."""
    if cells.shape != cells0.shape:
        return False
    a, b = np.sort(cells0, axis=1), np.sort(cells, axis=1)
    return bool(np.array_equal(a[np.lexsort(a.T[::-1])], b[np.lexsort(b.T[::-1])]))


def judge_repair(points0, cells0, points, cells) -> dict:
    """Every measure of one repair row: folded cells (flipped triangles on a surface)
    in IN and OUT, the smallest angle (dihedral for tetrahedra) of the cells not
    folded in IN and OUT, the boundary deviation of OUT, and whether the tool kept
    the nodes and cells."""
    surface = cells0.shape[1] == 3 and points0.shape[1] == 3
    kept = len(points) == len(points0) and same_simplices(cells0, cells)
    if surface:
        bad0 = np.zeros(len(cells0), bool)
        bad = flipped(points0, points, cells) if kept else np.zeros(len(cells), bool)
    else:
        bad0, bad = folded(points0, cells0), folded(points, cells)
    return {
        "kept": kept,
        "folded_before": int(bad0.sum()), "folded_after": int(bad.sum()),
        "angle_before": smallest_angle(points0, cells0, bad0),
        "angle_after": smallest_angle(points, cells, bad),
        "boundary_deviation": boundary_deviation(points0, cells0, points, cells),
    }
