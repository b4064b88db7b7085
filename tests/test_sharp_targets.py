"""Targets sharper than the cells (issue 30): the composite cell rules, the exact
derivative of J with refined rules (Taylor tests, also of the Gauss-Newton residuals),
and the equidistribution with accurate cell integrals on the ring, front and shell
families, each improving on the input with defaults."""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np
import pytest
from helpers import TAYLOR_T, sample_mesh, taylor_slope

from preshape_cli.geometry.simplices import cell_volumes, signed_cell_volumes
from preshape_cli.geometry.subdivision import centroid_rule, composite_rule, sub_simplices
from preshape_cli.options import Options
from preshape_cli.problem.tracking import TrackingProblem
from preshape_cli.solve.descent import run
from preshape_cli.solve.gauss_newton import density_jacobian, density_residuals
from preshape_cli.targets.resolved import lumped_projection
from preshape_cli.targets.target import ExpressionTarget
from preshape_cli.terms.equidistribution import figures, ratios

RING = "1 + {A}/cosh({W}*((x-0.5)**2+(y-0.5)**2-0.16))**2"
FRONT = "1+{A}*(1-tanh({B}*(y-0.5-0.25*sin(2*pi*x)))**2)"
SHELL = "1 + {A}/cosh({W}*((x-0.5)**2+(y-0.5)**2+(z-0.5)**2-0.09))**2"


