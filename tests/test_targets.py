"""Targets beyond plain expressions (issue 14): relative targets in g and h, --size,
cell-data --target-field, --target-mesh, and the incremental point location they use."""

from __future__ import annotations

import functools
import json

import meshio
import numpy as np
import pytest
from helpers import ROOT, TAYLOR_T, invoke, sample_mesh, taylor_slope

from preshape_cli import api
from preshape_cli.domain.selection import select_cells
from preshape_cli.errors import ExpressionError, MeshError, OptionError
from preshape_cli.geometry.simplices import cell_volumes, quadrature_rule, signed_cell_volumes
from preshape_cli.io.read import read_mesh
from preshape_cli.options import Options, Problem
from preshape_cli.problem.tracking import TrackingProblem
from preshape_cli.solve.descent import run
from preshape_cli.targets.density import (
    cell_to_nodes,
    facet_neighbours,
    initial_density,
    node_size,
)
from preshape_cli.targets.expression import Expression
from preshape_cli.targets.field import FieldTarget, P1Interpolant
from preshape_cli.targets.target import (
    ExpressionTarget,
    RelativeTarget,
    SizeTarget,
    expression_target,
)

SQUARE = "distorted_square.msh"
CUBE = "cube.msh"
NACA = ROOT / "tests" / "data" / "naca0012_5deg_6814.su2"
NACA_TARGET = "g*(1+3*exp(-((x-1.3)**2+y**2)/0.05))"
RELATIVE_2D = "g*(1+3*exp(-((x-0.6)**2+(y-0.4)**2)/0.05))"


def volume_problem(name: str, target) -> TrackingProblem:
    points, cells = sample_mesh(name)
    return TrackingProblem.volume(points, cells, target)


def make(name: str, kind: str, source: str):
    """The target of ``--target source`` (kind "target") or ``--size source``."""
    points, cells = sample_mesh(name)
    target = expression_target(source, points, cells)
    return SizeTarget(target, cells.shape[1] - 1) if kind == "size" else target


@functools.cache
def iterate3(name: str, kind: str, source: str) -> np.ndarray:
    """The iterate after 3 L-BFGS iterations for that target (cheaper than Gauss-Newton's
    on the cube; any iterate off the input will do)."""
    result = run(volume_problem(name, make(name, kind, source)),
                 Options(max_iter=3, method="lbfgs"))
    assert result.iterations == 3
    return result.points


def quadrature_points(problem: TrackingProblem, points: np.ndarray) -> np.ndarray:
    cells = problem.tracked_cells
    bary, _ = quadrature_rule(cells.shape[1] - 1)
    return (bary @ np.take(points, cells, axis=0)).reshape(-1, points.shape[1])


def interpolant(target) -> P1Interpolant:
    return (target.size if isinstance(target, SizeTarget) else target).field


def direction_within_cells(problem: TrackingProblem, points: np.ndarray, seed: int, ts):
    """A random V, 0 on fixed nodes, max |V_i| = the shortest edge, and 0 at the nodes
    of every cell one of whose quadrature points would cross a face of the input mesh
    for some t of ``ts`` (so J is smooth along X + tV): returns V and the fraction of
    free nodes that still move."""
    rng = np.random.default_rng(seed)
    cells = problem.tracked_cells
    v = rng.standard_normal(points.shape)
    v[problem.fixed] = 0.0
    edges = np.concatenate([cells[:, [a, b]] for a in range(cells.shape[1])
                            for b in range(a + 1, cells.shape[1])])
    h = np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1).min()
    v *= h / np.abs(v).max()
    field = interpolant(problem.target)
    base, _ = field.locate(quadrature_points(problem, points))
    for _ in range(20):
        crossing = np.zeros(len(cells), dtype=bool)
        for t in ts:
            cell, _ = field.locate(quadrature_points(problem, points + t * v))
            crossing |= (cell != base).reshape(len(cells), -1).any(axis=1)
        if not crossing.any():
            break
        v[np.unique(cells[crossing])] = 0.0
    assert not crossing.any()
    moving = float(np.mean(np.abs(v).max(axis=1) > 0) / np.mean(~problem.fixed))
    return v, moving


