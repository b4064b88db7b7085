"""Untangling: move the nodes of a folded volume mesh until no cell is folded, with the
descent's machinery (the metric, L-BFGS, the line search, boundary sliding, regions and
features as the tracking problem has them), then improve the cells' shape.

Each iteration takes J (:class:`~preshape_cli.terms.untangle.UntangleTerm`) and its
nodal derivative b (its boundary-tangential part with sliding), the gradient
representation U = A^{-1} b in the descent's metric A (``alpha_LE K + alpha_L2 M`` with
unsigned measures, so folded cells are fine; assembled on the input mesh, or every
``metric_update`` iterations as the descent does), an L-BFGS direction on top of it,
and Armijo backtracking whose trials are admissible when they have **no more inverted
cells than now** (tau_C <= 0, :func:`~preshape_cli.geometry.orientation.oriented_measures`):
the descent may pass through folded states, never into more of them, unless that rule
holds the fold (:func:`descend`: then any trial with a finite J_u that decreases it
enough, as Mesquite's untangler). Once no cell is inverted it goes on (at most
:data:`POLISH` iterations, none inverting a cell) until J_u = 0, i.e. every cell has
tau_C >= beta_C.

An untangled mesh has the cells the fold left, some nearly flat; the shape stage (the
mean ratio of every cell with equal weights, a barrier at inversion:
:class:`~preshape_cli.terms.worst_cell.MeanRatioPower` with p = 1) then runs the same
loop for at most :data:`SHAPE_ITER` iterations, so that the density tracking starts
from cells of fair shape (its quality floor is the input's own worst cell). Last, when
the smallest angle is below the quality floor's default cap (15 degrees, 10 for the
dihedral angles of tetrahedra), the worst-cell stage: the same loop on the p-mean with
p = 4, which weighs the worst cells most, on volume meshes and tracked surfaces alike
(surfaces: trials are admissible when no triangle flips against the input).

It never prints and never exits: ``callback(record)`` once per iteration (a truthy
return stops it), and the result says how it ended.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from preshape_cli.errors import OptionError
from preshape_cli.geometry.orientation import orientation_signs
from preshape_cli.geometry.simplices import cell_volumes, frozen, orientation_ratio
from preshape_cli.geometry.topology import folded_cells
from preshape_cli.metric.solvers import MetricSystem
from preshape_cli.options import Options
from preshape_cli.problem.tracking import TrackingProblem
from preshape_cli.solve.floor import DEFAULT_ANGLE_FLOOR, smallest_angle
from preshape_cli.solve.lbfgs import LbfgsMemory
from preshape_cli.solve.linesearch import backtracking
from preshape_cli.terms.untangle import UNTANGLE_BETA, UntangleTerm, local_beta
from preshape_cli.terms.worst_cell import MeanRatioPower

#: Iterations after the last folded cell is gone, while J_u > 0.
POLISH = 20
#: The untangling drops the rule "no more inverted cells than now" when their count has
#: not fallen for this many iterations.
STALL = 5
#: Iterations of the shape improvement after the untangling, at most ...
SHAPE_ITER = 30
#: ... ending when the mean ratio falls by at most this fraction in an iteration.
SHAPE_FTOL = 1e-3
#: The worst-cell stage: at most this many iterations of the p-mean of the mean ratio
#: with this p (:class:`~preshape_cli.terms.worst_cell.MeanRatioPower`).
WORST_ITER, WORST_POWER = 60, 4.0
#: ... ending when the p-mean fell by at most SHAPE_FTOL over this many iterations (a
#: step that fixes the one worst cell is often followed by one of little progress).
WORST_WINDOW = 5
#: The first trial step moves the fastest node by this fraction of the mean cell size.
FIRST_MOVE = 0.5
#: How an untangling ends (``UntangleResult.stop_reason``).
#: ``held``: no free node can move (every node of the folded cells fixed).
STOP_REASONS = ("untangled", "line_search_failed", "max_iter", "interrupted", "held")


@dataclass(frozen=True)
class UntangleRecord:
    """One iteration: J_u, the cells with tau <= 0, the smallest tau (units of the mean
    input measure), the accepted step and its trials, seconds since the start."""

    iteration: int
    J: float
    folded: int
    min_tau: float
    step: float
    trials: int
    seconds: float
    #: ``untangle`` or ``shape`` (the shape improvement after it).
    stage: str = "untangle"
    #: Whether the next step may not invert more cells than this iterate has.
    monotone: bool = True


@dataclass
class UntangleResult:
    """The untangled (or best) iterate ``points`` (N, d) and how it ended: folded cells
    (:func:`~preshape_cli.geometry.topology.folded_cells`) before and after, the first
    folded cell left and its centroid (None when none is)."""

    points: np.ndarray
    stop_reason: str
    folded_before: int
    folded_after: int
    history: list[UntangleRecord] = field(default_factory=list)
    first_folded: int | None = None
    first_folded_centroid: tuple[float, ...] | None = None
    #: The orientation signs s_C (M,) the untangling measured tau with.
    signs: np.ndarray | None = None

    @property
    def untangled(self) -> bool:
        return self.folded_after == 0

    @property
    def iterations(self) -> int:
        return max(len(self.history) - 1, 0)


def untangle_term(problem: TrackingProblem, beta: float = UNTANGLE_BETA) -> UntangleTerm:
    """J_u on the problem's volume cells, oriented and scaled from the input X0."""
    cells = problem.tracked_cells
    if problem.is_surface:
        raise OptionError("untangling applies to volume meshes (triangles in 2D,"
                          " tetrahedra in 3D), not to a tracked surface or curve")
    points0 = problem.points0
    return UntangleTerm(cells, orientation_signs(points0, cells),
                        local_beta(points0, cells, beta),
                        float(np.mean(cell_volumes(points0, cells))))


