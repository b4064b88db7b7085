"""The Gauss-Newton / Levenberg-Marquardt method (preshape_cli.solve.gauss_newton): Taylor
tests of the residual Jacobian and of the angle term's corner gradients, the
Gauss-Newton matrix against finite differences of DJ at a zero-residual point, and runs."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import SAMPLES, TAYLOR_T, sample_mesh

from preshape_cli.api import optimize
from preshape_cli.geometry.simplices import cell_angles, row_blocks
from preshape_cli.options import AUTO_GAUSS_NEWTON_NODES, AUTO_GAUSS_NEWTON_NODES_3D, Options
from preshape_cli.problem.tracking import TrackingProblem
from preshape_cli.solve.gauss_newton import (
    LevenbergMarquardt,
    density_jacobian,
    density_residuals,
    split_projection,
)
from preshape_cli.targets.target import ExpressionTarget
from preshape_cli.terms.angle import AngleShape
from preshape_cli.terms.objective import Objective

GRADED = "2+cos(5*2*pi*((x-0.35)**2+2*(y-0.4)**2))"
DISK_TARGET = "1+8*exp(-20*((x+0.3)**2+(y-0.2)**2))"
NACA = SAMPLES.parent / "tests" / "data" / "naca0012_5deg_6814.su2"


def random_direction(points: np.ndarray, fixed: np.ndarray, cells: np.ndarray,
                     seed: int) -> np.ndarray:
    """V (N, d), zero on ``fixed``, max |V_i| = the shortest edge."""
    rng = np.random.default_rng(seed)
    v = rng.standard_normal(points.shape)
    v[fixed] = 0.0
    edges = np.concatenate([cells[:, [a, b]] for a in range(cells.shape[1])
                            for b in range(a + 1, cells.shape[1])])
    h = np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1).min()
    return v * (h / np.abs(v).max())


def slope_of(residuals: np.ndarray, ts: np.ndarray = TAYLOR_T) -> float:
    above = residuals > 1e-14 * residuals.max()
    return float(np.polyfit(np.log(ts[above]), np.log(residuals[above]), 1)[0])


def jacobian_times(term, points: np.ndarray, v: np.ndarray) -> np.ndarray:
    """J V (M, P): sum_a dr_Cp/dx_a . V_a."""
    out = np.empty((len(term.cells), len(term.weights)))
    for block in row_blocks(len(term.cells)):
        jac = density_jacobian(term, points, block)
        out[block] = np.einsum("mpad,mad->mp", jac, v[term.cells[block]])
    return out


@pytest.mark.parametrize(("name", "expr"), [("distorted_square.msh", GRADED),
                                            ("distorted_square.msh", "1"),
                                            ("cube.msh", "1+0.5*sin(2*pi*x)*cos(pi*y)+0.3*z")])
def test_residual_jacobian_taylor_second_order(name, expr):
    points, cells = sample_mesh(name)
    problem = TrackingProblem.volume(points, cells, ExpressionTarget.parse(expr))
    term = problem.density
    q_integral = term.state(points).q_integral
    r0 = density_residuals(term, points, q_integral)
    for seed in (0, 1):
        v = random_direction(points, problem.fixed, cells, seed)
        jv = jacobian_times(term, points, v)
        errors = np.array([np.abs(density_residuals(term, points + t * v, q_integral)
                                  - r0 - t * jv).max() for t in TAYLOR_T])
        assert slope_of(errors) == pytest.approx(2.0, abs=0.1), errors


def test_residuals_square_to_j():
    """1/2 sum r^2 with the current Q is the density term's J."""
    points, cells = sample_mesh("distorted_square.msh")
    problem = TrackingProblem.volume(points, cells, ExpressionTarget.parse(GRADED))
    moved = points + 0.3 * random_direction(points, problem.fixed, cells, 0)
    r = density_residuals(problem.density, moved, problem.density.state(moved).q_integral)
    assert 0.5 * np.sum(r * r) == pytest.approx(problem.density.value(moved), rel=1e-12)


@pytest.mark.parametrize(("name", "min_angle"), [("distorted_square.msh", 30.0),
                                                 ("cube.msh", 15.0)])