TAYLOR_CASES = [
    (SQUARE, "target", RELATIVE_2D),
    (SQUARE, "target", "h**-2*(2+cos(5*2*pi*((x-0.35)**2+2*(y-0.4)**2)))"),
    (SQUARE, "size", "h*(1+0.5*sin(3*x))"),
    (SQUARE, "size", "0.05*(1+x)*sqrt(g)"),
    (CUBE, "target", "g*(1+x+0.5*y*z)"),
    (CUBE, "size", "h*(1+0.3*y)"),
]


@pytest.mark.parametrize("where", ["input", "iterate3"])
@pytest.mark.parametrize(("name", "kind", "source"), TAYLOR_CASES,
                         ids=["2d-g", "2d-h", "2d-size-h", "2d-size-g", "3d-g", "3d-size-h"])
def test_taylor_second_order(name, kind, source, where):
    """J with a relative target or a size: order 2, for directions along which no
    quadrature point crosses a face of the input mesh."""
    problem = volume_problem(name, make(name, kind, source))
    points = sample_mesh(name)[0] if where == "input" else iterate3(name, kind, source)
    # Later iterates have quadrature points next to input faces: shorter steps keep more
    # nodes moving without a crossing.
    ts = TAYLOR_T if where == "input" else TAYLOR_T / 4
    for seed in (0, 1):
        v, moving = direction_within_cells(problem, points, seed, ts)
        assert moving > 0.3, moving  # many free nodes still move
        before = signed_cell_volumes(points, problem.tracked_cells)
        after = signed_cell_volumes(points + ts.max() * v, problem.tracked_cells)
        assert np.all(after / before > 0.1)
        slope, r = taylor_slope(problem.density.value, problem.density.value_and_gradient,
                                points, v, ts)
        assert slope == pytest.approx(2.0, abs=0.1), (slope, r)


def test_taylor_second_order_on_a_surface():
    """g on a surface (the sphere of sphere_in_cube.msh, triangles in 3D): the P1
    interpolant on the input triangles, with its tangential gradient, is exact too,
    along directions with normal components."""
    selection = select_cells(read_mesh(ROOT / "sample_meshes" / "sphere_in_cube.msh"),
                             "sphere")
    points, cells = selection.points, selection.cells
    target = expression_target("g*(1+0.5*x+0.2*y*z)", points, cells)
    problem = TrackingProblem.surface(points, cells, target, component="full",
                                      projection="none")
    for seed in (0, 1):
        v, moving = direction_within_cells(problem, points, seed, TAYLOR_T)
        assert moving > 0.5, moving
        slope, r = taylor_slope(problem.density.value, problem.density.value_and_gradient,
                                points, v, TAYLOR_T)
        assert slope == pytest.approx(2.0, abs=0.1), (slope, r)


def test_taylor_detects_a_missing_field_gradient():
    """The chain rule through g matters: dropping the grad g term spoils the order."""
    problem = volume_problem(SQUARE, make(SQUARE, "target", RELATIVE_2D))
    target = problem.target
    points = iterate3(SQUARE, "target", RELATIVE_2D)
    v, _ = direction_within_cells(problem, points, 0, TAYLOR_T / 4)

    def without_grad_g(x, key=None):
        values, _ = target.field.evaluate(x, key)
        fields = {"g": (values[:, 0], np.zeros_like(x))}
        value, gradient = target.expression.value_and_gradient(x, fields)
        return value, gradient[:, : x.shape[1]]

    j, full = problem.density.value_and_gradient(points)
    target.value_and_gradient = without_grad_g
    try:
        slope, _ = taylor_slope(problem.density.value, problem.density.value_and_gradient,
                                points, v, TAYLOR_T / 4)
        _, wrong = problem.density.value_and_gradient(points)
    finally:
        del target.value_and_gradient
    assert not np.allclose(wrong, full)
    assert slope < 1.5


