"""One judge for every row of the comparison (docs/COMPARE.md).

It reads the input mesh IN and a relocated mesh OUT (same nodes, same cells) and
measures them with numpy/scipy/meshio only: nothing here comes from preshape_cli,
so preshape is judged by the same code as gmsh, mmg and MFEM TMOP.

Notation: N nodes, M cells, k = d the dimension, cells (M, d+1) node indices,
X0 (N, d) the input positions, X (N, d) the output positions, |C0| and |C| the
signed cell volumes of IN and OUT, q the target expression.

The paper's functional (Luft & Schulz, pre-shape parameterization tracking):

    J = 1/2 sum_C sum_p w_p |C| (g(p) rho_C - f(x_p))^2,
    rho_C = |C0| / |C|,
    g      = P1 node density of IN: g_i = mean of 1/|C0| over the cells of node i,
             scaled so that int_IN g = 1,
    f      = (int g / int q) q, int q over OUT,

with the degree-2 rule of the reference simplex (points p move with the cell, so
g(p) is g interpolated at the same barycentric coordinates in IN). J0 is J with
OUT = IN; J0/J says how much closer to the target OUT is (1: no change).
"""

from __future__ import annotations

import math

import meshio
import numpy as np
from scipy.spatial import cKDTree

#: names an expression may use (the same syntax as preshape's --target)
_NAMESPACE = {
    "pi": math.pi, "e": math.e, "sin": np.sin, "cos": np.cos, "tan": np.tan,
    "exp": np.exp, "log": np.log, "sqrt": np.sqrt, "tanh": np.tanh, "abs": np.abs,
    "arctan2": np.arctan2, "atan2": np.arctan2,
}


def evaluate(expression: str, x: np.ndarray) -> np.ndarray:
    """q(x) for points x (P, d) with d = 2 or 3 -> (P,); z = 0 in 2D."""
    x = np.asarray(x, dtype=float)
    names = dict(_NAMESPACE, x=x[:, 0], y=x[:, 1],
                 z=x[:, 2] if x.shape[1] > 2 else np.zeros(len(x)))
    value = eval(expression, {"__builtins__": {}}, names)  # noqa: S307 - our own expressions
    return np.broadcast_to(np.asarray(value, dtype=float), (len(x),)).copy()


def read_simplices(path) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, d) and top-dimensional simplices (M, d+1) of a mesh file.

    Tetrahedra if there are any (d = 3), else triangles (d = 2, z dropped, the mesh
    must be planar in z). Unreferenced nodes are kept (indices stay those of the file).
    """
    mesh = meshio.read(path)
    tets = [c.data for c in mesh.cells if c.type == "tetra"]
    if tets:
        return np.asarray(mesh.points[:, :3], float), np.concatenate(tets).astype(np.int64)
    tris = [c.data for c in mesh.cells if c.type == "triangle"]
    if not tris:
        raise ValueError(f"{path}: neither tetrahedra nor triangles")
    return np.asarray(mesh.points[:, :2], float), np.concatenate(tris).astype(np.int64)


def signed_volumes(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Signed volumes (M,): det[x1-x0, ..., xd-x0] / d!."""
    d = points.shape[1]
    edges = points[cells[:, 1:]] - points[cells[:, :1]]  # (M, d, d)
    return np.linalg.det(edges) / math.factorial(d)


def quadrature(d: int) -> tuple[np.ndarray, np.ndarray]:
    """Degree-2 rule on the reference d-simplex: barycentric (P, d+1), weights (P,) sum 1."""
    if d == 2:
        bary = np.full((3, 3), 1 / 6) + np.eye(3) * 0.5
    else:
        a, b = 0.5854101966249685, 0.1381966011250105
        bary = np.full((4, 4), b) + np.eye(4) * (a - b)
    return bary, np.full(len(bary), 1.0 / len(bary))


