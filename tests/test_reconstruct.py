"""Smooth reconstructions of curved boundaries and surfaces, and the projector's search."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from preshape_cli.domain.surface import SurfaceProjector
from preshape_cli.io.read import read_mesh
from preshape_cli.problem.build import prepare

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


@pytest.mark.parametrize("name", ["gmsh_t13_remeshed.msh", "gmsh_t13_data.stl"])
@pytest.mark.parametrize("projection", ["polygon", "smooth"])
def test_t13_shape_deviation_is_the_true_distance(name, projection):
    """The first record's shape deviation (the input nodes, before anything moved) is
    0, not 1.93 (the STL) or 3.6e-15 for nodes moved by 2.0 (the remeshed surface); the
    input nodes project onto themselves; points moved off by a known normal offset
    report their true distance."""
    points, cells = triangles_of(DATA / name)
    scale = np.ptp(points, axis=0).max()
    problem = prepare(read_mesh(DATA / name), projection=projection).problem
    nodes = problem.surface_nodes
    assert problem.shape_deviation(problem.points0)[0] <= 1e-12 * scale
    closest = problem.projector.project(problem.points0[nodes])[0]
    assert np.abs(closest - problem.points0[nodes]).max() <= 1e-12 * scale
    if projection == "polygon":
        from preshape_cli.domain.surface import node_normals

        moved = (problem.points0 + 1e-3 * node_normals(problem.points0, cells))[nodes][::17]
        np.testing.assert_allclose(problem.projector.distance(moved),
                                   brute_force_distance(moved, points, cells),
                                   rtol=0, atol=1e-12 * scale)


def brute_force_distance(x, points, cells):
    """Distance of each x to every triangle, the minimum (a loop over x, for tests)."""
    from preshape_cli.domain.surface import closest_points_on_triangles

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


@pytest.mark.parametrize("smooth", [False, True])
def test_walk_from_the_previous_cells_gives_the_searched_answer(smooth):
    """After a first projection each point starts from the cell its namesake was put on
    and skips the KD-tree search where the nearest is proved from it (CellWalk):
    points inside t13's triangles moved in small steps, and points up to 2 % of its
    size off it given random previous cells, get the answers of a projector that
    searches every time. Of the small steps, most are walked (measured: 100 % on the
    triangles, 97 % on the patches, whose results on a patch's border are searched)."""
    from preshape_cli.domain.reconstruction.patches import SmoothSurface

    points, cells = triangles_of(DATA / "gmsh_t13_remeshed.msh")
    make = SmoothSurface if smooth else SurfaceProjector
    walking, searching = make(points, cells), make(points, cells)
    scale = np.ptp(points, axis=0).max()
    rng = np.random.default_rng(4)
    inside = rng.integers(0, len(cells), 3000)
    x = np.einsum("nv,nvd->nd", rng.dirichlet([2, 2, 2], len(inside)), points[cells[inside]])
    walking.project(x)
    for _ in range(3):
        x = walking.memory.closest + 1e-3 * rng.standard_normal(x.shape)  # edges: 3.8
        assert walking.walked(x, walking.memory.cell)[0].mean() >= 0.9
        closest, distance = walking.project(x)
        searching.memory.x = None
        expected = searching.project(x)
        np.testing.assert_allclose(closest, expected[0], rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(distance, expected[1], rtol=0, atol=1e-12 * scale)
    far = x + 2e-2 * scale * rng.standard_normal(x.shape)
    walking.memory.hint = rng.integers(0, len(cells), len(x))
    searching.memory.x = None
    np.testing.assert_allclose(walking.project(far)[0], searching.project(far)[0],
                               rtol=0, atol=1e-12 * scale)


# ----------------------------------------------------------------- exact shapes by gmsh


def gmsh_shape(kind, h, path=None, minor=0.2, brep=None):
    """Nodes (N, 3) and cells of a gmsh mesh of an exact unit circle (segments), unit
    sphere, torus (1, minor) (triangles), or the disk of radius 1 with a hole of radius
    0.3 at (0.35, 0.05) ("annulus", triangles in 2D); written to ``path`` if given, its
    geometry to ``brep`` if given."""
    import gmsh

    gmsh.initialize(argv=["test", "-v", "0"], readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        occ = gmsh.model.occ
        if kind == "circle":
            occ.addCircle(0, 0, 0, 1.0)
        elif kind == "sphere":
            occ.addSphere(0, 0, 0, 1.0)
        elif kind == "torus":
            occ.addTorus(0, 0, 0, 1.0, minor)
        else:
            occ.cut([(2, occ.addDisk(0, 0, 0, 1, 1))], [(2, occ.addDisk(0.35, 0.05, 0, 0.3, 0.3))])
        occ.synchronize()
        if brep is not None:
            gmsh.write(str(brep))
        gmsh.option.setNumber("Mesh.MeshSizeMin", h)
        gmsh.option.setNumber("Mesh.MeshSizeMax", h)
        gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
        dim = 1 if kind == "circle" else 2
        gmsh.model.mesh.generate(dim)
        if path is not None:
            gmsh.write(str(path))
        tags, coords, _ = gmsh.model.mesh.getNodes()
        _, _, nodes = gmsh.model.mesh.getElements(dim)
        index = np.zeros(int(tags.max()) + 1, dtype=int)
        index[tags.astype(int)] = np.arange(len(tags))
        cells = index[np.asarray(nodes[0], dtype=int).reshape(-1, dim + 1)]
        return coords.reshape(-1, 3), cells
    finally:
        gmsh.finalize()


def off_shape(kind, x, minor=0.2):
    """Distance (n,) of x (n, 2 or 3) from the exact unit circle, unit sphere or torus."""
    if kind == "circle":
        return np.abs(np.hypot(x[:, 0], x[:, 1]) - 1.0)
    if kind == "sphere":
        return np.abs(np.linalg.norm(x, axis=1) - 1.0)
    return np.abs(np.hypot(np.hypot(x[:, 0], x[:, 1]) - 1.0, x[:, 2]) - minor)


def patch_points(projector, cells):
    """Points of every cell of a reconstruction on a parameter grid (or the flat cells')."""
    from preshape_cli.domain.reconstruction.curves import SmoothCurve
    from preshape_cli.domain.reconstruction.patches import SmoothSurface

    m = len(cells)
    if cells.shape[1] == 2:
        t = np.tile(np.linspace(0, 1, 9), m)
        cell = np.repeat(np.arange(m), 9)
        if isinstance(projector, SmoothCurve):
            return projector.evaluate(cell, t)[0]
        c = projector.corners[cell]
        return c[:, 0] + t[:, None] * (c[:, 1] - c[:, 0])
    u, v = (np.array(g) for g in zip(*[(i / 6, j / 6) for i in range(7) for j in range(7 - i)]))
    cell, uu, vv = np.repeat(np.arange(m), len(u)), np.tile(u, m), np.tile(v, m)
    if isinstance(projector, SmoothSurface):
        return projector.evaluate(cell, uu, vv)
    c = projector.corners[cell]
    return c[:, 0] + uu[:, None] * (c[:, 1] - c[:, 0]) + vv[:, None] * (c[:, 2] - c[:, 0])


def build(kind, h, polygon=False, **options):
    from preshape_cli.domain.reconstruction import reconstruction

    points, cells = gmsh_shape(kind, h)
    if kind == "circle":
        points = points[:, :2]
    projector = (SurfaceProjector(points, cells) if polygon
                 else reconstruction(points, cells, **options))
    return points, cells, projector


@pytest.mark.parametrize("kind,h,options", [("circle", 0.1, {}), ("sphere", 0.2, {}),
                                            ("sphere", 0.2, {"scheme": "nagata"}),
                                            ("torus", 0.1, {}),
                                            ("torus", 0.1, {"scheme": "nagata",
                                                            "weights": "angle"})])
def test_reconstruction_interpolates_the_nodes(kind, h, options):
    points, cells, projector = build(kind, h, **options)
    nodes = points[np.unique(cells)]
    closest, distance = projector.project(nodes)
    assert np.abs(closest - nodes).max() <= 1e-12
    assert distance.max() <= 1e-12
    # Points a little off a node come back to (near) the node, not elsewhere.
    normal_offset = nodes + 1e-3 * (nodes / np.linalg.norm(nodes, axis=1)[:, None]
                                    if kind != "torus" else 0.0)
    assert np.abs(projector.project(normal_offset)[0] - nodes).max() <= 2e-3


#: (kind, coarse h, fine h): the largest distance of the patches from the exact shape,
#: measured (bench/reconstruct_accuracy.py): circle 9.8e-10 -> 1.7e-11 (order 5.9),
#: sphere 2.6e-5 -> 2.1e-6 (3.6), torus (1, 0.2) 8.5e-4 -> 2.1e-5 (5.3); polygon 4.8e-3
#: -> 1.2e-3, 1.1e-2 -> 3.8e-3, 9.9e-3 -> 2.7e-3 (order 2 or less).
ACCURACY = [("circle", 0.2, 0.1, 3e-11, 5.5, 1e-3),
            ("sphere", 0.2, 0.1, 4e-6, 3.3, 3e-3),
            ("torus", 0.1, 0.05, 3e-5, 3.5, 2e-3)]


@pytest.mark.parametrize("kind,coarse,fine,bound,order,polygon", ACCURACY)
def test_reconstruction_is_far_closer_to_the_true_shape_than_the_polygon(
        kind, coarse, fine, bound, order, polygon):
    errors = []
    for h in (coarse, fine):
        points, cells, projector = build(kind, h)
        errors.append(off_shape(kind, patch_points(projector, cells)).max())
    flat = off_shape(kind, patch_points(SurfaceProjector(points, cells), cells)).max()
    assert errors[1] <= bound
    assert np.log2(errors[0] / errors[1]) >= order
    assert flat >= polygon  # the reference the reconstruction improves on
    # Closest points of points scattered near the shape lie on it to the same bound.
    rng = np.random.default_rng(3)
    nodes = points[np.unique(cells)]
    x = nodes + fine / 4 * rng.uniform(-1, 1, nodes.shape)
    if kind == "circle":
        x[:, 1:] = nodes[:, 1:]
    assert off_shape(kind, projector.project(x)[0]).max() <= bound


def test_curve_tangents_are_one_sided_at_the_ends_of_an_open_arc():
    """An open arc (a patch between two corners): its end segments are exact too."""
    from preshape_cli.domain.reconstruction.curves import SmoothCurve

    angles = np.linspace(0.0, 1.5, 16)
    points = np.column_stack([np.cos(angles), np.sin(angles)])
    segments = np.column_stack([np.arange(15), np.arange(1, 16)])
    curve = SmoothCurve(points, segments)
    error = off_shape("circle", patch_points(curve, segments))
    assert error.max() <= 1e-9  # chords: 1.1e-3


def test_surface_normals_do_not_mix_across_a_feature_edge():
    """A cube's faces are flat: with the fans split at its edges the reconstruction is
    the triangulation itself (a mixed normal would bulge the faces)."""
    from preshape_cli.domain.reconstruction.patches import SmoothSurface

    mesh = read_mesh(SAMPLES / "cube.msh")
    from preshape_cli.domain.boundary import oriented_boundary_facets

    cells = np.concatenate([block for kind, block in mesh.blocks if kind == "tetra"])
    points = mesh.points.astype(float)
    facets = oriented_boundary_facets(points, cells)
    surface = SmoothSurface(points, facets)
    samples = patch_points(surface, facets)
    off = np.min(np.abs(np.stack([samples, 1.0 - samples])), axis=(0, 2))
    assert off.max() <= 1e-12


# ------------------------------------------------------------------------- end to end

ANNULUS_TARGET = "1+8*exp(-20*((x+0.3)**2+(y-0.2)**2))"
CIRCLES = ((0.0, 0.0, 1.0), (0.35, 0.05, 0.3))


def circle_distance(points):
    """Distance (n,) of points (n, 2) from the nearer of the two true circles."""
    return np.min([np.abs(np.hypot(points[:, 0] - cx, points[:, 1] - cy) - r)
                   for cx, cy, r in CIRCLES], axis=0)


def curved_area(points, cells, facets):
    """Area of the domain bounded by circular arcs through the boundary nodes: the
    triangles plus (outer circle) or minus (hole) the segment between each boundary
    chord and its arc, R^2 (theta - sin theta) / 2."""
    from preshape_cli.geometry.simplices import cell_volumes

    area = cell_volumes(points, cells).sum()
    a, b = points[facets[:, 0]], points[facets[:, 1]]
    for (cx, cy, r), sign in zip(CIRCLES, (1.0, -1.0)):
        on = circle_distance(a) == np.abs(np.hypot(a[:, 0] - cx, a[:, 1] - cy) - r)
        chord = np.linalg.norm(b[on] - a[on], axis=1)
        theta = 2 * np.arcsin(np.minimum(chord / (2 * r), 1.0))
        area += sign * np.sum(r * r * (theta - np.sin(theta)) / 2)
    return area


@pytest.fixture(scope="module")
def annulus(tmp_path_factory):
    path = tmp_path_factory.mktemp("annulus") / "annulus.msh"
    gmsh_shape("annulus", 0.04, path)
    return path


def test_annulus_boundary_stays_on_the_true_circles(annulus):
    """Defaults (boundary slide, smooth): measured 2.7e-11 off the circles; the area of
    the curved domain changes by about 1e-10. With projection="polygon" the nodes end
    6.4e-4 inside. The mesh's own (polygonal) area changes by 4.6e-5 (2.5e-5 with
    polygon, whose corner cutting offsets part of it): nodes on the exact circles,
    redistributed, change the chord-arc segments (predicted from the node angles to 4
    digits)."""
    from preshape_cli import optimize

    result = optimize(annulus, target=ANNULUS_TARGET)
    problem = result.prepared.problem
    assert result.J < result.J0 / 10
    nodes = problem.slider.boundary_nodes
    assert circle_distance(problem.points0[nodes]).max() <= 1e-12
    assert circle_distance(result.points[nodes]).max() <= 1e-5
    moved = np.linalg.norm(result.points[nodes] - problem.points0[nodes], axis=1).max()
    assert moved >= 0.05  # they did slide
    before = curved_area(problem.points0, problem.metric_cells, problem.slider.facets)
    after = curved_area(result.points, problem.metric_cells, problem.slider.facets)
    assert abs(after - before) / before <= 2e-5
    polygon = optimize(annulus, target=ANNULUS_TARGET, projection="polygon", max_iter=20)
    assert circle_distance(polygon.points[nodes]).max() >= 1e-4


def test_sphere_in_cube_surface_stays_on_the_true_sphere():
    """Measured (max_iter 5): 3.9e-7 R off the sphere; projection="polygon": 9.8e-4 R
    after 10 iterations."""
    from preshape_cli import optimize

    result = optimize(SAMPLES / "sphere_in_cube.msh", target="1 + 0.5*sin(10*2*pi*x)",
                      surface="sphere", max_iter=5)
    problem = result.prepared.problem
    nodes = problem.surface_nodes
    off = np.abs(np.linalg.norm(result.points[nodes] - 0.5, axis=1) - 0.3) / 0.3
    assert np.abs(result.points[nodes] - problem.points0[nodes]).max() >= 5e-3
    assert off.max() <= 1e-4
    assert result.history[-1].shape_deviation <= 1e-12  # on the reconstruction itself


def test_stl_sphere_stays_on_the_true_sphere():
    """sample_meshes/sphere_surface.stl (R 0.3, float32 nodes 1.4e-7 R off): measured
    3.0e-6 R off after the run, 3.3e-3 R with projection="polygon"."""
    from preshape_cli import optimize

    target = "1+3*exp(-20*((x-0.5)**2+(y-0.5)**2))"
    offs = {}
    for projection in ("smooth", "polygon"):
        result = optimize(SAMPLES / "sphere_surface.stl", target=target,
                          projection=projection)
        nodes = result.prepared.problem.surface_nodes
        assert result.J < result.J0 / 50
        offs[projection] = (np.abs(np.linalg.norm(result.points[nodes] - 0.5, axis=1) - 0.3)
                            / 0.3).max()
    assert offs["smooth"] <= 1e-4
    assert offs["polygon"] >= 1e-3


@pytest.mark.parametrize("minor", [0.3, 0.2])
def test_stl_torus_stays_on_the_true_torus(tmp_path, minor):
    """A torus (1, minor) at h = 0.05, 10 iterations of a non-uniform target (nodes move
    up to 0.26 and 0.19): measured 3.3e-5 r off the torus for minor 0.3 and 7.3e-5 r for
    minor 0.2, h / r = 0.25 (projection="polygon": 4.4e-3 r and 9.7e-3 r; PN patches
    with cubic-fit normals: 5.4e-5 r and 1.6e-4 r)."""
    from preshape_cli import optimize

    path = tmp_path / "torus.stl"
    gmsh_shape("torus", 0.05, path, minor=minor)
    result = optimize(path, target="1+3*exp(-4*((x-0.8)**2+y**2))", max_iter=10)
    problem = result.prepared.problem
    nodes = problem.surface_nodes
    assert off_shape("torus", problem.points0[nodes], minor=minor).max() <= 1e-12
    assert np.abs(result.points[nodes] - problem.points0[nodes]).max() >= 0.1
    assert off_shape("torus", result.points[nodes], minor=minor).max() / minor <= 1e-4


def test_curved_boundary_projection_onto_the_true_arcs():
    """The smooth counterpart of test_boundary's polyline test: the quarter annulus'
    sliding nodes, moved tangentially and projected, land on the true arcs r = 1, 2
    (measured 1.3e-13 off; on the polyline 3.2e-4 inside)."""
    from preshape_cli.domain.boundary import BoundarySlider

    mesh = read_mesh(SAMPLES / "square.msh")
    cells = np.concatenate([block for kind, block in mesh.blocks if kind == "triangle"])
    square = mesh.points[:, :2].astype(float)
    r, theta = 1.0 + square[:, 0], 0.5 * np.pi * square[:, 1]
    points = np.column_stack([r * np.cos(theta), r * np.sin(theta)])
    rng = np.random.default_rng(0)
    offs = {}
    for projection in ("smooth", "polygon"):
        s = BoundarySlider(points, cells, projection=projection)
        assert not s.coarse_mask.any()
        v = s.tangential(0.02 * rng.uniform(-1, 1, points.shape), points)
        moved = s.project(points + v)
        assert s.distance(moved).max() <= 1e-12
        radius = np.linalg.norm(moved[s.sliding_nodes], axis=1)
        radius0 = np.linalg.norm(points[s.sliding_nodes], axis=1)
        offs[projection] = max(np.abs(radius - arc)[np.abs(radius0 - arc) < 1e-12].max()
                               for arc in (1.0, 2.0))
    assert offs["smooth"] <= 1e-10
    assert offs["polygon"] >= 1e-4


def test_curve_keeps_corners_and_ignores_segment_orientation():
    """A closed square polyline (4 nodes a side, segments in random directions): the
    corners (turn 90 > 40 degrees) split the tangents, so the sides stay straight; an
    arc reversed segment by segment gives the same curve (interface curves of regions
    need not be oriented)."""
    from preshape_cli.domain.reconstruction.curves import SmoothCurve

    s = np.linspace(0.0, 1.0, 5)[:-1]
    side = [np.column_stack([s, 0 * s]), np.column_stack([1 + 0 * s, s]),
            np.column_stack([1 - s, 1 + 0 * s]), np.column_stack([0 * s, 1 - s])]
    points = np.concatenate(side)
    segments = np.column_stack([np.arange(16), (np.arange(16) + 1) % 16])
    rng = np.random.default_rng(0)
    flip = rng.random(16) < 0.5
    segments[flip] = segments[flip][:, ::-1]
    curve = SmoothCurve(points, segments)
    samples = patch_points(curve, segments)
    off = np.min(np.abs(np.stack([samples, 1.0 - samples])), axis=(0, 2))
    assert off.max() <= 1e-15
    angles = np.linspace(0.0, 1.5, 16)
    arc = np.column_stack([np.cos(angles), np.sin(angles)])
    forward = np.column_stack([np.arange(15), np.arange(1, 16)])
    mixed = forward.copy()
    mixed[::2] = mixed[::2, ::-1]
    x = arc[:-1] + 0.01 * rng.standard_normal((15, 2))
    np.testing.assert_allclose(SmoothCurve(arc, mixed).project(x)[0],
                               SmoothCurve(arc, forward).project(x)[0], rtol=0, atol=1e-14)


def test_ball_boundary_slides_on_the_true_sphere(tmp_path):
    """A tetrahedral unit ball (gmsh, h = 0.15), 15 iterations: its boundary nodes slide
    up to 0.19 and stay 6.2e-6 off the sphere (projection="polygon": 4.8e-3). The
    patches leave the triangles by up to 5.5e-3 (1.6e-3 of the diagonal), so by default
    (geometry_tolerance 5e-4) the boundary is too coarse to slide on and stays."""
    from helpers import gmsh_occ_mesh

    from preshape_cli import optimize

    path = gmsh_occ_mesh(tmp_path / "ball.msh", lambda occ: occ.addSphere(0, 0, 0, 1.0),
                         0.15, 3)
    target = "1+3*exp(-4*((x-0.5)**2+y**2+z**2))"
    held = optimize(path, target=target, max_iter=3).prepared.problem.slider
    assert held.coarse_mask[held.boundary_nodes].all()
    offs = {}
    for projection in ("smooth", "polygon"):
        result = optimize(path, target=target, max_iter=15, projection=projection,
                          geometry_tolerance=1.0)
        nodes = result.prepared.problem.slider.boundary_nodes
        moved = np.abs(result.points[nodes] - result.prepared.problem.points0[nodes]).max()
        assert moved >= 0.1
        offs[projection] = np.abs(np.linalg.norm(result.points[nodes], axis=1) - 1.0).max()
    assert offs["smooth"] <= 1e-4
    assert offs["polygon"] >= 1e-3


@pytest.mark.parametrize("kind,h", [("circle", 0.2), ("sphere", 0.2)])
def test_flat_offset_is_the_sagitta_of_the_patches(kind, h):
    """A circle's Hermite segments leave their chords by the sagitta L^2 / (8 R); the
    sphere's patches leave their triangles by about the same (bounded by the
    control-point deviation)."""
    points, cells, projector = build(kind, h)
    offset = projector.flat_offset()
    edge = np.linalg.norm(points[cells[:, 1]] - points[cells[:, 0]], axis=1)
    assert offset.shape == (len(cells),)
    if kind == "circle":
        np.testing.assert_allclose(offset, 1.0 - np.sqrt(1.0 - edge ** 2 / 4), rtol=1e-3)
    else:
        assert (offset > 0).all() and (offset <= projector.deviation + 1e-15).all()
        assert offset.max() <= 2 * (edge ** 2).max() / 8


def test_coarse_curved_boundary_stays_on_its_polygon():
    """scikit-fem's annulus.msh (60 nodes; 15 segments on the outer circle of radius
    0.5): its reconstruction leaves the chords by 0.011, 7.8e-3 of the diagonal, so the
    15 outer nodes stay fixed by default (the 7 of the inner circle turn by 51 degrees:
    corners) and the polygon's area is kept; with geometry_tolerance=1 they slide on
    the circle and the polygon's area changes: by 2.4e-4, and by 2.5e-3 without the
    measure term (ftol after 9 and 11 Gauss-Newton iterations, at a density J0/J of 6.7
    and 8.7)."""
    from preshape_cli import optimize

    target = "1+3*exp(-(x**2+y**2)/0.05)"
    result = optimize(DATA / "skfem_annulus.msh", target=target, max_iter=20)
    problem = result.prepared.problem
    assert problem.constraint_counts()["coarse_boundary_nodes"] == 15
    nodes = problem.slider.boundary_nodes
    assert np.array_equal(result.points[nodes], problem.points0[nodes])
    assert result.J < result.J0 / 3
    sliding = optimize(DATA / "skfem_annulus.msh", target=target, max_iter=20,
                       geometry_tolerance=1.0)
    assert sliding.prepared.problem.constraint_counts()["coarse_boundary_nodes"] == 0
    assert np.abs(sliding.points[nodes] - problem.points0[nodes]).max() >= 1e-2
    change = abs(sliding.prepared.problem.domain_change(sliding.points))
    assert 1e-4 <= change <= 4e-4
    free = optimize(DATA / "skfem_annulus.msh", target=target, max_iter=20,
                    geometry_tolerance=1.0, measure_weight=0.0)
    assert abs(free.prepared.problem.domain_change(free.points)) >= 2.5 * change


def draw_cad_disk(folder: Path, h: float) -> Path:
    """The disk with an off-centre hole and, fragmented into it, a circular inclusion
    (OpenCASCADE) into ``folder``: its .brep and a gmsh mesh of size h with the inclusion
    as a region."""
    import gmsh

    gmsh.initialize(argv=["test", "-v", "0"], readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        occ = gmsh.model.occ
        disk, _ = occ.cut([(2, occ.addDisk(0, 0, 0, 1, 1))],
                          [(2, occ.addDisk(0.35, 0.05, 0, 0.3, 0.3))])
        occ.fragment(disk, [(2, occ.addDisk(-0.45, -0.2, 0, 0.25, 0.25))])
        occ.synchronize()
        gmsh.write(str(folder / "disk.brep"))
        for _, tag in gmsh.model.getEntities(2):
            gmsh.model.addPhysicalGroup(2, [tag], tag)
        gmsh.option.setNumber("Mesh.MeshSizeMax", h)
        gmsh.model.mesh.generate(2)
        gmsh.write(str(folder / "disk.msh"))
    finally:
        gmsh.finalize()
    return folder


@pytest.fixture(scope="module")
def cad_disk(tmp_path_factory):
    """h = 0.08: the hole's and the inclusion's circles are too coarse to slide on
    (their arcs leave the chords by 2.7e-3 and 3.2e-3, over 5e-4 of the diagonal)."""
    return draw_cad_disk(tmp_path_factory.mktemp("cad"), 0.08)


@pytest.fixture(scope="module")
def fine_cad_disk(tmp_path_factory):
    """h = 0.04: every circle slides."""
    return draw_cad_disk(tmp_path_factory.mktemp("cad_fine"), 0.04)


def test_geometry_puts_boundary_and_interface_nodes_on_the_exact_circles(fine_cad_disk):
    """--geometry for a volume mesh: sliding boundary and interface nodes go onto the
    CAD curves they lie on (measured 1.1e-16 off the circles after 30 iterations; the
    smooth reconstruction alone 1e-11)."""
    from preshape_cli import optimize

    cad_disk = fine_cad_disk
    result = optimize(cad_disk / "disk.msh", geometry=cad_disk / "disk.brep",
                      target="1+8*exp(-20*((x+0.3)**2+(y-0.2)**2))", max_iter=30)
    problem = result.prepared.problem
    assert problem.slider.projection == "cad" and problem.regions.n_regions == 2
    x0, x = problem.points0, result.points
    circles = [((0.0, 0.0), 1.0), ((0.35, 0.05), 0.3), ((-0.45, -0.2), 0.25)]
    for centre, radius in circles:
        on = np.abs(np.linalg.norm(x0 - centre, axis=1) - radius) <= 1e-9
        assert on.sum() >= 15
        assert np.abs(np.linalg.norm(x[on] - centre, axis=1) - radius).max() <= 1e-10
        assert np.linalg.norm(x[on] - x0[on], axis=1).max() >= 0.01  # they slid
    assert result.history[-1].shape_deviation <= 1e-10
    # 11.1 measured; a measure penalty per region pinned the inclusion's nodes: 2.0
    assert result.J0 / result.J >= 8


def test_geometry_holds_coarse_curves_too(cad_disk):
    """The exact curve does not make a coarse one safe to slide on: redistributing the
    inclusion's 20 nodes along its CAD circle changed the inclusion's area by 1.9e-2
    after 30 iterations. Held as with the smooth reconstruction, the regions change by
    1.9e-4 (the outer circle's nodes slide), at J0/J 5.6."""
    from preshape_cli import optimize

    result = optimize(cad_disk / "disk.msh", geometry=cad_disk / "disk.brep",
                      target="1+8*exp(-20*((x+0.3)**2+(y-0.2)**2))", max_iter=30)
    problem = result.prepared.problem
    assert problem.constraint_counts()["coarse_boundary_nodes"] > 0
    assert problem.region_change(result.points) <= 1e-3
    assert result.J0 / result.J >= 3


def test_geometry_that_is_not_the_meshs_is_one_error(cad_disk, tmp_path):
    import gmsh
    from helpers import invoke

    gmsh.initialize(argv=["test", "-v", "0"], readConfigFiles=False)
    try:
        gmsh.model.occ.addRectangle(0, 0, 0, 1, 1)
        gmsh.model.occ.synchronize()
        gmsh.write(str(tmp_path / "square.brep"))
    finally:
        gmsh.finalize()
    result = invoke("optimize", cad_disk / "disk.msh", tmp_path / "out.vtu", "--geometry",
                    tmp_path / "square.brep")
    assert result.exit_code == 3 and not (tmp_path / "out.vtu").exists()
    (line,) = result.stderr.strip().splitlines()
    assert "is it the geometry the mesh was made from?" in line
    assert not gmsh.isInitialized()  # the geometry's gmsh session was closed


@pytest.mark.parametrize("kind", ["sphere", "torus"])
def test_stl_surface_with_its_geometry_stays_on_the_exact_shape(kind, tmp_path):
    """--geometry with a standalone STL surface: the tracked nodes go onto the CAD
    surface (the .brep the STL was meshed from) to 1e-10 of its radius, where the
    smooth reconstruction alone ends 1.0e-5 R (sphere) and 4.8e-5 r (torus) off
    (test_stl_sphere_stays_on_the_true_sphere, test_stl_torus_stays_on_the_true_torus)."""
    from preshape_cli import optimize

    path, brep = tmp_path / f"{kind}.stl", tmp_path / f"{kind}.brep"
    gmsh_shape(kind, 0.1, path, minor=0.3, brep=brep)
    result = optimize(path, geometry=brep, target="1+3*exp(-4*((x-0.8)**2+y**2))",
                      max_iter=8)
    problem = result.prepared.problem
    nodes = problem.surface_nodes
    radius = 1.0 if kind == "sphere" else 0.3
    assert np.abs(result.points[nodes] - problem.points0[nodes]).max() >= 0.05
    assert off_shape(kind, result.points[nodes], minor=0.3).max() / radius <= 1e-10
    assert result.J < result.J0


def test_gmsh_t4_arcs_stay_arcs():
    """gmsh's tutorial t4 (fillets and arcs; each gmsh curve entity's nodes in
    gmsh:dim_tags): every curve whose input nodes lie on a circle (to 1e-9 of the model
    size) has its nodes on that circle after the run (measured 2.7e-10 of the size, the
    nodes sliding up to 1.5% of it), where the polygon projection made chamfers."""
    from preshape_cli import optimize

    path = DATA / "gmsh_t4.msh"
    dim_tags = read_mesh(path).point_data["gmsh:dim_tags"]
    result = optimize(path, target="1+3*exp(-((x-0.05)**2+(y-0.05)**2)/0.0005)")
    x0, x = result.prepared.problem.points0, result.points
    size = float(np.linalg.norm(np.ptp(x0, axis=0)))
    arcs, worst, moved = 0, 0.0, 0.0
    for tag in np.unique(dim_tags[dim_tags[:, 0] == 1, 1]):
        nodes = np.flatnonzero((dim_tags[:, 0] == 1) & (dim_tags[:, 1] == tag))
        if len(nodes) < 4:
            continue
        px, py = x0[nodes].T  # the circle x^2 + y^2 = a x + b y + c through them
        a, b, c = np.linalg.lstsq(np.column_stack([px, py, np.ones_like(px)]),
                                  px * px + py * py, rcond=None)[0]
        centre = np.array([a, b]) / 2
        radius = np.sqrt(c + centre @ centre)
        if radius > 10 * size or np.abs(np.linalg.norm(x0[nodes] - centre, axis=1)
                                        - radius).max() > 1e-9 * size:
            continue  # a straight side
        arcs += 1
        worst = max(worst, np.abs(np.linalg.norm(x[nodes] - centre, axis=1) - radius).max())
        moved = max(moved, np.linalg.norm(x[nodes] - x0[nodes], axis=1).max())
    assert arcs == 7
    assert worst <= 1e-5 * size
    assert moved >= 0.005 * size  # they did slide along the arcs