def test_relative_gradient_is_the_p1_gradient_in_the_located_cell():
    """grad q of q = g is the P1 gradient of g in the cell that contains the point."""
    points, cells = sample_mesh(SQUARE)
    target = expression_target("g", points, cells)
    assert isinstance(target, RelativeTarget)
    rng = np.random.default_rng(3)
    which = rng.integers(0, len(cells), 200)
    lam = rng.dirichlet(np.ones(3), 200)
    x = np.einsum("na,nad->nd", lam, points[cells[which]])
    q, dq = target.value_and_gradient(x)
    g = initial_density(points, cells)
    assert np.allclose(q, np.einsum("na,na->n", lam, g[cells[which]]), rtol=1e-12)
    corners = points[cells[which]]
    # the gradient of the affine interpolant from its three corner values
    e = np.stack([corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]], axis=1)
    dv = np.stack([g[cells[which, 1]] - g[cells[which, 0]],
                   g[cells[which, 2]] - g[cells[which, 0]]], axis=1)
    assert np.allclose(dq, np.linalg.solve(e, dv[:, :, None])[:, :, 0], rtol=1e-9)


def test_node_size_and_g_definitions():
    points, cells = sample_mesh(SQUARE)
    volumes = cell_volumes(points, cells)
    node = int(cells[100, 0])
    around = np.flatnonzero((cells == node).any(axis=1))
    assert node_size(points, cells)[node] == pytest.approx(np.sqrt(volumes[around].mean()))
    points3, cells3 = sample_mesh(CUBE)
    h3 = node_size(points3, cells3)
    node3 = int(cells3[7, 2])
    around3 = np.flatnonzero((cells3 == node3).any(axis=1))
    assert h3[node3] == pytest.approx(np.cbrt(cell_volumes(points3, cells3)[around3].mean()))


# ---------------------------------------------------------------- --target g


@functools.cache
def naca() -> tuple[np.ndarray, np.ndarray]:
    selection = select_cells(read_mesh(NACA))
    return selection.points, selection.cells


def test_target_g_leaves_the_mesh_where_it_is():
    """--target g is the input's own density: J0 = 0 against a real target's J0, and
    the density term alone stops at once (stationary, exit 0) with the input unmoved."""
    points, cells = naca()
    relative = TrackingProblem.volume(points, cells, expression_target(NACA_TARGET, points,
                                                                       cells))
    j_real = relative.density.value(points)
    own = TrackingProblem.volume(points, cells, expression_target("g", points, cells))
    assert j_real > 1e-3
    assert own.density.value(points) <= 1e-20 * j_real
    # a target a little off g is not at its floor: the test can tell
    near = TrackingProblem.volume(points, cells,
                                  expression_target("g*(1+1e-3*x)", points, cells))
    assert near.density.value(points) > 1e-12 * j_real
    result = run(own, Options(shape_weight=0.0))
    assert (result.iterations, result.stop_reason) == (0, "stationary")
    assert np.array_equal(result.points, points)


def test_target_g_cli_exits_0_at_once(tmp_path):
    out = tmp_path / "out.vtu"
    result = invoke("optimize", NACA, out, "--target", "g", "--shape-weight", "0",
                    "-q", "--json")
    assert result.exit_code == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["iterations"] == 0 and summary["J0"] == 0.0
    assert np.array_equal(meshio.read(out).points[:, :2], naca()[0])


