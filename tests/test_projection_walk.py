"""The walked projection (CellWalk from each point's previous triangle, the k-d tree for
the rest) against brute force over every triangle, on a small torus."""

from __future__ import annotations

import numpy as np
import pytest

from preshape_cli.domain.reconstruction.patches import BORDER, SmoothSurface
from preshape_cli.domain.surface import (
    SurfaceProjector,
    barycentric_uv,
    closest_points_on_triangles,
)
from preshape_cli.geometry import cell_search


def torus(nu: int = 40, nv: int = 17, major: float = 1.0, minor: float = 0.35, seed=0):
    """Nodes (nu nv, 3) and consistently oriented triangles (2 nu nv, 3) of a torus,
    the grid parameters jittered by up to 20 % of a step."""
    rng = np.random.default_rng(seed)
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    u = (i + rng.uniform(-0.2, 0.2, i.shape)) * 2 * np.pi / nu
    v = (j + rng.uniform(-0.2, 0.2, j.shape)) * 2 * np.pi / nv
    ring = major + minor * np.cos(v)
    points = np.stack([ring * np.cos(u), ring * np.sin(u), minor * np.sin(v)], axis=-1)
    node = lambda a, b: (a % nu) * nv + b % nv  # noqa: E731
    a, b, c, d = node(i, j), node(i + 1, j), node(i + 1, j + 1), node(i, j + 1)
    cells = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                            np.stack([a, c, d], -1).reshape(-1, 3)])
    return points.reshape(-1, 3), cells


