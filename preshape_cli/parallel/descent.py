"""The serial descent (:class:`~preshape_cli.solve.descent.Descent`) on PETSc over MPI.

:class:`ParallelDescent` swaps what touches cells: J and its gradient
(:mod:`.terms`), the metric (:mod:`.metric`), the damped Gauss-Newton system
(:mod:`.gauss_newton`), the line search's inversion, volume and quality-floor checks and
the figures of the per-iteration record, each on the rank's cells with the counts,
extrema and sums taken over all ranks. The L-BFGS memory, the Gauss-Newton damping, the
line search, the projections and the stop test are the serial code, run on every rank
on the same (bitwise) replicated node vectors, so all ranks take the same decisions.
"""

from __future__ import annotations

import numpy as np

from preshape_cli.geometry.simplices import (
    map_rows,
    orientation_changed,
    radius_ratio,
    signed_cell_volumes,
)
from preshape_cli.parallel.gauss_newton import PetscLevenbergMarquardt
from preshape_cli.parallel.metric import PetscMetric
from preshape_cli.parallel.partition import Layout
from preshape_cli.parallel.terms import parallel_objective
from preshape_cli.solve.descent import Descent, run
from preshape_cli.solve.outcome import IterationRecord, OptimizeResult


class ParallelDescent(Descent):
    """The state of one descent, on the cells :class:`Layout` gives this rank."""

    def __init__(self, session, problem, options):
        self.session = session
        self.layout = Layout.build(session, problem)
        rows = [self.layout.metric_rows]
        if len(problem.check_cells) > 1:  # a surface in a hold-all: its triangles too
            rows.append(self.layout.tracked_rows)
        #: This rank's cells of each of problem.check_cells, with their references.
        self.checks = [(cells[r], refs[r]) for cells, refs, r in
                       zip(problem.check_cells, problem.references, rows)]
        super().__init__(problem, options)

    def build_objective(self):
        return parallel_objective(self.session, self.problem, self.options, self.layout)

    def build_floor(self):
        floor = super().build_floor()  # the input's smallest angle of the whole mesh
        if floor is not None:
            floor.cells = floor.cells[self.layout.tracked_rows]
        return floor

    def build_metric(self) -> PetscMetric:
        return PetscMetric(self.session, self.problem, self.layout, self.options.solver,
                           self.options.linear_rtol)

    def build_newton(self) -> PetscLevenbergMarquardt:
        return PetscLevenbergMarquardt(self.session, self.problem, self.objective,
                                       self.metric, self.layout, self.options.linear_rtol)

    def trial_value(self, candidate: np.ndarray) -> float:
        """J alone at a line-search trial: a rank's degenerate cell must give +inf on
        every rank (the terms' values sum it over the ranks), not an exception on one."""
        return self.objective.value(candidate)

    def count_bad_cells(self, points: np.ndarray, floor: float) -> int:
        """Cells inverted or shrunk to <= floor of their input measure, on all ranks."""
        local = sum(int(map_rows(lambda c, r: orientation_changed(points, c, r, floor),
                                 cells, refs).sum()) for cells, refs in self.checks)
        return self.session.count(local)

    def floor_counts(self) -> tuple[int, int]:
        """:meth:`Descent.floor_counts` over all ranks."""
        return tuple(self.session.count(n) for n in self.floor.last_counts)

    def held_nodes(self, bad: np.ndarray) -> np.ndarray:
        """The nodes of the cells below the quality floor on all ranks."""
        return self.session.union(super().held_nodes(bad))

    def cell_figures(self, points: np.ndarray) -> tuple[float, float, float]:
        """:meth:`Descent.cell_figures` of the rank's cells, over all ranks."""
        errors = np.abs(self.density.cell_density_ratio(points) - 1.0)
        quality = map_rows(lambda c: radius_ratio(points, c), self.density.cells)
        return (self.session.max(errors.max(initial=0.0)),
                self.session.percentile(errors, 99),
                self.session.min(quality.min(initial=np.inf)))

    def equidistribution(self, points: np.ndarray) -> dict[str, float]:
        """Not computed on the ranks' parts of the cells (None in the log)."""
        return {}

    def shape_deviation(self, points: np.ndarray) -> tuple[float, float]:
        """:meth:`TrackingProblem.shape_deviation`: surfaces as serial (their nodes
        and triangles are few), the domain's volume change summed over the ranks."""
        problem = self.problem
        if problem.is_surface:
            return problem.shape_deviation(points)
        distance = (float(problem.slider.distance(points).max(initial=0.0))
                    if problem.slider is not None else 0.0)
        cells, refs = self.checks[0]
        after = self.session.sum(np.sum(signed_cell_volumes(points, cells) * np.sign(refs)))
        before = self.session.sum(np.sum(self.density.volumes0))
        return distance, (after - before) / before

    def region_change(self, points: np.ndarray) -> float:
        """:meth:`TrackingProblem.region_change` with the region measures summed over
        the ranks."""
        problem = self.problem
        if problem.is_surface:
            return float("nan")
        rows = self.layout.tracked_rows
        region_all = (problem.regions.cell_region if problem.regions is not None
                      else np.zeros(len(problem.tracked_cells), dtype=np.int64))
        n_regions = int(region_all.max(initial=0)) + 1
        cells, region = problem.tracked_cells[rows], region_all[rows]
        sign = np.sign(signed_cell_volumes(problem.points0, cells))
        before = self.session.sum_array(np.bincount(
            region, weights=np.abs(signed_cell_volumes(problem.points0, cells)),
            minlength=n_regions))
        after = self.session.sum_array(np.bincount(
            region, weights=sign * signed_cell_volumes(points, cells), minlength=n_regions))
        used = before > 0
        return float(np.max(np.abs(after[used] - before[used]) / before[used], initial=0.0))

    def term_gradient(self, term) -> np.ndarray:
        """:meth:`Descent.term_gradient` summed over the ranks."""
        return self.session.sum_array(super().term_gradient(term))


def run_parallel(session, problem, options, callback=None) -> OptimizeResult:
    """:func:`~preshape_cli.solve.descent.run` on PETSc: every rank calls it with the same
    problem; ``callback`` (on every rank) asks to stop when it does so on any rank."""
    def collective(record: IterationRecord) -> bool:
        return session.any(bool(callback(record)) if callback is not None else False)

    descent = ParallelDescent(session, problem, options)
    result = run(problem, options, collective, descent=descent)
    #: For --parallel-output: this rank's cells and its part of the density term.
    result.layout, result.partitioned_density = descent.layout, descent.density
    return result