def untangle(problem: TrackingProblem, options: Options = Options(),
             callback: Callable[[UntangleRecord], object] | None = None,
             max_iter: int | None = None, shape_iter: int = SHAPE_ITER,
             worst: bool | None = None) -> UntangleResult:
    """Untangle ``problem``'s input mesh (module docstring), then, if no cell is left
    folded, improve its cells' shape for up to ``shape_iter`` iterations (0: not);
    ``max_iter`` (default ``options.max_iter``) caps the untangling. Then the worst-cell
    stage (:func:`needs_worst_cell_stage`; ``worst`` True or False forces it on or off),
    whose result is kept only when it raised the smallest angle. A tracked surface has
    no folds: only the worst-cell stage applies to it."""
    start = time.perf_counter()
    n, d = problem.points0.shape
    metric = MetricSystem(problem.metric_cells, n, d, problem.fixed, options.solver,
                          options.linear_rtol)
    cells = problem.tracked_cells
    points = frozen(problem.points0.copy())
    history: list[UntangleRecord] = []
    reason, folded_before, term = "untangled", 0, None
    if problem.is_surface:
        guard = InputOrientation(problem, options.volume_floor)
    else:
        term = guard = untangle_term(problem)
        folded_before = int(folded_cells(points, cells).sum())
    if term is not None and not (folded_before == 0 and (term.taus(points) > 0).all()):
        points, reason = _untangle_stage(problem, term, points, options, metric, callback,
                                         start, history, max_iter, shape_iter)
    if reason == "untangled" and (worst or (worst is None
                                            and needs_worst_cell_stage(points, cells))):
        shape = MeanRatioPower(points, cells, WORST_POWER)
        raised, _ = descend(problem, shape, guard, points, options, metric,
                            (history[-1].iteration + 1 if history else 0) + WORST_ITER,
                            stalled_after(SHAPE_FTOL, WORST_WINDOW), callback, start,
                            history, stage="worst")
        # A p-mean weighs the worst cells most but need not raise the very worst one.
        if smallest_angle(raised, cells) > smallest_angle(points, cells):
            points = raised
    folded = (folded_cells(points, cells) if term is not None
              else np.zeros(len(cells), dtype=bool))
    first = int(np.flatnonzero(folded)[0]) if folded.any() else None
    centroid = (tuple(float(c) for c in points[cells[first]].mean(axis=0))
                if first is not None else None)
    return UntangleResult(points, reason, folded_before, int(folded.sum()), history, first,
                          centroid, term.signs if term is not None else None)


def _untangle_stage(problem, term, points, options, metric, callback, start, history,
                    max_iter, shape_iter) -> tuple[np.ndarray, str]:
    """The untangling loop, then the shape stage if it untangled; the last iterate and
    the stop reason ("untangled" or why not)."""
    clean: list[int] = []
    j0: list[float] = []

    def untangled(iteration: int, value: float, bad: int) -> bool:
        j0.append(value)
        if bad == 0 and not clean:
            clean.append(iteration)
        return bad == 0 and (value <= 1e-12 * j0[0] or iteration - clean[0] >= POLISH)

    cap = options.max_iter if max_iter is None else max_iter
    points, reason = descend(problem, term, term, points, options, metric, cap, untangled,
                             callback, start, history)
    if reason != "finished":
        return points, reason
    if shape_iter > 0:
        shape = MeanRatioPower(points, problem.tracked_cells, 1.0)
        points, _ = descend(problem, shape, term, points, options, metric,
                            len(history) - 1 + shape_iter, stalled_after(SHAPE_FTOL),
                            callback, start, history, stage="shape")
    return points, "untangled"


def needs_worst_cell_stage(points: np.ndarray, cells: np.ndarray) -> bool:
    """Whether the worst cell is below the quality floor's default cap (15 degrees for
    triangles, 10 for the dihedral angles of tetrahedra,
    :data:`~preshape_cli.solve.floor.DEFAULT_ANGLE_FLOOR`)."""
    k = cells.shape[1] - 1
    return k in DEFAULT_ANGLE_FLOOR and smallest_angle(points, cells) < DEFAULT_ANGLE_FLOOR[k]


