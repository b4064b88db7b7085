"""The comparison's judge (compare/judge.py) on tiny cases with known answers.

Runs in ``make test`` without the comparison tools: compare.judge imports only
numpy, scipy and meshio.
"""

from __future__ import annotations

import numpy as np
import pytest

from compare.judge import evaluate, judge, node_density, signed_volumes

GRADED = "2+cos(5*2*pi*((x-0.35)**2+2*(y-0.4)**2))"


def grid_square(n: int = 6, jitter: float = 0.15, seed: int = 0):
    """Points (N, 2) and triangles (M, 3) of an n x n grid of the unit square,
    each quad split on its diagonal, interior nodes jittered by jitter / n."""
    t = np.linspace(0, 1, n + 1)
    x, y = np.meshgrid(t, t, indexing="ij")
    points = np.stack([x.ravel(), y.ravel()], axis=1)
    interior = (points > 0).all(axis=1) & (points < 1).all(axis=1)
    rng = np.random.default_rng(seed)
    points[interior] += rng.uniform(-jitter, jitter, (interior.sum(), 2)) / n
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    cells = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return points, cells


def test_self_comparison_is_neutral():
    points, cells = grid_square()
    result = judge(points, cells, points.copy(), cells.copy(), GRADED)
    assert result["connectivity"]
    assert result["inverted"] == 0
    assert result["ratio"] == pytest.approx(1.0)
    assert result["J"] == pytest.approx(result["J0"])
    assert result["boundary_dist"] == pytest.approx(0.0, abs=1e-12)
    # the carried ratio of IN against itself is g / f at the centroids
    g = node_density(points, cells)
    vol = signed_volumes(points, cells)
    centroid = points[cells].mean(axis=1)
    from compare.judge import quadrature
    bary, w = quadrature(2)
    xq = np.einsum("pv,mvd->mpd", bary, points[cells]).reshape(-1, 2)
    q_int = np.sum(np.abs(vol) * (evaluate(GRADED, xq).reshape(len(cells), -1) @ w))
    expected = g[cells].mean(axis=1) / (evaluate(GRADED, centroid) / q_int)
    p1, p99 = np.percentile(expected, [1, 99])
    assert result["carried_p1"] == pytest.approx(p1)
    assert result["carried_p99"] == pytest.approx(p99)


def test_uniform_grid_has_unit_ratios_and_right_angles():
    points, cells = grid_square(jitter=0.0)
    result = judge(points, cells, points, cells, "1")
    assert result["carried_p1"] == pytest.approx(1.0)
    assert result["own_p99"] == pytest.approx(1.0)
    assert result["angle_min"] == pytest.approx(45.0)
    assert result["radius_ratio_min"] == pytest.approx(2 * (np.sqrt(2) - 1))


def test_one_flipped_cell_is_one_inverted():
    points, cells = grid_square()
    # the corner node (1, 0) belongs to one triangle only: mirror it across the
    # opposite edge and that triangle, and no other, turns over
    corner = int(np.flatnonzero((points[:, 0] == 1) & (points[:, 1] == 0))[0])
    assert np.sum(cells == corner) == 1
    cell = cells[np.any(cells == corner, axis=1)][0]
    a, b = points[[v for v in cell if v != corner]]
    moved = points.copy()
    p = points[corner]
    t = np.dot(p - a, b - a) / np.dot(b - a, b - a)
    moved[corner] = 2 * (a + t * (b - a)) - p
    result = judge(points, cells, moved, cells, GRADED)
    assert result["connectivity"]
    assert result["inverted"] == 1
    assert result["boundary_dist"] > 0


def test_changed_connectivity_is_reported():
    points, cells = grid_square()
    result = judge(points, cells, points, cells[::-1], "1")
    assert result == {"connectivity": False}


def test_tetrahedron_dihedral_angles():
    from compare.judge import angles, radius_ratio
    regular = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
    cells = np.array([[0, 1, 2, 3]])
    assert angles(regular, cells) == pytest.approx(np.degrees(np.arccos(1 / 3)))
    assert radius_ratio(regular, cells) == pytest.approx([1.0])
    corner = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    slant = np.degrees(np.arccos(1 / np.sqrt(3)))
    assert sorted(angles(corner, cells)[0]) == pytest.approx([slant] * 3 + [90] * 3)


def test_repair_judge_counts_folds_whatever_the_numbering():
    """compare.repair_judge.folded against preshape's folded_cells on a grid with one
    interior node pushed across its neighbours, with half the cells renumbered."""
    from compare.repair_judge import folded, judge_repair
    from preshape_cli.geometry.topology import folded_cells

    points, cells = grid_square(jitter=0.0)
    cells[::2, :2] = cells[::2, 1::-1]  # both orientations: not folded
    assert not folded(points, cells).any()
    moved = points.copy()
    node = 3 * 7 + 3  # an interior node of the 6 x 6 grid
    moved[node] += [0.3, 0.25]
    assert folded(moved, cells).any()
    assert np.array_equal(folded(moved, cells), folded_cells(moved, cells))
    result = judge_repair(moved, cells, points, cells)
    assert result["folded_before"] > 0 and result["folded_after"] == 0
    assert result["angle_after"] == pytest.approx(45.0)
    assert result["boundary_deviation"] == pytest.approx(0.0, abs=1e-12)