@functools.cache
def unit_grid(n: int, d: int) -> tuple[np.ndarray, np.ndarray]:
    """The unit square cut into n x n squares, each along one diagonal (d = 2), or the
    unit cube into n^3 cubes of 6 Kuhn tetrahedra each (d = 3): points, cells."""
    axes = np.meshgrid(*[np.linspace(0.0, 1.0, n + 1)] * d, indexing="ij")
    points = np.column_stack([a.ravel() for a in axes])
    index = np.arange((n + 1) ** d).reshape((n + 1,) * d)
    corner = index[(slice(0, n),) * d].ravel()
    stride = np.array([index.strides[i] // index.itemsize for i in range(d)])
    cells = []
    for perm in itertools.permutations(range(d)):
        offsets = np.cumsum([0, *stride[list(perm)]])
        cells.append(corner[:, None] + offsets[None, :])
    cells = np.concatenate(cells)
    flip = signed_cell_volumes(points, cells) < 0
    cells[flip, :2] = cells[flip, 1::-1]
    return points, cells


def test_sub_simplices_tile_the_simplex():
    for k, n in ((1, 4), (2, 8), (3, 4)):
        corners = sub_simplices(k, n)[:, :, 1:]  # cartesian coordinates of the vertices
        volumes = np.abs(np.linalg.det(corners[:, 1:] - corners[:, :1])) / math.factorial(k)
        np.testing.assert_allclose(volumes, 1.0 / (math.factorial(k) * n**k), rtol=1e-12)
        bary, weights = composite_rule(k, n)
        assert weights.sum() == pytest.approx(1.0)
        # degree 2 stays exact: the mean of lambda_1^2 over the simplex is 2/((k+1)(k+2))
        assert weights @ bary[:, 1] ** 2 == pytest.approx(2.0 / ((k + 1) * (k + 2)))
        assert centroid_rule(k, n)[1].sum() == pytest.approx(1.0)


def refined_problem(name: str, expr: str) -> TrackingProblem:
    points, cells = sample_mesh(name) if isinstance(name, str) else name
    problem = TrackingProblem.volume(points, cells, ExpressionTarget.parse(expr))
    assert (problem.density.levels > 1).any() and (problem.density.levels == 1).any()
    return problem


SHARP = [("distorted_square.msh", RING.format(A=20, W=200)),
         ("cube.msh", SHELL.format(A=10, W=60))]


def random_direction(problem: TrackingProblem, points: np.ndarray, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v = rng.standard_normal(points.shape)
    v[problem.fixed] = 0.0
    h = cell_volumes(points, problem.tracked_cells).min() ** (1.0 / points.shape[1])
    return v * (0.5 * h / np.abs(v).max())


@pytest.mark.parametrize(("name", "expr"), SHARP, ids=["2d-ring", "3d-shell"])
def test_taylor_refined_rule(name, expr):
    """DJ with refined cell rules is the exact derivative of that J: order 2."""
    problem = refined_problem(name, expr)
    points = problem.points0
    for seed in (0, 1):
        v = random_direction(problem, points, seed)
        slope, r = taylor_slope(problem.density.value, problem.density.value_and_gradient,
                                points, v, TAYLOR_T)
        assert slope == pytest.approx(2.0, abs=0.1), (slope, r)


@pytest.mark.parametrize(("name", "expr"), SHARP[:1], ids=["2d-ring"])
def test_taylor_refined_gauss_newton_residuals(name, expr):
    """The Gauss-Newton residuals' Jacobian on the refined blocks: order 2."""
    problem = refined_problem(name, expr)
    term, points = problem.density, problem.points0
    q_integral = term.state(points).q_integral
    r0 = density_residuals(term, points, q_integral)
    v = random_direction(problem, points, 3)
    jv = np.concatenate([np.einsum("mpad,mad->mp", density_jacobian(term, points, i),
                                   v[term.cells[b.rows]]).ravel()
                         for i, b in enumerate(term.blocks)])
    errors = np.array([np.abs(density_residuals(term, points + t * v, q_integral)
                              - r0 - t * jv).max() for t in TAYLOR_T])
    above = errors > 1e-9 * errors.max()  # the last t are at roundoff
    slope = np.polyfit(np.log(TAYLOR_T[above]), np.log(errors[above]), 1)[0]
    assert slope == pytest.approx(2.0, abs=0.1), errors
    assert 0.5 * np.sum(r0 * r0) == pytest.approx(term.value(points), rel=1e-12)


def test_smooth_sample_targets_keep_the_plain_rule():
    for name, expr in (("distorted_square.msh", "2+cos(5*2*pi*((x-0.35)**2+2*(y-0.4)**2))"),
                       ("cube.msh", "1+0.5*sin(2*pi*x)")):
        points, cells = sample_mesh(name)
        problem = TrackingProblem.volume(points, cells, ExpressionTarget.parse(expr))
        assert (problem.density.levels == 1).all()


def test_accurate_figures_agree_with_4096_points():
    """The adaptive accurate integrals give the 4096-point figures to 3 digits."""
    points, cells = unit_grid(20, 2)
    target = ExpressionTarget.parse(RING.format(A=20, W=200))
    from preshape_cli.targets.density import initial_density

    g = initial_density(points, cells)
    adaptive = figures(ratios(points, points, cells, g, target))
    uniform = figures(ratios(points, points, cells, g, target, points_per_cell=4096))
    for key in adaptive:
        assert adaptive[key] == pytest.approx(uniform[key], rel=1e-3)
    assert uniform["max_min"] == pytest.approx(10.52, abs=0.01)  # the 10.5
    assert uniform["std_mean"] == pytest.approx(1.076, abs=0.001)  # and 1.08


def test_lumped_projection_keeps_the_mass():
    points, cells = unit_grid(20, 2)
    target = ExpressionTarget.parse(RING.format(A=20, W=200))
    u = lumped_projection(points, cells, target)
    from preshape_cli.terms.equidistribution import target_integrals

    mass = cell_volumes(points, cells) @ u[cells].mean(axis=1)
    assert mass == pytest.approx(target_integrals(points, cells, target).sum(), rel=1e-3)
    assert (u > 0).all()


def improves(points0, cells, expr, options=Options()):
    """Run the defaults on (points0, cells) with target ``expr``; the accurate
    equidistribution before and after, and the result."""
    problem = TrackingProblem.volume(points0, cells, ExpressionTarget.parse(expr))
    result = run(problem, options)
    g = problem.density.g
    before = figures(ratios(points0, points0, cells, g, problem.target))
    after = figures(ratios(points0, result.points, cells, g, problem.target))
    assert (signed_cell_volumes(result.points, cells) > 0).all()
    assert after["max_min"] < before["max_min"], (before, after)
    assert after["std_mean"] < before["std_mean"], (before, after)
    return before, after, result


@pytest.mark.parametrize("A", [10, 20])
@pytest.mark.parametrize("W", [50, 100, 200])
def test_ring_family_improves(W, A):
    improves(*unit_grid(20, 2), RING.format(A=A, W=W))


@pytest.mark.parametrize("B", [20, 50])
def test_front_improves(B):
    improves(*unit_grid(20, 2), FRONT.format(A=10, B=B))


def test_ball_shell_improves():
    improves(*unit_grid(6, 3), SHELL.format(A=10, W=30), Options(max_iter=40))


def test_refine_screens_with_the_values_of_js_pass():
    """The screening of DensityTracking.refine takes the plain rule's means and spreads
    from J's pass at the iterate (and evaluates them in the refined cells): the same as
    the plain rule evaluated anew, and the same levels."""
    from preshape_cli.geometry.refinement import cell_integrals, subdivision_levels
    from preshape_cli.geometry.simplices import frozen

    for name, expr in SHARP:
        problem = refined_problem(name, expr)
        term = problem.density
        points = frozen(problem.points0 + 0.1 * random_direction(problem, problem.points0, 4))
        term.value(points)
        means, spread = term.plain_rule_figures(points)
        fresh_means, fresh_spread = cell_integrals(points, term.cells, term.target, 1,
                                                   spread=True)
        np.testing.assert_allclose(means, fresh_means, rtol=1e-13)
        np.testing.assert_allclose(spread, fresh_spread, rtol=1e-13)
        args = (points, term.cells, term.target, term.quadrature_tolerance)
        np.testing.assert_array_equal(
            subdivision_levels(*args, plain=(means, spread), nodes=term.nodes)[0],
            subdivision_levels(*args)[0])