def test_relative_target_refines_and_keeps_the_grading():
    """40 iterations on the NACA0012 mesh: where q/g is 1.5..2.5 the density ratio
    rises towards 1; far from the bump (q/g < 1.1) it starts at int q / int g (the
    normalisation, 1.09) and does not leave the band around 1, i.e. the grading is kept
    (measured: L-BFGS p10..p90 1.00..1.10, median 1.090; Gauss-Newton, which gets
    further, 0.91..1.11, median 1.053)."""
    points, cells = naca()
    problem = TrackingProblem.volume(points, cells,
                                     expression_target(NACA_TARGET, points, cells))
    result = run(problem, Options(max_iter=40))
    assert result.J < result.J0 / 2
    ratio = problem.density.cell_density_ratio(result.points)
    ratio0 = problem.density.cell_density_ratio(points)
    centre = points[cells].mean(axis=1)
    factor = 1 + 3 * np.exp(-((centre[:, 0] - 1.3) ** 2 + centre[:, 1] ** 2) / 0.05)
    flank = (factor > 1.5) & (factor < 2.5)
    far = factor < 1.1
    assert flank.sum() > 100 and far.sum() > 1000
    assert np.median(ratio0[flank]) < 0.7  # the input is too coarse there
    assert np.median(ratio[flank]) > np.median(ratio0[flank]) + 0.1
    assert abs(np.median(ratio[far]) - 1) <= abs(np.median(ratio0[far]) - 1) + 1e-3
    low, high = np.percentile(ratio[far], [10, 90])
    assert 0.9 <= low and high <= 1.12


# ---------------------------------------------------------------- location


def test_walk_from_previous_cells_avoids_the_search(monkeypatch):
    """After the first evaluation, iterates of a real run are located by walking: the
    k-d tree search sees (almost) no points and the walk visits few extra cells."""
    points, cells = naca()
    target = expression_target(NACA_TARGET, points, cells)
    problem = TrackingProblem.volume(points, cells, target)
    field = target.field
    searched, visited, calls = [], [], []
    search, barycentric = field._search, field.barycentric

    def counting_search(x):
        searched.append(len(x))
        return search(x)

    def counting_barycentric(x, cell):
        visited.append(len(x))
        return barycentric(x, cell)

    def counting_walk(x, start, walk=field._walk):
        calls.append(len(x))
        return walk(x, start)

    monkeypatch.setattr(field, "_search", counting_search)
    monkeypatch.setattr(field, "barycentric", counting_barycentric)
    monkeypatch.setattr(field, "_walk", counting_walk)
    result = run(problem, Options(max_iter=10, gtol=0.0, ftol=0.0))
    assert len(calls) >= 10
    n_quad = len(cells) * 3
    walked = [n for n in calls if n == n_quad]
    assert len(walked) >= 10
    assert sum(searched) <= 0.01 * sum(calls)
    assert sum(visited) <= 1.3 * sum(calls)
    # what the walks found is what a fresh location finds
    fresh = TrackingProblem.volume(points, cells, expression_target(NACA_TARGET, points,
                                                                    cells))
    moved = result.points.copy()  # writeable: no cached state
    assert not np.array_equal(moved, points)
    j_walked, dj_walked = problem.density.value_and_gradient(moved)
    j_fresh, dj_fresh = fresh.density.value_and_gradient(moved)
    assert j_walked == pytest.approx(j_fresh, rel=1e-12)
    assert np.allclose(dj_walked, dj_fresh, rtol=1e-9, atol=1e-12 * np.abs(dj_fresh).max())