class InputOrientation:
    """The guard of a mesh that is not folded (a tracked surface): ``taus`` (M,) are
    the orientation ratios of the metric cells to the input X0 minus ``floor``
    (:func:`~preshape_cli.geometry.simplices.orientation_ratio`), > 0 where admissible,
    as the descent's check."""

    def __init__(self, problem: TrackingProblem, floor: float):
        self.cells, self.references = problem.check_cells[0], problem.references[0]
        self.floor = floor

    def taus(self, points: np.ndarray) -> np.ndarray:
        ratio = orientation_ratio(points, self.cells, self.references) - self.floor
        return np.nan_to_num(ratio, nan=-1.0)


def stalled_after(ftol: float, window: int = 1):
    """A ``finished`` rule: J fell by at most ``ftol`` of itself in the last ``window``
    iterations."""
    values: list[float] = []

    def finished(iteration: int, value: float, bad: int) -> bool:
        values.append(value)
        return (len(values) > window
                and values[-1 - window] - value <= ftol * values[-1 - window])

    return finished


def descend(problem: TrackingProblem, term, guard: UntangleTerm, points: np.ndarray,
            options: Options, metric: MetricSystem, cap: int, finished, callback,
            start: float, history: list[UntangleRecord], stage: str = "untangle"
            ) -> tuple[np.ndarray, str]:
    """Minimise ``term`` from ``points``: metric gradient, L-BFGS direction, backtracking
    whose trials have no more cells with tau <= 0 (``guard``'s taus) than the iterate.

    In the ``untangle`` stage that rule is dropped (any trial with a finite J_u and
    sufficient decrease) when it holds the fold: the count has not fallen for
    :data:`STALL` iterations or no step keeps it (a band of nodes left outside a moved
    boundary must cross whole layers of cells); it holds again, and for good, once no
    cell is inverted. Appends a record per iteration to ``history`` (numbered on from
    its last one) and calls ``callback`` with it. Ends with ``finished(iteration, J,
    inverted)`` true ("finished"), a failed line search, the iteration cap ``cap`` or a
    truthy callback; returns the last iterate and why it ended."""
    length = problem.length
    memory = LbfgsMemory(options.memory)
    d = points.shape[1]
    size = float(np.mean(cell_volumes(points, problem.tracked_cells))) ** (1.0 / d)
    iteration = history[-1].iteration + 1 if history else 0
    first = iteration
    step, trials, next_step = 0.0, 0, None
    monotone, fewest, fewest_at = True, None, iteration
    value, gradient = _evaluate(term, problem, points)
    while True:
        taus = guard.taus(points)
        bad = int(np.count_nonzero(~(taus > 0)))
        if fewest is None or bad < fewest:
            fewest, fewest_at = bad, iteration
        if bad == 0:
            monotone = True
        elif stage == "untangle" and iteration - fewest_at >= STALL:
            monotone = False
        history.append(UntangleRecord(iteration, value, bad, float(taus.min()), step, trials,
                                      time.perf_counter() - start, stage, monotone))
        stop = bool(callback(history[-1])) if callback is not None else False
        if finished(iteration, value, bad):
            return points, "finished"
        if stop:
            return points, "interrupted"
        if iteration >= cap:
            return points, "max_iter"
        if iteration == 0 or (options.metric_update and iteration % options.metric_update == 0):
            metric.assemble(points / length, problem.mu, options.alpha_le, options.alpha_l2)
        rhs = metric.restrict(gradient)
        u = metric.solve(rhs)
        if not np.any(u):
            return points, "finished" if stage != "untangle" else "held"
        while True:
            limit = bad if monotone else len(guard.cells)
            result, initial = None, next_step
            for search in (memory.direction(rhs, u), u):
                direction = problem.constrain(metric.extend(search), points)
                slope = float(np.sum(gradient * direction))
                if next_step is None:
                    next_step = FIRST_MOVE * size / (length * float(np.abs(direction).max()))
                initial = 1.0 if memory.pairs and search is not u else next_step
                result = backtracking(
                    points, length * direction, value, slope, initial, term.value,
                    lambda c, limit=limit: int(np.count_nonzero(~(guard.taus(c) > 0))) <= limit,
                    retract=problem.project, sigma=options.armijo,
                    max_trials=options.max_trials)
                if result.accepted:
                    problem.anchor_projection()
                if result.accepted or search is u:
                    break
                memory.pairs.clear()
            if result.accepted or not monotone or stage != "untangle" or bad == 0:
                break
            monotone = False  # the count rule holds the fold: search again without it
        if not result.accepted:
            return points, ("finished" if iteration > first and stage != "untangle"
                            else "line_search_failed")
        displacement = metric.restrict(result.points - points) / length
        points, step, trials = result.points, result.step, result.trials
        if initial != 1.0:
            next_step = step * options.step_growth
        value, new_gradient = _evaluate(term, problem, points)
        memory.push(displacement, metric.restrict(new_gradient) - rhs)
        gradient = new_gradient
        iteration += 1


def _evaluate(term: UntangleTerm, problem: TrackingProblem,
              points: np.ndarray) -> tuple[float, np.ndarray]:
    """J_u and the part of its derivative that drives the descent (boundary-tangential
    with sliding), with respect to the scaled coordinates X / length."""
    value, gradient = term.value_and_gradient(points)
    return value, problem.length * problem.split(gradient, points)