def torus_normals(x: np.ndarray, major: float = 1.0) -> np.ndarray:
    """Unit normals (n, 3) of the torus at (or near) points x (n, 3)."""
    centre = major * x[:, :2] / np.linalg.norm(x[:, :2], axis=1, keepdims=True)
    out = x - np.column_stack([centre, np.zeros(len(x))])
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def flat_distances(x: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Distances (n, M) of x (n, 3) to every triangle (M, 3, 3) (brute force)."""
    m = len(corners)
    xs = np.repeat(x, m, axis=0)
    c = np.tile(corners, (len(x), 1, 1))
    closest = closest_points_on_triangles(xs, c[:, 0], c[:, 1], c[:, 2])
    return np.linalg.norm(closest - xs, axis=1).reshape(len(x), m)


def smooth_reference(surface: SmoothSurface, x: np.ndarray) -> np.ndarray:
    """Distances (n,) by the rule of :meth:`SmoothSurface.candidate_points` with every
    patch a candidate: Newton on the patch of the nearest flat triangle, and where that
    ends on its border, on every patch whose flat distance minus its deviation is not
    above that result."""
    flat = flat_distances(x, surface.corners)
    out = np.empty(len(x))
    for row, point in enumerate(x):
        order = np.argsort(flat[row])
        first = order[0]
        best, on_border = newton(surface, point, first)
        if on_border:
            for other in order[1:]:
                if flat[row, other] - surface.deviation[other] > best:
                    continue
                best = min(best, newton(surface, point, other)[0])
        out[row] = best
    return out


def newton(surface: SmoothSurface, point: np.ndarray, cell: int) -> tuple[float, bool]:
    """Distance of ``point`` to the patch of ``cell`` from its flat closest point, and
    whether Newton ended on the patch's border."""
    co = surface.corners[cell][None]
    flat = closest_points_on_triangles(point[None], co[:, 0], co[:, 1], co[:, 2])
    u, v = barycentric_uv(flat, co[:, 0], co[:, 1], co[:, 2])
    found, u, v = surface.closest_on(point[None], np.array([cell]), u, v)
    border = min(u[0], v[0], 1.0 - u[0] - v[0]) <= BORDER
    return float(np.linalg.norm(found[0] - point)), border


def counting_search(monkeypatch) -> list[int]:
    """Patch :meth:`CellTree.nearest` to record how many points each search gets."""
    searched = []
    nearest = cell_search.CellTree.nearest

    def counted(self, x, candidates, exact):
        searched.append(len(x))
        return nearest(self, x, candidates, exact)

    monkeypatch.setattr(cell_search.CellTree, "nearest", counted)
    return searched


@pytest.mark.parametrize("smooth", [False, True])
def test_walked_projection_is_the_brute_force_answer(smooth, monkeypatch):
    """Points near the torus moved in small steps from where they were last put are
    walked (almost none searched) to the same closest points as brute force; so are
    points whose previous triangles are random (far off: the tree gives the start)."""
    points, cells = torus()
    surface = SmoothSurface(points, cells) if smooth else SurfaceProjector(points, cells)
    rng = np.random.default_rng(1)
    inside = rng.integers(0, len(cells), 400)
    x = np.einsum("nv,nvd->nd", rng.dirichlet([2, 2, 2], len(inside)), points[cells[inside]])
    surface.project(x)
    searched = counting_search(monkeypatch)
    for step in (1e-3, 1e-2, 3e-2):  # edges: about 0.15
        # a descent's steps are tangential, and off the surface by 1 % of them here
        move = step * rng.standard_normal(x.shape)
        n = torus_normals(surface.memory.closest)
        move -= 0.99 * np.einsum("nd,nd->n", move, n)[:, None] * n
        x = surface.memory.closest + move
        closest, distance = surface.project(x)
        expected = (smooth_reference(surface, x) if smooth
                    else flat_distances(x, surface.corners).min(axis=1))
        np.testing.assert_allclose(distance, expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(closest - x, axis=1), distance,
                                   rtol=0, atol=1e-12)
    assert sum(searched) <= 0.02 * 3 * len(x)
    surface.memory.hint = rng.integers(0, len(cells), len(x))
    far = x + 0.05 * rng.standard_normal(x.shape)
    distance = surface.project(far)[1]
    expected = (smooth_reference(surface, far) if smooth
                else flat_distances(far, surface.corners).min(axis=1))
    np.testing.assert_allclose(distance, expected, rtol=0, atol=1e-12)


def test_nodes_project_onto_themselves_and_off_surface_points_are_searched(monkeypatch):
    """The torus's nodes (on a corner of their triangles: Newton leaves it by rounding)
    are walked to themselves; points far off (beyond the separation) fall back to the
    k-d tree search and still get the brute-force distance."""
    points, cells = torus(seed=2)
    surface = SmoothSurface(points, cells)
    surface.project(points)
    closest, distance = surface.project(points)
    assert np.abs(closest - points).max() <= 1e-13 and distance.max() <= 1e-13
    rng = np.random.default_rng(3)
    far = points[::7] + 0.3 * rng.standard_normal((len(points[::7]), 3))
    surface.project(points[::7])
    searched = counting_search(monkeypatch)
    np.testing.assert_allclose(surface.project(far)[1], smooth_reference(surface, far),
                               rtol=0, atol=1e-12)
    assert sum(searched) >= len(far) // 2


def test_distance_measures_only_the_rows_moved_since_the_projection(monkeypatch):
    """``distance`` of the last projection's points is 0 without a search; rows moved
    since (crease nodes put on their lines) are measured, from their cells."""
    points, cells = torus(seed=4)
    surface = SmoothSurface(points, cells)
    rng = np.random.default_rng(5)
    x = points + 0.01 * rng.standard_normal(points.shape)
    closest = surface.project(x)[0]
    moved = closest.copy()
    moved[:5] += 0.02 * rng.standard_normal((5, 3))
    searched = counting_search(monkeypatch)
    distance = surface.distance(moved)
    assert (distance[5:] == 0).all()
    np.testing.assert_allclose(distance[:5], smooth_reference(surface, moved[:5]),
                               rtol=0, atol=1e-12)
    assert sum(searched) <= 5
    np.testing.assert_array_equal(surface.project(x)[0], closest)  # state untouched


@pytest.mark.parametrize("smooth", [False, True])
def test_a_repeated_projection_searches_only_the_changed_rows(smooth, monkeypatch):
    """A line search's repair retries a step with a few nodes held: the rows that are
    the same points as last time get the same answers without a search."""
    import sys

    points, cells = torus(seed=6)
    surface = SmoothSurface(points, cells) if smooth else SurfaceProjector(points, cells)
    rng = np.random.default_rng(7)
    x = points + 0.01 * rng.standard_normal(points.shape)
    first = surface.project(x)
    sizes = []
    module = sys.modules[type(surface).__module__]  # where the projector calls it
    searched = module.searched_from

    def counted(x, *args):
        sizes.append(len(x))
        return searched(x, *args)

    monkeypatch.setattr(module, "searched_from", counted)
    held = x.copy()
    held[[3, 50, 400]] = points[[3, 50, 400]]
    closest, distance = surface.project(held)
    assert sizes == [3]
    same = np.setdiff1d(np.arange(len(x)), [3, 50, 400])
    np.testing.assert_array_equal(closest[same], first[0][same])
    np.testing.assert_allclose(distance[[3, 50, 400]], 0.0, atol=1e-13)


@pytest.mark.parametrize("smooth", [False, True])
def test_a_wrong_search_answers_no_farther_than_the_anchored_iterate(smooth, monkeypatch):
    """A search that is not exact (the tree's capped work on a damaged mesh, a patch that
    bulges far from its flat triangle: gmsh t13's STL) put a node 0.58 off the iterate
    it lay on, so that every short line-search step jumped and failed. After
    ``anchor`` (an accepted iterate), such an answer is replaced by the anchor's cell,
    and trial points near the iterate project near it."""
    import sys

    points, cells = torus(seed=8)
    surface = SmoothSurface(points, cells) if smooth else SurfaceProjector(points, cells)
    rng = np.random.default_rng(9)
    iterate = surface.project(points + 0.01 * rng.standard_normal(points.shape))[0]
    surface.memory.anchor()
    module = sys.modules[type(surface).__module__]
    searched = module.searched_from

    def wrong(x, *args):  # node 5 is sent to the far side of the torus
        closest, distance, cell = searched(x, *args)
        closest[:1] = -x[:1]
        distance[:1] = np.linalg.norm(2 * x[:1], axis=1)
        return closest, distance, cell

    monkeypatch.setattr(module, "searched_from", wrong)
    trial = iterate.copy()
    trial[5:] += 1e-7 * rng.standard_normal(trial[5:].shape)
    closest, distance = surface.project(trial)
    assert np.linalg.norm(closest[5] - iterate[5]) < 1e-6
    assert distance[5] <= 1e-6
    # without an anchor the wrong answer goes through (the search is what it is)
    surface.memory.anchored = None
    trial[5:] += 1e-7
    assert np.linalg.norm(surface.project(trial)[0][5] - iterate[5]) > 1.0