@pytest.mark.parametrize("name", [SQUARE, CUBE])
def test_walk_agrees_with_the_search(name):
    """Cells found by walking from a wrong start contain the points, as the search's do."""
    points, cells = sample_mesh(name)
    field = P1Interpolant(points, cells, 1 + points[:, 0])
    rng = np.random.default_rng(0)
    which = rng.integers(0, len(cells), 500)
    lam = rng.dirichlet(np.ones(cells.shape[1]), 500)
    x = np.einsum("na,nad->nd", lam, points[cells[which]])
    far = field.neighbours[which, 0]
    start = np.where(far >= 0, far, which)  # one cell off
    cell, found, lost = field._walk(x, start)
    assert not lost.any()
    assert (found.min(axis=1) >= -field.INSIDE).all()
    assert np.allclose(np.einsum("na,nad->nd", found, points[cells[cell]]), x)
    cell_s, found_s = field.locate(x)  # from the nearest centroids
    assert (found_s.min(axis=1) >= -field.INSIDE).all()
    assert np.allclose(np.einsum("na,nad->nd", found_s, points[cells[cell_s]]), x)
    values = np.einsum("na,na->n", found, (1 + points[:, 0])[cells[cell]])
    assert np.allclose(values, 1 + x[:, 0])


def test_facet_neighbours():
    cells = np.array([[0, 1, 2], [1, 3, 2], [3, 4, 2]])
    assert facet_neighbours(cells).tolist() == [[1, -1, -1], [2, 0, -1], [-1, 1, -1]]


def test_points_outside_get_the_extrapolation():
    """A point just outside the mesh: the P1 extrapolation (exact for a linear field)."""
    points, cells = sample_mesh(SQUARE)
    target = FieldTarget("q", 1 + 2 * points[:, 0] + points[:, 1], points, cells)
    x = np.array([[-0.01, 0.5], [0.5, 1.02], [1.005, 0.3]])
    q, dq = target.value_and_gradient(x)
    assert np.allclose(q, 1 + 2 * x[:, 0] + x[:, 1])
    assert np.allclose(dq, [[2.0, 1.0]] * 3)


# ---------------------------------------------------------------- expressions, options


def test_g_and_h_only_where_allowed():
    with pytest.raises(ExpressionError, match="unknown name 'g'; allowed: x, y, z, pi, e"):
        Expression.parse("g*2")
    expression = Expression.parse("g*h + x", fields=("g", "h"))
    assert expression.used_fields == {"g", "h"}
    with pytest.raises(ExpressionError, match="allowed: x, y, z, g, h, pi, e"):
        Expression.parse("g*k", fields=("g", "h"))
    points, cells = sample_mesh(SQUARE)
    assert isinstance(expression_target("1+x", points, cells), ExpressionTarget)


@pytest.mark.parametrize(("keywords", "message"), [
    ({"target": "1", "size": "h"}, "either --target or --size"),
    ({"size": "h", "target_field": "q"}, "either --size or --target-field"),
    ({"target": "g", "target_mesh": "b.vtu"}, "either --target or --target-mesh"),
    ({"size": "h", "target_mesh": "b.vtu", "target_field": "q"},
     "either --size or --target-mesh"),
])
def test_conflicts_are_option_errors(keywords, message):
    with pytest.raises(OptionError, match=message):
        Problem(**keywords)
    Problem(target_mesh="b.vtu", target_field="q")  # the field of the background mesh


def test_size_conflict_is_a_usage_error(tmp_path):
    result = invoke("optimize", sample_mesh_path(SQUARE), tmp_path / "out.vtu",
                    "--target", "1", "--size", "h")
    assert result.exit_code == 2
    assert "give either --target or --size, not both" in result.stderr


def sample_mesh_path(name: str):
    return ROOT / "sample_meshes" / name


def test_size_is_a_density_of_size_to_the_minus_k():
    """--size s and --target s**-k are the same J and DJ (2D: k = 2; 3D: k = 3)."""
    for name, k in ((SQUARE, 2), (CUBE, 3)):
        points, cells = sample_mesh(name)
        size = volume_problem(name, make(name, "size", "0.1*(1+x)"))
        density = volume_problem(name, ExpressionTarget.parse(f"(0.1*(1+x))**-{k}"))
        moved = points + 1e-3 * np.sin(7 * points) * ~size.fixed[:, None]
        j1, d1 = size.density.value_and_gradient(moved)
        j2, d2 = density.density.value_and_gradient(moved)
        assert j1 == pytest.approx(j2, rel=1e-10)
        assert np.allclose(d1, d2, rtol=1e-8, atol=1e-12 * np.abs(d2).max())


