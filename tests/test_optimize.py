"""The descent on the paper's examples, through the Python API with default options."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from preshape_cli.api import optimize
from preshape_cli.descent import StopReason
from preshape_cli.mesh_io import read_mesh, select_cells

SAMPLES = Path(__file__).resolve().parents[1] / "sample_meshes"
SQUARE = SAMPLES / "distorted_square.msh"
CUBE = SAMPLES / "cube.msh"
GRADED = "2+cos(5*2*pi*((x-0.35)**2+2*(y-0.4)**2))"
CUBE_TARGET = "1+0.8*sin(2*pi*x)*sin(pi*y)"
# The paper: plain descent along -U, each line search from c, metric on the current mesh.
PAPER = dict(method="gradient", step_rule="paper", metric_update=1, gtol=0, ftol=0)

#: J of the paper method (gradient, step rule paper, c = 0.01) on the distorted square with
#: the uniform target, after 1, 5 and 20 iterations (computed once with this code).
PINNED_J = {0: 0.12153046999534035, 1: 0.020988438948532175, 5: 0.003883269488946921,
            20: 0.0032457319336960276}


@pytest.fixture(scope="module")
def uniform():
    return optimize(SQUARE)


@pytest.fixture(scope="module")
def graded():
    return optimize(SQUARE, target=GRADED)


@pytest.fixture(scope="module")
def cube():
    return optimize(CUBE, target=CUBE_TARGET)


@pytest.fixture(scope="module")
def paper20():
    return optimize(SQUARE, max_iter=20, **PAPER)


def input_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    selection = select_cells(read_mesh(path))
    return selection.points, selection.cells


def percentiles(result) -> tuple[float, float]:
    ratio = result.cell_fields()["density_ratio"]
    low, high = np.percentile(ratio, [1, 99])
    return float(low), float(high)


def test_uniform_target_reaches_paper_density(uniform):
    assert uniform.converged, uniform.stop_reason
    assert uniform.J0 / uniform.J >= 25
    low, high = percentiles(uniform)
    assert 0.93 <= low and high <= 1.07, (low, high)


def test_graded_target_reaches_paper_density(graded):
    assert graded.converged, graded.stop_reason
    assert graded.J0 / graded.J >= 20
    low, high = percentiles(graded)
    assert 0.90 <= low and high <= 1.15, (low, high)


def test_cube_graded_target(cube):
    """3D: J falls at least 10 times with no inverted tetrahedron (issue 2)."""
    assert cube.converged, cube.stop_reason
    assert cube.J0 / cube.J >= 10
    assert all(r.inverted_cells == 0 for r in cube.history)


@pytest.mark.parametrize("name", ["uniform", "graded", "cube", "paper20"])
def test_invariants(name, request):
    result = request.getfixturevalue(name)
    path = CUBE if name == "cube" else SQUARE
    points0, cells0 = input_mesh(path)
    problem = result.problem
    assert [r.iteration for r in result.history] == list(range(len(result.history)))
    assert all(r.inverted_cells == 0 for r in result.history)
    assert problem.fixed.any()
    assert np.array_equal(result.points[problem.fixed], points0[problem.fixed])
    assert np.array_equal(problem.tracked_cells, cells0)
    assert np.array_equal(problem.points0, points0)
    assert result.points.shape == points0.shape
    assert np.isfinite(result.points).all()
    assert not np.array_equal(result.points, points0)
    js = [r.J for r in result.history]
    assert all(b <= a for a, b in zip(js, js[1:])), "J increased"
    assert result.J0 == js[0] and result.J == js[-1]
    assert result.J < result.J0


def test_fields(uniform):
    n, d = uniform.points.shape
    m = len(uniform.problem.tracked_cells)
    cell = uniform.cell_fields()
    point = uniform.point_fields()
    assert set(cell) == {"density_ratio", "radius_ratio"}
    assert all(v.shape == (m,) for v in cell.values())
    assert {"g", "target", "density", "displacement"} <= set(point)
    assert point["displacement"].shape == (n, d)
    np.testing.assert_array_equal(point["displacement"], uniform.points - uniform.problem.points0)
    assert (cell["radius_ratio"] > 0).all() and (cell["radius_ratio"] <= 1 + 1e-12).all()


def test_pinned_paper_values(paper20):
    assert paper20.stop_reason == StopReason.MAX_ITER
    assert paper20.iterations == 20
    for iteration, value in PINNED_J.items():
        assert paper20.history[iteration].J == pytest.approx(value, rel=1e-6), iteration


def test_pinned_paper_value_after_one_iteration():
    result = optimize(SQUARE, max_iter=1, **PAPER)
    assert result.iterations == 1
    assert result.J == pytest.approx(PINNED_J[1], rel=1e-6)


def test_paper_method_decreases_monotonically(paper20):
    js = np.array([r.J for r in paper20.history])
    assert (np.diff(js) < 0).all()
    assert all(r.step == pytest.approx(0.01) for r in paper20.history[1:])


def test_deterministic(uniform):
    again = optimize(SQUARE)
    assert np.array_equal(again.points, uniform.points)
    assert [r.J for r in again.history] == [r.J for r in uniform.history]


def test_callback_can_stop():
    seen = []

    def callback(record):
        seen.append(record.iteration)
        return record.iteration == 2

    result = optimize(SQUARE, callback=callback)
    assert result.stop_reason == StopReason.INTERRUPTED
    assert seen == [0, 1, 2]
    assert result.iterations == 2
