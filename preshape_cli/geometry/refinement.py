"""Adaptive cell rules for targets that vary within the cells (DESIGN §9, first sketch).

Each cell C gets a subdivision ``n_C`` (a power of 2): the degree-2 rule on the
``n_C^k`` equal sub-simplices of its reference simplex
(:func:`~preshape_cli.geometry.subdivision.composite_rule`). ``n_C`` is the coarsest
level whose cell integral of q agrees with the next level's to a relative tolerance
(for J's rule, cells where q varies by less than a factor ``SPREAD`` keep n = 1),

    |I_n(q) - I_2n(q)| <= tol * I_2n(q),   I_n(q) = |C| sum_p w_p^(n) q(x_p^(n)),

refined further only up to ``max_points`` points a cell. On a smooth target every cell
keeps n = 1, the plain rule, so that J is today's to the last digit.
"""

from __future__ import annotations

import numpy as np

from preshape_cli.geometry.simplices import CHUNK
from preshape_cli.geometry.subdivision import composite_rule, points_per_cell

#: Relative tolerance on a cell's integral of q. On the sample cases the plain rule
#: agrees with the twice-refined one to 2.9e-3 (the distorted square and its cosine
#: target, the largest cell) and 6e-5 (the cube), so no cell is refined there; on the
#: 20 x 20 square the ring 1 + A / cosh(W (r^2 - 0.16))^2 differs by 3e-2 (W = 50) to
#: 1.0 (W = 200) in the cells it crosses.
QUADRATURE_TOLERANCE = 1e-2
#: J's rule is refined only in cells where q varies by more than this factor over the
#: points of the first refinement (a relative target g on a graded mesh, whose kinks
#: move into the cells, keeps the plain rule).
SPREAD = 2.0
#: ... and only cells where q varies by more than this factor over its vertices and the
#: plain rule's points are tested at all (the test costs 2^k times the plain rule's
#: points; on the sample cases it would add 7-19% to an iteration).
SCREEN = 1.5
#: When a cell needs a finer rule, the cells are refined for this fraction of the
#: tolerance (fewer changes of J's rule during a descent).
REFINE_MARGIN = 0.1
#: The finest rule has at most this many points a cell (2D: n = 32, 3072 points;
#: 3D: n = 8, 2048 points).
MAX_POINTS = 4096


def finest_level(k: int, max_points: int = MAX_POINTS) -> int:
    """The largest power of 2 ``n`` whose composite rule has at most ``max_points``
    points a k-cell."""
    n = 1
    while points_per_cell(k, 2 * n) <= max_points:
        n *= 2
    return n


def cell_integrals(points: np.ndarray, cells: np.ndarray, target, n: int,
                   rule=composite_rule, spread: bool = False):
    """``sum_p w_p q(x_p)`` (m,) with the rule ``rule(k, n)`` on each cell (the mean of q
    over the cell: times |C| it is the cell integral), by blocks of at most CHUNK
    points' worth of cells; with ``spread``, also max q / min q over the points (m,)."""
    k = cells.shape[1] - 1
    bary, weights = rule(k, n)
    out = np.empty(len(cells))
    ratio = np.empty(len(cells))
    rows = max(1, CHUNK // len(weights))
    d = points.shape[1]
    for start in range(0, len(cells), rows):
        part = cells[start:start + rows]
        x = bary @ np.take(points, part, axis=0)  # (m, P, d)
        q = target.value(x.reshape(-1, d)).reshape(len(part), -1)
        out[start:start + rows] = q @ weights
        if spread:
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio[start:start + rows] = q.max(axis=1) / q.min(axis=1)
    return (out, ratio) if spread else out


def subdivision_levels(points: np.ndarray, cells: np.ndarray, target,
                       tolerance: float = QUADRATURE_TOLERANCE,
                       max_points: int = MAX_POINTS, rule=composite_rule,
                       accurate: bool = False, plain: tuple | None = None,
                       nodes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The subdivision ``n_C`` (M,) of each cell at ``points`` (module docstring) and the
    cell means of q (M,) with it (``accurate``: with the level 2 n_C that confirmed it,
    the better of the two). Only the cells still above the tolerance are evaluated at
    the next level. ``plain``: the means and the max/min of q over the plain rule's
    points (M,) each, when known (J's pass at that iterate computed them); ``nodes``:
    the nodes of ``cells`` (``np.unique(cells)``), when known."""
    k = cells.shape[1] - 1
    top = finest_level(k, max_points)
    levels = np.ones(len(cells), dtype=np.int64)
    means, spread = (cell_integrals(points, cells, target, 1, rule, spread=True)
                     if plain is None else plain)
    best = means.copy()
    active = np.arange(len(cells))
    if not accurate:  # J's rule: screen with the vertices and the plain rule's points
        used = np.unique(cells) if nodes is None else nodes
        nodal = np.ones(len(points))
        nodal[used] = target.value(points[used])
        corners = nodal[cells]
        with np.errstate(divide="ignore", invalid="ignore"):
            spread = np.maximum(spread, corners.max(axis=1) / corners.min(axis=1))
        active = np.flatnonzero(~(spread <= SCREEN))
    coarse = means[active]
    n = 1
    while len(active) and n < top:
        fine, spread = cell_integrals(points, cells[active], target, 2 * n, rule, spread=True)
        close = np.abs(coarse - fine) <= tolerance * np.abs(fine)
        if n == 1 and not accurate:  # J's rule: only where q varies by a factor SPREAD
            close |= spread <= SPREAD
        best[active] = fine
        done = active[close]
        if not accurate:
            best[done] = coarse[close]
        active, coarse, n = active[~close], fine[~close], 2 * n
        levels[active] = n
    return levels, best