def test_size_must_be_positive():
    with pytest.raises(ExpressionError, match="size x-0.5"):
        api.prepare(read_mesh(sample_mesh_path(SQUARE)), size="x-0.5")


def test_size_h_keeps_the_input_nearly_where_it_is():
    """--size h asks for the input's own cell sizes: J0 is small next to a real target."""
    mesh = read_mesh(sample_mesh_path(SQUARE))
    own = api.prepare(mesh, size="h").problem
    other = api.prepare(mesh, size="h*(1+3*x)").problem
    points = own.points0
    assert own.density.value(points) < 0.05 * other.density.value(points)


# ---------------------------------------------------------------- cell data, background


def test_cell_field_is_averaged_to_the_nodes():
    """Cell data of the tracked cells: measure-weighted mean at each node, then P1."""
    mesh = read_mesh(sample_mesh_path(SQUARE))
    selection = select_cells(mesh)
    points, cells = selection.points, selection.cells
    rng = np.random.default_rng(1)
    per_cell = 1 + rng.random(len(cells))
    mesh.cell_data["c"] = [np.full(len(block), np.nan) if t != "triangle" else per_cell
                           for t, block in mesh.blocks]
    target = api.prepare(mesh, target_field="c").problem.target
    nodal = cell_to_nodes(points, cells, per_cell)
    assert np.allclose(target.values, nodal)
    node = int(cells[10, 1])
    around = np.flatnonzero((cells == node).any(axis=1))
    volumes = cell_volumes(points, cells)[around]
    assert nodal[node] == pytest.approx(volumes @ per_cell[around] / volumes.sum())
    # a constant cell field is the uniform target
    mesh.cell_data["one"] = [np.full(len(block), 3.0) for _, block in mesh.blocks]
    constant = api.prepare(mesh, target_field="one").problem
    uniform = api.prepare(mesh, target="1").problem
    assert constant.density.value(points) == pytest.approx(uniform.density.value(points),
                                                           rel=1e-12)


def test_cell_field_from_a_file(tmp_path):
    """A VTU file's cell data as --target-field: the run uses the averaged field."""
    points, cells = sample_mesh(SQUARE)
    centre = points[cells].mean(axis=1)
    given = tmp_path / "cells.vtu"
    meshio.write(given, meshio.Mesh(np.column_stack([points, np.zeros(len(points))]),
                                    [("triangle", cells)],
                                    cell_data={"c": [1 + 3 * centre[:, 0]]}))
    result = invoke("optimize", given, tmp_path / "out.vtu", "--target-field", "c",
                    "--shape-weight", "0", "--max-iter", "3", "-q", "--json")
    assert result.exit_code == 6, result.stderr
    summary = json.loads(result.stdout)
    expected = api.prepare(read_mesh(given), target="1+3*x").problem
    assert summary["J0"] == pytest.approx(expected.density.value(points), rel=0.05)
    assert summary["J"] < summary["J0"]


def test_unknown_field_lists_point_and_cell_fields():
    mesh = read_mesh(sample_mesh_path(SQUARE))
    with pytest.raises(MeshError, match="cell fields: gmsh:geometrical, gmsh:physical"):
        api.prepare(mesh, target_field="nope")


