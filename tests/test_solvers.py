"""The metric solvers: each solves the reduced metric system to its tolerance, ``auto``
picks by size and dimension, and a descent gives the same result with each of them."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import sample_mesh

from preshape_cli.geometry.topology import boundary_point_mask
from preshape_cli.metric.assembly import MetricAssembler
from preshape_cli.metric.solvers import (
    AMG_RTOL,
    CG_RTOL,
    SOLVERS,
    choose_solver,
    rigid_motions,
)
from preshape_cli.options import Options
from preshape_cli.problem.tracking import TrackingProblem
from preshape_cli.solve.descent import run
from preshape_cli.targets.target import ExpressionTarget

MESHES = ["distorted_square.msh", "cube.msh"]
TARGET = "1+0.5*sin(2*pi*x)*cos(2*pi*y)"


def metric_system(name: str):
    points, cells = sample_mesh(name)
    fixed = boundary_point_mask(len(points), cells)
    assembler = MetricAssembler(cells, len(points), points.shape[1], fixed)
    matrix, _ = assembler.assemble(points, np.ones(len(cells)), 0.02, 1.0)
    rng = np.random.default_rng(0)
    rhs = rng.standard_normal(matrix.shape[0])
    return matrix, rhs, rigid_motions(points, assembler.free_dofs)


@pytest.mark.parametrize("name", MESHES)
@pytest.mark.parametrize("solver", sorted(SOLVERS))
def test_solver_reaches_its_tolerance(name, solver):
    matrix, rhs, near_null = metric_system(name)
    solve = SOLVERS[solver](matrix, near_null)
    tolerance = {"direct": 1e-10, "cg": CG_RTOL, "amg": AMG_RTOL}[solver]
    solution = solve(rhs, None)
    assert np.linalg.norm(matrix @ solution - rhs) <= tolerance * np.linalg.norm(rhs)
    # A warm start from the solution itself is already converged.
    again = solve(rhs, solution)
    assert np.linalg.norm(matrix @ again - rhs) <= tolerance * np.linalg.norm(rhs)


def test_auto_picks_direct_for_2d_up_to_a_million_unknowns():
    assert choose_solver("auto", 1_200_000, 2) is SOLVERS["direct"]
    assert choose_solver("auto", 1_200_001, 2) is SOLVERS["amg"]
    assert choose_solver("auto", 30_000, 3) is SOLVERS["direct"]
    assert choose_solver("auto", 30_001, 3) is SOLVERS["amg"]
    assert choose_solver("cg", 10, 2) is SOLVERS["cg"]


def test_direct_is_qdldl_on_small_triangle_meshes_only():
    """QDLDL below LDL_MAX_2D unknowns in 2D, where it is faster; SuperLU above it and
    on tetrahedra, whose fill it factors faster."""
    from preshape_cli.metric.solvers import LDL_MAX_2D, factor_ldl

    assert choose_solver("auto", 4414, 2) is factor_ldl
    assert choose_solver("direct", LDL_MAX_2D, 2) is factor_ldl
    assert choose_solver("direct", LDL_MAX_2D + 1, 2) is SOLVERS["direct"]
    assert choose_solver("direct", 4414, 3) is SOLVERS["direct"]


@pytest.mark.parametrize("name", MESHES)
def test_descent_is_the_same_with_every_solver(name):
    """Ten iterations with AMG-CG or Jacobi-CG end where the direct solve ends: the
    iterative tolerance only perturbs the step, not where the descent goes."""
    points, cells = sample_mesh(name)
    results = {}
    for solver in sorted(SOLVERS):
        problem = TrackingProblem.volume(points, cells, ExpressionTarget.parse(TARGET))
        results[solver] = run(problem, Options(solver=solver, method="lbfgs", max_iter=10,
                                             gtol=0, ftol=0))
    direct = results["direct"]
    assert direct.J < 0.2 * direct.J0
    for solver, result in results.items():
        assert result.J == pytest.approx(direct.J, rel=0.02), solver
        assert result.history[0].grad_norm == pytest.approx(direct.history[0].grad_norm,
                                                            rel=1e-3), solver


def test_every_solver_choice_has_a_factory():
    from preshape_cli.metric.solvers import SOLVERS
    from preshape_cli.options import SOLVER_CHOICES

    assert SOLVER_CHOICES == ("auto", *SOLVERS)