def test_corner_gradients_taylor_second_order(name, min_angle):
    points, cells = sample_mesh(name)
    term = AngleShape(points, cells, min_angle)
    rows = np.arange(len(cells))
    fixed = np.zeros(len(points), dtype=bool)
    log0, grads = term.corner_gradients(points, rows)
    for seed in (0, 1):
        v = random_direction(points, fixed, cells, seed)
        dv = np.einsum("mnad,mad->mn", grads, v[cells])
        errors = np.array([np.abs(term.corner_gradients(points + t * v, rows)[0]
                                  - log0 - t * dv).max() for t in TAYLOR_T])
        assert slope_of(errors) == pytest.approx(2.0, abs=0.1), errors


def uniform_grid(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The unit square, n x n squares of two equal triangles: g is constant on it."""
    x, y = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1), indexing="ij")
    points = np.column_stack([x.ravel(), y.ravel()])
    index = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b = index[:-1, :-1].ravel(), index[1:, :-1].ravel()
    c, d = index[1:, 1:].ravel(), index[:-1, 1:].ravel()
    return points, np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])


def test_gauss_newton_matrix_is_the_hessian_at_zero_residual():
    """At a zero-residual point (equal cells, uniform target) the Hessian of J is
    J_r^T J_r; with the boundary fixed dQ[V] = 0, so the Q-frozen Gauss-Newton matrix
    times v matches central differences of DJ to O(t^2)."""
    points, cells = uniform_grid(8)
    problem = TrackingProblem.volume(points, cells, ExpressionTarget.parse("1"),
                                     boundary="fixed")
    assert problem.density.value(points) < 1e-28
    newton = LevenbergMarquardt(problem, Objective([(1.0, problem.density)]))
    hessian = newton.matrix(points)
    restrict = newton.assembler.restrict
    v = random_direction(points, problem.fixed, cells, 0)
    hv = hessian @ restrict(v)
    errors = []
    for t in (1e-2, 1e-3, 1e-4):
        plus = problem.density.value_and_gradient(points + t * v)[1]
        minus = problem.density.value_and_gradient(points - t * v)[1]
        errors.append(np.abs(restrict(plus - minus) / (2 * t) - hv).max())
    assert errors[-1] < 1e-6 * np.abs(hv).max()
    assert slope_of(np.array(errors), np.array([1e-2, 1e-3, 1e-4])) == pytest.approx(
        2.0, abs=0.2), errors


def test_split_projection_is_the_tangential_split():
    points, cells = sample_mesh("disk_with_hole.msh")
    problem = TrackingProblem.volume(points, cells, ExpressionTarget.parse(DISK_TARGET))
    p = split_projection(problem, points)
    v = random_direction(points, problem.fixed, cells, 0)
    assert np.allclose(np.einsum("nij,nj->ni", p, v), problem.split(v, points))
    assert split_projection(TrackingProblem.volume(points, cells, problem.target,
                                                   boundary="fixed"), points) is None


@pytest.mark.parametrize(("target", "band", "today"), [
    ("1", (0.93, 1.07), 63), (GRADED, (0.90, 1.15), 77)])
def test_paper_squares_with_defaults(target, band, today):
    """Issue 14: with defaults (Gauss-Newton by --method auto) the paper's squares meet
    issue 8's bounds in fewer iterations than the 63 / 77 of before. Measured: 18 and
    24 iterations, 0.959..1.039 / 0.909..1.126, smallest angle 28.6 / 27.7 degrees,
    1st percentile 29.5 / 28.8."""
    r = optimize(SAMPLES / "distorted_square.msh", target=target)
    assert r.converged and r.iterations < today
    ratio = r.cell_fields()["density_ratio"]
    assert band[0] <= np.percentile(ratio, 1) and np.percentile(ratio, 99) <= band[1]
    angles = cell_angles(r.points, r.problem.tracked_cells).min(axis=1)
    assert angles.min() >= 20.0 and np.percentile(angles, 1) >= 28.0


def test_naca_relative_target_with_defaults():
    """Issue 14: SU2's NACA0012 with the relative target and defaults: exit 0, J0/J >= 3,
    smallest angle >= min(input, 15). Measured: 30 iterations, J0/J 25.7, 27.4 -> 15.0
    degrees (L-BFGS: the iteration cap at J0/J 11.4)."""
    r = optimize(NACA, target="g*(1+3*exp(-((x-1.3)**2+y**2)/0.05))")
    assert r.converged and r.stop_reason.exit_code == 0
    assert r.J0 / r.J >= 3
    cells = r.problem.tracked_cells
    before = cell_angles(r.problem.points0, cells).min()
    assert cell_angles(r.points, cells).min() >= min(before, 15.0) - 1e-9


def test_auto_method():
    """--method auto: Gauss-Newton with the shape terms on, on planar triangle meshes of
    up to AUTO_GAUSS_NEWTON_NODES nodes and on tetrahedral meshes (a surface in a
    tetrahedral hold-all too) of up to AUTO_GAUSS_NEWTON_NODES_3D; L-BFGS otherwise;
    the same choice with --backend petsc."""
    auto = Options()
    assert auto.method == "auto"
    assert auto.method_for(3, 2211, 2) == "gauss-newton"
    assert auto.method_for(3, AUTO_GAUSS_NEWTON_NODES + 1, 2) == "lbfgs"
    assert auto.method_for(3, 2211, 3, 4) == "gauss-newton"  # a surface in a hold-all
    assert auto.method_for(3, 2211, 3) == "lbfgs"  # a standalone surface
    assert auto.method_for(4, 2211, 3) == "gauss-newton"
    assert auto.method_for(4, AUTO_GAUSS_NEWTON_NODES_3D, 3) == "gauss-newton"
    assert auto.method_for(4, AUTO_GAUSS_NEWTON_NODES_3D + 1, 3) == "lbfgs"
    assert auto.method_for(2, 2211, 2) == "lbfgs"  # curves
    assert auto.method_for(2, 2211, 3) == "lbfgs"
    assert Options(shape_weight=0.0).method_for(3, 2211, 2) == "lbfgs"
    assert Options(shape_weight=0.0).method_for(4, 2211, 3) == "lbfgs"
    petsc = Options(backend="petsc")
    for shape in ((3, 2211, 2), (3, AUTO_GAUSS_NEWTON_NODES + 1, 2), (3, 2211, 3, 4),
                  (3, 2211, 3), (4, 2211, 3), (4, AUTO_GAUSS_NEWTON_NODES_3D + 1, 3),
                  (2, 2211, 2)):
        assert petsc.method_for(*shape) == auto.method_for(*shape), shape
    assert Options(backend="petsc", shape_weight=0.0).method_for(4, 2211, 3) == "lbfgs"
    assert Options(method="gradient").method_for(3, 2211, 2) == "gradient"


def test_pattern_factorisations_solve_as_factor_direct():
    """The Gauss-Newton systems' factorisations (PatternLDL on triangles, ReorderedDirect
    on tetrahedra) reuse what the first matrix of a pattern gave them (QDLDL's ordering
    and symbolic factors, SuperLU's MMD ordering): on later matrices of that pattern,
    and on a matrix of a new pattern, they solve as a fresh factor_direct does."""
    import scipy.sparse as sp

    from preshape_cli.metric.solvers import PatternLDL, ReorderedDirect, factor_direct

    points, cells = sample_mesh("disk_with_hole.msh")
    problem = TrackingProblem.volume(points, cells, ExpressionTarget.parse(DISK_TARGET))
    newton = LevenbergMarquardt(problem, Objective([(1.0, problem.density)]))
    assert isinstance(newton.factor, PatternLDL)
    hessian = newton.matrix(points).tocsr()
    rng = np.random.default_rng(0)
    for factor in (PatternLDL(), ReorderedDirect()):
        for damping in (1.0, 1e-3, 10.0, "new pattern", 1e-2):
            if damping == "new pattern":  # the identity's pattern: a fresh start
                system = (sp.eye(hessian.shape[0], format="csr") * 2.0).tocsr()
            else:
                system = (hessian + damping * sp.eye(hessian.shape[0], format="csr")).tocsr()
            rhs = rng.standard_normal(system.shape[0])
            expected = factor_direct(system)(rhs)
            np.testing.assert_allclose(factor(system)(rhs), expected, rtol=0,
                                       atol=1e-10 * np.abs(expected).max())


def test_pattern_ldl_falls_back_on_a_singular_update():
    """QDLDL's update does not report a zero pivot; PatternLDL's solve checks its
    residual and solves with factor_direct instead (here: SuperLU on a matrix whose
    leading 2x2 block is singular but which is nonsingular as a whole, so a pivoting LU
    solves it while LDL without pivoting cannot)."""
    import scipy.sparse as sp

    from preshape_cli.metric.solvers import PatternLDL

    pattern = sp.csr_matrix(np.ones((3, 3)))
    ldl = PatternLDL()
    ldl(sp.csr_matrix((np.array([4.0, 1, 1, 1, 4, 1, 1, 1, 4]), pattern.indices,
                       pattern.indptr), shape=(3, 3)))
    indefinite = sp.csr_matrix((np.array([1.0, 1, 0, 1, 1, 1, 0, 1, 1]), pattern.indices,
                                pattern.indptr), shape=(3, 3))
    rhs = np.array([1.0, 2.0, 3.0])
    solution = ldl(indefinite)(rhs)
    np.testing.assert_allclose(indefinite @ solution, rhs, atol=1e-12)


def test_inexact_cg_gives_a_descent_direction_even_truncated():
    """inexact_cg from 0 on an SPD system: every truncation (1, 3, 10 iterations) is a
    descent direction (rhs . U > 0) whose model decrease grows with the iterations, and
    a converged solve meets its relative residual."""
    import scipy.sparse as sp

    from preshape_cli.solve.gauss_newton import inexact_cg

    rng = np.random.default_rng(0)
    n = 200
    a = sp.random(n, n, density=0.05, random_state=1)
    matrix = (a @ a.T + sp.diags(np.logspace(-3, 2, n))).tocsr()
    rhs = rng.standard_normal(n)
    decreases = []
    for iterations in (1, 3, 10):
        u, taken = inexact_cg(matrix, rhs, 1e-12, max_iterations=iterations)
        assert taken == iterations and rhs @ u > 0
        decreases.append(rhs @ u - 0.5 * u @ (matrix @ u))
    assert decreases[0] < decreases[1] < decreases[2]
    u, taken = inexact_cg(matrix, rhs, 1e-6, max_iterations=10_000)
    assert np.linalg.norm(matrix @ u - rhs) <= 1e-6 * np.linalg.norm(rhs)


def test_auto_solves_3d_systems_inexactly():
    """--solver auto: the damped systems of tetrahedra are solved by inexact CG (no
    factorisation per iteration); the direction still lowers J's quadratic model."""
    points, cells = sample_mesh("cube.msh")
    problem = TrackingProblem.volume(points, cells, ExpressionTarget.parse("1+0.5*sin(2*pi*x)"))
    objective = Objective([(1.0, problem.density)])
    newton = LevenbergMarquardt(problem, objective)
    assert newton.inexact and newton.factor is None
    assert not LevenbergMarquardt(problem, objective, solver="direct").inexact


def test_symmetric_scatter_is_the_full_sum():
    """MetricAssembler.scatter sums the components a <= b and mirrors the others: the
    same matrix as summing every component of symmetric element matrices (COO)."""
    import scipy.sparse as sp

    from preshape_cli.metric.assembly import MetricAssembler

    points, cells = sample_mesh("cube.msh")
    n, d = points.shape
    fixed = np.zeros(n, dtype=bool)
    fixed[::7] = True
    rng = np.random.default_rng(2)
    k1 = cells.shape[1]
    local = rng.standard_normal((len(cells), k1 * d, k1 * d))
    local = (local + np.swapaxes(local, 1, 2)).reshape(len(cells), k1, d, k1, d)
    assembler = MetricAssembler(cells, n, d, fixed)
    matrix = assembler.scatter(np.moveaxis(local, (2, 4), (0, 1)))
    dofs = (cells[:, :, None] * d + np.arange(d)).reshape(len(cells), -1)
    rows = np.repeat(dofs, k1 * d, axis=1).ravel()
    cols = np.tile(dofs, (1, k1 * d)).ravel()
    full = sp.csr_matrix((local.reshape(len(cells), -1).ravel(), (rows, cols)),
                         shape=(n * d, n * d))
    free = assembler.free_dofs
    difference = abs(matrix - full[free][:, free])
    assert difference.max() <= 1e-12 * abs(full).max()
