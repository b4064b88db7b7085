"""A term of J that keeps each region's area/volume where nodes slide on curved geometry.

Nodes that slide on a curved boundary or interface stay on its reconstruction (or on
the CAD geometry), so the shape does not move; but the mesh's own measure, the area of
its polygon (2D) or the volume of its polyhedron (3D), still changes when they
redistribute: each chord of a circle of radius r spanning an angle a cuts off
``r^2 (a - sin a) / 2``, so moving nodes along the circle changes the polygon's area at
second order in the spacing (module ``bench/disk_spacing.py``). On the disk with a hole
and issue 14's 9:1 Gaussian, 66 Gauss-Newton iterations changed the polygon's area by
-8.8e-5 along the outer circle and +1.1e-4 along the hole.

A hard constraint ``V_r(X) = V_r(X0)`` does not work: uniform spacing maximises the
polygon's area among nodes on a circle, so around the input the constraint's gradient
vanishes and the feasible set shrinks to the input's spacing (during development, with
the change bounded by 1e-5 through a projection, or by a cubic barrier at 5e-6, the
disk stopped after 8-21 iterations at J0/J 1.1-7.7 instead of 220). A penalty trades
instead:

    J_V(X) = 1/2 sum_r ((V_r(X) - V_r(X0)) / V_r(X0))^2,

weighted by ``--measure-weight`` (absolute: J's density term is unit-free, and so is a
relative change). V_r is computed from the outward-oriented facets of region r's
boundary (divergence theorem, exact for any node positions, since it telescopes the
cells' signed volumes):

    V_r(X) = sum_{F in boundary(r)} det(x_F1 - o, ..., x_Fd - o) / d!,

o a fixed origin (the input's centroid, for rounding), so its derivative lives on the
region boundaries only: d det / d x_Fa is the cofactor, in 2D ``(b_y, -b_x)/2`` for the
first node of a segment (a, b) and ``(-a_y, a_x)/2`` for the second, in 3D
``(x_b - o) x (x_c - o) / 6`` cyclically.

The term is built only where a measure can change: volume meshes whose slider has
nodes on curved patches or on 3D feature lines (straight sides and planar faces keep
it exactly), not with ``--projection polygon``, which stays as it was for comparison,
and only on regions whose curves the input resolves: where a curved facet's
reconstruction leaves its chord by more than ``--geometry-tolerance`` of the extent
(the nodes the smooth projection holds, and that only ``--geometry`` lets slide),
redistributing a few nodes changes the polygon so much that the term would pin them
(a disk with a circular inclusion of 20 nodes, h = 0.08, on its CAD geometry: J0/J
12.3 after 30 iterations, 1.1 with the inclusion under the term, whose area still
changes by 1.4e-3; ``tests/test_reconstruct.py``).
Its derivative at a sliding node is mostly normal to the boundary, so what drives the
descent, its tangential part, is the spacing's second-order effect: the term trades
that effect against the density and does not pin the nodes. The Gauss-Newton matrix
leaves its curvature to the damping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .boundary import outward_facets
from .geometry import cross, determinants


@dataclass
class MeasureTerm:
    """J_V on the region boundaries (module docstring).

    facets : (K, d) outward-oriented facets of every region's boundary.
    facet_region : (K,) the region each facet bounds.
    origin : (d,) the fixed origin o.
    measures0 : (R,) V_r(X0).
    """

    facets: np.ndarray
    facet_region: np.ndarray
    origin: np.ndarray
    measures0: np.ndarray
    counts_for_gtol: bool = False

    @classmethod
    def from_regions(cls, points0: np.ndarray, cells: np.ndarray, region: np.ndarray,
                     left_out: np.ndarray) -> MeasureTerm | None:
        """The term for the volume cells (M, d+1) with a region (M,) each, on the
        regions whose boundary has none of the ``left_out`` (N,) bool nodes; None when
        that leaves no region."""
        facets, cell = outward_facets(points0, cells, region)
        facet_region = region[cell]
        dropped = np.zeros(int(region.max()) + 1, dtype=bool)
        np.logical_or.at(dropped, facet_region, left_out[facets].any(axis=1))
        kept = ~dropped[facet_region]
        if not kept.any():
            return None
        used, facet_region = np.unique(facet_region[kept], return_inverse=True)
        facets = facets[kept]
        term = cls(facets, facet_region, points0.mean(axis=0), np.zeros(len(used)))
        term.measures0 = term.measures(points0)
        return term

    def measures(self, points: np.ndarray) -> np.ndarray:
        """V_r (R,) at ``points`` (N, d)."""
        vectors = points[self.facets] - self.origin  # (K, d, d), det(E^T) = det(E)
        d = vectors.shape[1]
        return np.bincount(self.facet_region, weights=determinants(vectors) / math.factorial(d),
                           minlength=len(self.measures0))

    def relative_change(self, points: np.ndarray) -> np.ndarray:
        """(V_r(X) - V_r(X0)) / V_r(X0), (R,)."""
        return self.measures(points) / self.measures0 - 1.0

    def value(self, points: np.ndarray) -> float:
        return 0.5 * float(np.sum(self.relative_change(points) ** 2))

    def value_and_gradient(self, points: np.ndarray) -> tuple[float, np.ndarray]:
        """J_V and its nodal derivative (N, d), nonzero on region boundary nodes only."""
        change = self.relative_change(points)
        vectors = points[self.facets] - self.origin
        d = vectors.shape[1]
        if d == 2:
            a, b = vectors[:, 0], vectors[:, 1]
            cofactors = np.stack([np.stack([b[:, 1], -b[:, 0]], axis=1),
                                  np.stack([-a[:, 1], a[:, 0]], axis=1)], axis=1)
        else:
            a, b, c = vectors[:, 0], vectors[:, 1], vectors[:, 2]
            cofactors = np.stack([cross(b, c), cross(c, a), cross(a, b)], axis=1)
        factor = change[self.facet_region] / self.measures0[self.facet_region]
        local = cofactors * (factor / math.factorial(d))[:, None, None]
        gradient = np.zeros_like(points)
        for axis in range(d):
            gradient[:, axis] = np.bincount(self.facets.ravel(), weights=local[..., axis].ravel(),
                                            minlength=len(points))
        return 0.5 * float(np.sum(change**2)), gradient


def measure_term(problem, options) -> tuple[float, MeasureTerm] | None:
    """The weighted J_V of a volume mesh's regions (one region without them), or None
    where no measure can change (no sliding node on a curved patch or a feature line),
    with ``--projection polygon`` (kept as it was, for comparison) or
    ``--measure-weight 0``."""
    slider = problem.slider
    if (options.measure_weight <= 0 or problem.is_surface or slider is None
            or slider.projection == "polygon" or not len(slider.curved_nodes)):
        return None
    cells = problem.tracked_cells
    region = (problem.regions.cell_region if problem.regions is not None
              else np.zeros(len(cells), dtype=np.int64))
    term = MeasureTerm.from_regions(problem.points0, cells, region, slider.unresolved_mask)
    return None if term is None else (options.measure_weight, term)
