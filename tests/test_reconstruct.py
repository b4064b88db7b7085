"""Smooth reconstructions of curved boundaries and surfaces, and the projector's search."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from preshape_cli.api import prepare
from preshape_cli.mesh_io import read_mesh
from preshape_cli.surface import SurfaceProjector

DATA = Path(__file__).resolve().parent / "data"
SAMPLES = Path(__file__).resolve().parent.parent / "sample_meshes"


def triangles_of(path):
    mesh = read_mesh(path)
    cells = np.concatenate([block for kind, block in mesh.blocks if kind == "triangle"])
    return mesh.points[:, :3].astype(float), cells


def test_projecting_the_input_nodes_of_t13_returns_them():
    """Regression: a node on a vertex failed the inside test of its own triangles by
    rounding, and the plane projection onto a triangle 2.0 away won (10 nodes moved);
    its distance was then reported as 3.6e-15."""
    points, cells = triangles_of(DATA / "gmsh_t13_remeshed.msh")
    nodes = points[np.unique(cells)]
    closest, distance = SurfaceProjector(points, cells).project(nodes)
    scale = np.ptp(points, axis=0).max()
    assert np.abs(closest - nodes).max() <= 1e-12 * scale
    assert distance.max() <= 1e-12 * scale


def test_t13_shape_deviation_is_the_true_distance():
    """Points moved off the surface by a known normal offset report that offset, and
    the input nodes report 0 (not 1.9 as on t13's STL before anything moved)."""
    points, cells = triangles_of(DATA / "gmsh_t13_remeshed.msh")
    problem = prepare(read_mesh(DATA / "gmsh_t13_remeshed.msh"), projection="polygon").problem
    scale = np.ptp(points, axis=0).max()
    assert problem.shape_deviation(problem.points0)[0] <= 1e-12 * scale
    from preshape_cli.surface import node_normals

    normals = node_normals(points, cells)
    moved = problem.points0 + 1e-3 * normals
    projector = SurfaceProjector(points, cells)
    closest, distance = projector.project(moved[np.unique(cells)])
    brute = brute_force_distance(moved[np.unique(cells)][::37], points, cells)
    np.testing.assert_allclose(distance[::37], brute, rtol=0, atol=1e-12 * scale)


def brute_force_distance(x, points, cells):
    """Distance of each x to every triangle, the minimum (a loop over x, for tests)."""
    from preshape_cli.surface import closest_points_on_triangles

    corners = points[cells]
    out = []
    for p in x:
        xs = np.broadcast_to(p, (len(cells), 3))
        c = closest_points_on_triangles(xs, corners[:, 0], corners[:, 1], corners[:, 2])
        out.append(np.linalg.norm(c - xs, axis=1).min())
    return np.array(out)


@pytest.mark.parametrize("seed", [0, 1])
def test_projector_matches_brute_force_near_a_coarse_irregular_surface(seed):
    """Random points near t13 (up to 2 % of its size off it): the exact closest point
    over all triangles, found through the widening candidate search."""
    points, cells = triangles_of(DATA / "gmsh_t13_remeshed.msh")
    rng = np.random.default_rng(seed)
    nodes = points[np.unique(cells)]
    x = nodes[rng.choice(len(nodes), 60)] + 2.0 * rng.standard_normal((60, 3))
    distance = SurfaceProjector(points, cells).project(x)[1]
    np.testing.assert_allclose(distance, brute_force_distance(x, points, cells),
                               rtol=0, atol=1e-10)
