"""The paper's Example 1 on a discretised unit circle: the normal and tangential parts
of the derivative converge to the closed forms as h -> 0, at a fitted rate."""

from __future__ import annotations

import numpy as np
import pytest

from preshape_cli.examples import example1_derivative, riesz_density
from preshape_cli.surface import node_normals

ALPHA = 0.7
Z = np.array([0.3, -0.2])


def circle(n: int, seed: int = 0):
    """Unit circle with n nodes at jittered angles (jitter 30% of the spacing)."""
    rng = np.random.default_rng(seed)
    angles = (np.arange(n) + 0.3 * rng.uniform(-1, 1, n)) * 2 * np.pi / n
    points = np.column_stack([np.cos(angles), np.sin(angles)])
    cells = np.column_stack([np.arange(n), (np.arange(n) + 1) % n])
    return points, cells


def rotation(x):
    c, s = np.cos(ALPHA), np.sin(ALPHA)
    return x @ np.array([[c, -s], [s, c]]).T


# target map, closed-form normal part g.n, closed-form tangential part g.tau.
# These follow from Eq_ExamplePreShapeGeneral, g = phi - phi~ = x - phi~(x) with n = x:
# the paper prints +sin(alpha) for the rotation and +<n, z>, +<tau, z> for the
# translation, the signs of phi~ - phi; the rescaling case agrees with it.
CASES = {
    "rescaling": (lambda x: ALPHA * x, lambda n, t: 1 - ALPHA, lambda n, t: 0.0 * n[:, 0]),
    "rotation": (rotation, lambda n, t: 1 - np.cos(ALPHA), lambda n, t: -np.sin(ALPHA)),
    "translation": (lambda x: x + Z, lambda n, t: -(n @ Z), lambda n, t: -(t @ Z)),
}


def parts_error(n: int, case: str) -> float:
    points, cells = circle(n)
    target_map, normal_exact, tangential_exact = CASES[case]
    density = riesz_density(points, cells, example1_derivative(points, cells, target_map))
    normals = node_normals(points, cells)
    tangents = np.column_stack([-normals[:, 1], normals[:, 0]])
    exact_normals = points  # the unit circle's outer normal at its nodes
    exact_tangents = np.column_stack([-points[:, 1], points[:, 0]])
    normal_part = np.einsum("nd,nd->n", density, normals)
    tangential_part = np.einsum("nd,nd->n", density, tangents)
    return max(
        np.abs(normal_part - normal_exact(exact_normals, exact_tangents)).max(),
        np.abs(tangential_part - tangential_exact(exact_normals, exact_tangents)).max(),
    )


@pytest.mark.parametrize("case", sorted(CASES))
def test_example1_parts_converge_to_closed_forms(case):
    sizes = np.array([50, 100, 200, 400, 800])
    errors = np.array([parts_error(n, case) for n in sizes])
    rate = -np.polyfit(np.log(sizes), np.log(errors), 1)[0]
    assert errors[-1] < 1e-2
    assert rate >= 0.9, (errors, rate)


def test_example1_rescaling_has_no_tangential_part_on_a_regular_polygon():
    n = 64
    angles = np.arange(n) * 2 * np.pi / n
    points = np.column_stack([np.cos(angles), np.sin(angles)])
    cells = np.column_stack([np.arange(n), (np.arange(n) + 1) % n])
    density = riesz_density(points, cells,
                            example1_derivative(points, cells, lambda x: ALPHA * x))
    normals = node_normals(points, cells)
    tangential = density - np.einsum("nd,nd->n", density, normals)[:, None] * normals
    assert np.abs(tangential).max() < 1e-12