def write_background(path, low=-0.1, high=1.1, n=13, fields=None):
    """A structured triangle grid on [low, high]^2 with point fields ``fields``."""
    grid = np.linspace(low, high, n)
    x, y = np.meshgrid(grid, grid, indexing="ij")
    points = np.column_stack([x.ravel(), y.ravel()])
    index = np.arange(n * n).reshape(n, n)
    a, b = index[:-1, :-1].ravel(), index[1:, :-1].ravel()
    c, d = index[1:, 1:].ravel(), index[:-1, 1:].ravel()
    triangles = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    fields = fields or {"q": lambda p: 1 + p[:, 0] + 2 * p[:, 1]}
    mesh = meshio.Mesh(np.column_stack([points, np.zeros(len(points))]),
                       [("triangle", triangles)],
                       point_data={k: f(points) for k, f in fields.items()})
    if path.suffix == ".msh":
        meshio.write(path, mesh, file_format="gmsh22", binary=True)
    else:
        meshio.write(path, mesh)
    return path


@pytest.mark.parametrize("suffix", [".vtu", ".msh"])
@pytest.mark.parametrize("extent", [(-0.1, 1.1), (0.01, 0.99)], ids=["covers", "extrapolates"])
def test_background_mesh_linear_field_is_exact(tmp_path, suffix, extent):
    """A linear point field on any background mesh is that linear function: the same J
    and DJ as the expression, also where the background ends short of the mesh."""
    background = write_background(tmp_path / f"background{suffix}", *extent)
    mesh = read_mesh(sample_mesh_path(SQUARE))
    field = api.prepare(mesh, target_mesh=background).problem
    expression = api.prepare(mesh, target="1+x+2*y").problem
    points = field.points0 + 1e-3 * np.cos(5 * field.points0) * ~field.fixed[:, None]
    j1, d1 = field.density.value_and_gradient(points)
    j2, d2 = expression.density.value_and_gradient(points)
    assert j1 == pytest.approx(j2, rel=1e-9)
    assert np.allclose(d1, d2, atol=1e-9 * np.abs(d2).max())
    assert "background" in field.target.description


def test_background_mesh_field_choice(tmp_path):
    two = {"q": lambda p: 1 + p[:, 0], "r": lambda p: 2 + p[:, 1]}
    background = write_background(tmp_path / "two.vtu", fields=two)
    mesh = read_mesh(sample_mesh_path(SQUARE))
    with pytest.raises(MeshError, match=r"2 scalar point fields \(q, r\), name one"):
        api.prepare(mesh, target_mesh=background)
    target = api.prepare(mesh, target_mesh=background, target_field="r").problem.target
    assert target.value(np.array([[0.5, 0.25]]))[0] == pytest.approx(2.25)
    with pytest.raises(MeshError, match="field 's' of two.vtu does not exist"):
        api.prepare(mesh, target_mesh=background, target_field="s")


def test_background_mesh_must_cover_the_mesh(tmp_path):
    background = write_background(tmp_path / "half.vtu", 0.0, 0.5)
    result = invoke("optimize", sample_mesh_path(SQUARE), tmp_path / "out.vtu",
                    "--target-mesh", background)
    assert result.exit_code == 4
    assert "background mesh half.vtu does not cover the mesh" in result.stderr


def test_background_mesh_cli_run(tmp_path):
    background = write_background(
        tmp_path / "bg.msh", fields={"q": lambda p: 1 + 4 * np.exp(-10 * (p[:, 0] - 0.5) ** 2)})
    result = invoke("optimize", sample_mesh_path(SQUARE), tmp_path / "out.vtu",
                    "--target-mesh", background, "--max-iter", "5", "-q", "--json")
    assert result.exit_code in (0, 6), result.stderr
    summary = json.loads(result.stdout)
    assert summary["J"] < summary["J0"]


def test_a_field_on_degenerate_cells_is_a_mesh_error():
    """Regression (fuzzing, seed 3762): a damaged square whose default target became g
    (the damage made it look graded) raised numpy's LinAlgError from the P1 field."""
    from preshape_cli.errors import MeshError
    from preshape_cli.targets.field import P1Interpolant

    points = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    cells = np.array([[0, 1, 2], [0, 1, 3]])  # the first is flat
    with pytest.raises(MeshError, match="degenerate cells"):
        P1Interpolant(points, cells, np.ones(4))
