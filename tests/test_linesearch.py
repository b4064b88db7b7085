"""The backtracking line search (preshape_cli.solve.linesearch): repairs have their own
budget, so that a step that keeps pushing new cells below the floor is halved in the
end instead of using up the search."""

from __future__ import annotations

import numpy as np
import pytest

from preshape_cli.solve.linesearch import backtracking


def quadratic(x: np.ndarray) -> float:
    return float(0.5 * np.sum(x * x))


def test_a_repair_that_never_ends_does_not_use_up_the_trials():
    """A repair that always offers a new direction while steps longer than 0.1 stay
    inadmissible (the disk at 1.9e4 nodes: 40 repairs at t = 1, then failure): after
    its 40 repairs the search halves t and finds a step."""
    x = np.ones((10, 2))
    gradient = x.copy()
    calls = []

    def admissible(candidate):
        return bool(np.abs(candidate - x).max() <= 0.1)

    def repair(candidate, direction):
        calls.append(1)
        return direction * 0.999, float(np.sum(gradient * direction * 0.999))

    result = backtracking(x, gradient, quadratic(x), float(np.sum(gradient * gradient)),
                          1.0, quadratic, admissible, repair=repair)
    assert result.accepted and result.step <= 0.1
    assert quadratic(result.points) < quadratic(x)
    assert len(calls) == 40 and result.step == 1 / 16


def test_a_repair_that_helps_is_taken_at_the_same_step():
    x = np.ones((4, 2))
    gradient = x.copy()
    held = gradient.copy()
    held[0] = 0.0

    def admissible(candidate):
        return bool(np.allclose(candidate[0], x[0]))  # node 0 must not move

    def repair(candidate, direction):
        return held, float(np.sum(gradient * held))

    result = backtracking(x, gradient, quadratic(x), float(np.sum(gradient * gradient)),
                          0.5, quadratic, admissible, repair=repair)
    assert result.accepted and result.step == 0.5 and result.trials == 2
    np.testing.assert_array_equal(result.points[0], x[0])


def test_node_sizes_are_the_smallest_altitudes():
    """node_sizes: the smallest altitude of the cells around each node; a right
    triangle with legs 1 and 2 (altitudes 2, 1 and 2/sqrt(5)) and a second one."""
    from preshape_cli.geometry.simplices import node_sizes

    points = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0], [5.0, 5.0], [6.0, 5.0],
                       [5.0, 6.0], [9.0, 9.0]])
    cells = np.array([[0, 1, 2], [3, 4, 5]])
    sizes = node_sizes(points, cells)
    np.testing.assert_allclose(sizes[:6], [2 / 5**0.5] * 3 + [2**-0.5] * 3)
    assert sizes[6] == np.inf  # in no cell


def test_the_capped_first_step_moves_no_node_by_more_than_a_quarter_of_its_size():
    from preshape_cli.solve.linesearch import FIRST_MOVE, capped_step

    direction = np.array([[3.0, 4.0], [0.0, 0.0], [1.0, 0.0]])
    sizes = np.array([10.0, 1e-9, 0.1])
    t = capped_step(1.0, direction, sizes)
    moves = t * np.linalg.norm(direction, axis=1) / sizes
    assert moves.max() == pytest.approx(FIRST_MOVE)
    assert capped_step(1e-6, direction, sizes) == 1e-6  # a smaller step stays
    assert capped_step(0.5, np.zeros((3, 2)), sizes) == 0.5  # nothing moves


def test_lbfgs_first_search_starts_at_the_cap():
    """The sample cube: the first L-BFGS search starts where the fastest node moves by a
    quarter of its size (smaller than --step's 0.01 there) and takes it at once."""
    from helpers import SAMPLES

    from preshape_cli.api import optimize

    r = optimize(str(SAMPLES / "cube.msh"), target="1+0.5*sin(2*pi*x)", method="lbfgs",
                 max_iter=1)
    assert r.history[1].line_search_trials == 1
    assert r.history[1].step < 0.01