def node_density(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """P1 node density (N,): mean of 1/|C| over a node's cells, scaled to int = 1.

    Nodes in no cell get 0. The integral of the P1 function is sum_C |C| mean_v(g_v).
    """
    n, k1 = len(points), cells.shape[1]
    vol = np.abs(signed_volumes(points, cells))
    count = np.bincount(cells.ravel(), minlength=n)
    total = np.bincount(cells.ravel(), weights=np.repeat(1.0 / vol, k1), minlength=n)
    g = np.divide(total, count, out=np.zeros(n), where=count > 0)
    return g / np.sum(vol * g[cells].mean(axis=1))


def functional(points0, points, cells, target: str) -> dict:
    """J of the paper's functional and the carried density ratio per cell.

    points0 (N, d) IN, points (N, d) OUT, cells (M, d+1). Returns J, the per-cell
    ratio g rho / f at the centroids (M,), and the normalised f at the centroids.
    """
    d = points.shape[1]
    bary, weights = quadrature(d)
    vol0 = np.abs(signed_volumes(points0, cells))
    vol = np.abs(signed_volumes(points, cells))
    g = node_density(points0, cells)
    g_quad = g[cells] @ bary.T  # (M, P)
    x_quad = np.einsum("pv,mvd->mpd", bary, points[cells])  # (M, P, d)
    q_quad = evaluate(target, x_quad.reshape(-1, d)).reshape(len(cells), -1)
    scale = 1.0 / np.sum(vol * (q_quad @ weights))  # int g = 1 by construction
    rho = vol0 / vol
    residual = g_quad * rho[:, None] - scale * q_quad
    value = 0.5 * np.sum(vol * (residual**2 @ weights))
    centroid = points[cells].mean(axis=1)
    f_centroid = scale * evaluate(target, centroid)
    ratio = g[cells].mean(axis=1) * rho / f_centroid
    return {"J": float(value), "carried_ratio": ratio}


def own_size_ratio(points, cells, target: str) -> np.ndarray:
    """The mesh's own cell size against the target, per cell (M,), as TMOP sees it.

    Target volume A*_C = |Omega| (1/q(x_C)) / sum_C' (1/q(x_C')), which tiles the
    domain; the ratio A*_C / |C| is > 1 where the cell is smaller (denser) than asked.
    """
    vol = np.abs(signed_volumes(points, cells))
    inv_q = 1.0 / evaluate(target, points[cells].mean(axis=1))
    return vol.sum() * inv_q / inv_q.sum() / vol


def angles(points, cells) -> np.ndarray:
    """Triangle angles (M, 3) in 2D, tetrahedron dihedral angles (M, 6) in 3D, degrees."""
    d = points.shape[1]
    p = points[cells]
    if d == 2:
        out = []
        for i in range(3):
            a = p[:, (i + 1) % 3] - p[:, i]
            b = p[:, (i + 2) % 3] - p[:, i]
            cos = np.einsum("md,md->m", a, b) / (np.linalg.norm(a, axis=1)
                                                  * np.linalg.norm(b, axis=1))
            out.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
        return np.stack(out, axis=1)
    # face normals n_i opposite vertex i (outward for either orientation up to sign);
    # dihedral angle at the edge shared by faces i, j is pi - angle(n_i, n_j)
    faces = [(1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1)]
    normals = []
    for a, b, c in faces:
        n = np.cross(p[:, b] - p[:, a], p[:, c] - p[:, a])
        normals.append(n / np.linalg.norm(n, axis=1, keepdims=True))
    out = []
    for i in range(4):
        for j in range(i + 1, 4):
            cos = np.einsum("md,md->m", normals[i], normals[j])
            out.append(180.0 - np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.stack(out, axis=1)


def radius_ratio(points, cells) -> np.ndarray:
    """d r / R per cell (M,): 1 for the regular simplex, 0 for a degenerate one.

    2D: r = 2A / perimeter, R = abc / (4A). 3D: r = 3V / area, R from the
    circumsphere solve 2 (x_i - x_0) . c = |x_i - x_0|^2.
    """
    d = points.shape[1]
    p = points[cells]
    vol = np.abs(signed_volumes(points, cells))
    if d == 2:
        lengths = np.stack([np.linalg.norm(p[:, (i + 1) % 3] - p[:, i], axis=1)
                            for i in range(3)], axis=1)
        r = 2 * vol / lengths.sum(axis=1)
        big_r = lengths.prod(axis=1) / (4 * vol)
        return 2 * r / big_r
    faces = [(1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1)]
    area = sum(0.5 * np.linalg.norm(np.cross(p[:, b] - p[:, a], p[:, c] - p[:, a]), axis=1)
               for a, b, c in faces)
    r = 3 * vol / area
    e = p[:, 1:] - p[:, :1]  # (M, 3, 3)
    with np.errstate(all="ignore"):
        centre = np.linalg.solve(2 * e, np.einsum("mij,mij->mi", e, e)[..., None])[..., 0]
    big_r = np.linalg.norm(centre, axis=1)
    return 3 * r / big_r


def boundary_facets(cells: np.ndarray) -> np.ndarray:
    """Facets (F, d) that belong to exactly one cell (the boundary)."""
    k1 = cells.shape[1]
    facets = np.concatenate([np.delete(cells, i, axis=1) for i in range(k1)])
    key = np.sort(facets, axis=1)
    _, first, counts = np.unique(key, axis=0, return_index=True, return_counts=True)
    return facets[first[counts == 1]]


def _point_segment_distance(x, a, b):
    """Distance from x (P, d) to segments a-b (P, K, d) -> (P, K)."""
    ab = b - a
    t = np.einsum("pkd,pkd->pk", x[:, None] - a, ab) / np.einsum("pkd,pkd->pk", ab, ab)
    t = np.clip(t, 0, 1)
    return np.linalg.norm(x[:, None] - (a + t[..., None] * ab), axis=2)


def _point_triangle_distance(x, a, b, c):
    """Distance from x (P, 3) to triangles abc (P, K, 3) -> (P, K)."""
    n = np.cross(b - a, c - a)
    n = n / np.linalg.norm(n, axis=2, keepdims=True)
    h = np.einsum("pkd,pkd->pk", x[:, None] - a, n)
    y = x[:, None] - h[..., None] * n  # projection on the plane
    inside = np.ones(h.shape, bool)
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.einsum("pkd,pkd->pk", np.cross(v - u, y - u), n) >= 0
    edges = np.minimum.reduce([_point_segment_distance(x, u, v)
                               for u, v in ((a, b), (b, c), (c, a))])
    return np.where(inside, np.abs(h), edges)


def boundary_distance(points0, points, cells, candidates: int = 12) -> np.ndarray:
    """Distance of OUT's boundary nodes from IN's boundary (segments / triangles), (B,).

    Each node is measured against the ``candidates`` boundary facets of IN whose
    centroids are nearest to it (a KD-tree), which is exact as long as nodes move less
    than a few cells.
    """
    facets = boundary_facets(cells)
    nodes = np.unique(facets)
    x = points[nodes]
    tree = cKDTree(points0[facets].mean(axis=1))
    _, near = tree.query(x, k=min(candidates, len(facets)))
    near = near.reshape(len(x), -1)
    corners = points0[facets[near]]  # (B, K, d, d)
    if points.shape[1] == 2:
        dist = _point_segment_distance(x, corners[:, :, 0], corners[:, :, 1])
    else:
        dist = _point_triangle_distance(x, corners[:, :, 0], corners[:, :, 1], corners[:, :, 2])
    return dist.min(axis=1)


def mean_edge_length(points, cells) -> float:
    """Mean length of the unique edges of the mesh."""
    k1 = cells.shape[1]
    pairs = np.concatenate([cells[:, [i, j]] for i in range(k1) for j in range(i + 1, k1)])
    pairs = np.unique(np.sort(pairs, axis=1), axis=0)
    return float(np.linalg.norm(points[pairs[:, 0]] - points[pairs[:, 1]], axis=1).mean())


def judge(points0, cells0, points, cells, target: str) -> dict:
    """Every measure of one row. IN = (points0, cells0), OUT = (points, cells).

    Returns a dict: connectivity (bool); when it holds, J0, J, J0/J, carried ratio
    p1/p99, own size ratio p1/p99, smallest and p1 angle (dihedral in 3D, degrees),
    radius ratio min, inverted cells (sign of |C| against IN's), and the largest
    boundary-node distance from IN's boundary in mean edge lengths of IN.
    """
    same = points.shape == points0.shape and np.array_equal(cells, cells0)
    if not same:
        return {"connectivity": False}
    vol0 = signed_volumes(points0, cells0)
    vol = signed_volumes(points, cells)
    inverted = int(np.sum(np.sign(vol) != np.sign(vol0)) + np.sum(vol == 0))
    j0 = functional(points0, points0, cells0, target)["J"]
    result = {"connectivity": True, "inverted": inverted, "J0": j0}
    own = own_size_ratio(points, cells, target)
    result["own_p1"], result["own_p99"] = np.percentile(own, [1, 99]).tolist()
    h = mean_edge_length(points0, cells0)
    result["boundary_dist"] = float(boundary_distance(points0, points, cells0).max() / h)
    fun = functional(points0, points, cells, target)
    result["J"] = fun["J"]
    result["ratio"] = j0 / fun["J"] if fun["J"] > 0 else float("inf")
    result["carried_p1"], result["carried_p99"] = np.percentile(
        fun["carried_ratio"], [1, 99]).tolist()
    ang = angles(points, cells).ravel()
    result["angle_min"] = float(ang.min())
    result["angle_p1"] = float(np.percentile(ang, 1))
    result["radius_ratio_min"] = float(radius_ratio(points, cells).min())
    return result


def judge_files(in_path, out_path, target: str) -> dict:
    """:func:`judge` on two mesh files (top-dimensional simplices of each)."""
    points0, cells0 = read_simplices(in_path)
    points, cells = read_simplices(out_path)
    return judge(points0, cells0, points, cells, target)
