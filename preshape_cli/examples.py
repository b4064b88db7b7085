"""The paper's Example 1 (``Ex_PreShpFirstEx``): J(phi) = 1/2 int_M |phi - phi~|^2 ds.

On a P1 curve or surface with the reference measure of M (the input mesh), the
nodal derivative at phi = id is ``b = M_vec (X - phi~(X))`` when phi~ is affine
(the P1 interpolant of ``x - phi~(x)`` is then exact), and its L2 (Riesz) density
is ``X - phi~(X)`` at the nodes. Its normal and tangential parts are compared with
the paper's closed forms for rescaling, rotation and translation of the unit circle.
"""

from __future__ import annotations

import numpy as np

from .geometry import cell_volumes, quadrature_rule, scatter_to_nodes


def example1_derivative(points: np.ndarray, cells: np.ndarray, target_map) -> np.ndarray:
    """Nodal derivative (N, d) of ``1/2 sum_C sum_p w_p |C| |x_p - phi~(x_p)|^2`` at id.

    ``target_map`` maps points (n, d) to phi~ of them (n, d).
    """
    bary, weights = quadrature_rule(cells.shape[1] - 1)
    x_quad = np.einsum("pa,mad->mpd", bary, points[cells])
    shape = x_quad.shape
    difference = x_quad - target_map(x_quad.reshape(-1, shape[2])).reshape(shape)
    w_vol = cell_volumes(points, cells)[:, None] * weights[None, :]
    local = np.einsum("mp,pa,mpd->mad", w_vol, bary, difference)
    return scatter_to_nodes(cells, local, len(points))


def riesz_density(points: np.ndarray, cells: np.ndarray, load: np.ndarray) -> np.ndarray:
    """Nodal L2 representer (N, d) of a nodal load: solve M g = load per component."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    k1 = cells.shape[1]
    local = (np.ones((k1, k1)) + np.eye(k1)) / (k1 * (k1 + 1))
    volumes = cell_volumes(points, cells)
    rows = np.repeat(cells, k1, axis=1).ravel()
    cols = np.tile(cells, (1, k1)).ravel()
    data = (volumes[:, None, None] * local).ravel()
    mass = sp.csc_matrix((data, (rows, cols)), shape=(len(points), len(points)))
    return spla.splu(mass).solve(load)
