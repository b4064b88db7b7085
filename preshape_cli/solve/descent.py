"""The descent driver: pre-shape gradient descent with a backtracking line search.

Each iteration (paper, ``Section_NumericsGeneral``):

1. J and its nodal derivative b at the iterate X_i (tangential part on surfaces);
2. the gradient representation U_i: ``(alpha_LE K_mu + alpha_L2 M) U = b`` with U = 0
   on the fixed nodes (``Eq_LinElasMetric``);
3. the step ``X_{i+1} = X_i - t d_i`` (d = U, or the L-BFGS direction) by Armijo
   backtracking, never accepting an inverted or degenerate cell.

Record i describes the iterate X_i: J(X_i), ||U_i||_L2 and the step that led to it.
The loop has distinct exits (:class:`StopReason`). It never prints and never exits: it
raises typed errors and calls ``callback(record)`` once per iteration; a truthy return
value asks it to stop after that iteration.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from preshape_cli.errors import ConvergenceError, MeshError
from preshape_cli.geometry.simplices import frozen, node_sizes
from preshape_cli.metric.graded import metric_weights
from preshape_cli.metric.solvers import MetricSystem
from preshape_cli.options import Options
from preshape_cli.options.choices import FTOL_WINDOW
from preshape_cli.problem.tracking import TrackingProblem
from preshape_cli.solve.figures import DescentFigures
from preshape_cli.solve.floor import quality_floor
from preshape_cli.solve.gauss_newton import LevenbergMarquardt
from preshape_cli.solve.lbfgs import LbfgsMemory
from preshape_cli.solve.linesearch import backtracking, capped_step
from preshape_cli.solve.outcome import IterationRecord, OptimizeResult, StopReason
from preshape_cli.terms.objective import build_objective

#: A run counts as converged only when the density term of J fell at least by this
#: fraction of its value at X0 ...
PROGRESS = 0.01
#: ... or that value was already negligible: at most this times 1/2 int f^2, a relative
#: L2 error of the density of 1e-3 (``DensityTracking.target_scale``).
NEGLIGIBLE_DENSITY_TERM = 1e-6
#: A run is converged only if its sliding and tracked nodes, put back onto their
#: geometry after every step, lie within this fraction of the mesh's extent of it.
OFF_GEOMETRY = 1e-7


class Descent(DescentFigures):
    """The state of one descent between iterations (the module docstring's steps)."""

    def __init__(self, problem: TrackingProblem, options: Options):
        self.problem, self.options = problem, options
        self.start = time.perf_counter()
        self.points = frozen(problem.points0.copy())
        self.objective = self.build_objective()
        self.floor = self.build_floor()
        #: Line-search trials refused by the angle floor and by the radius-ratio floor,
        #: in the last search, and per search.
        self.floor_refusals = (0, 0)
        self.floor_history: list[tuple[int, int]] = []
        #: The last candidate admissible() checked and its cells below the quality floor
        #: (None when it was refused for inversion or the floor is off).
        self.checked: tuple[np.ndarray | None, np.ndarray | None] = (None, None)
        #: The last line-search trial whose J was evaluated, with J and its split
        #: derivative there (:meth:`trial_value`).
        self.trial: tuple[np.ndarray, float, np.ndarray] | None = None
        #: The descent works in coordinates X / length (``TrackingProblem.length``): the
        #: metric is assembled there and gradients are d J / d(X / length).
        self.length = problem.length
        #: mu and the mass weight of the metric cells (:mod:`preshape_cli.metric.graded`).
        self.metric_mu, self.mass_weight = metric_weights(problem, options)
        self.metric = self.build_metric()
        self.memory = LbfgsMemory(options.memory)
        #: The method that runs (``Options.method_for``: ``auto`` resolved).
        self.method = options.method_for(problem.tracked_cells.shape[1],
                                         len(problem.points0), problem.points0.shape[1],
                                         problem.metric_cells.shape[1])
        self.newton = self.build_newton() if self.method == "gauss-newton" else None
        self.value, self.gradient = self.evaluate(self.points)
        self.step, self.trials, self.line_seconds = 0.0, 0, 0.0
        self.next_step = options.step
        self.guess = None
        self.norm0: float | None = None
        #: Index in the history of the first record of J's current form (ftol's window
        #: starts there; :mod:`preshape_cli.solve.angle_rule` moves it).
        self.stage_start = 0

    # What a backend replaces (:mod:`preshape_cli.parallel`: these builders, and the
    # cell figures and checks after record(), on its own cells); the rest is shared.
    def build_objective(self):
        """J: the density term and the optional terms (:func:`build_objective`)."""
        return build_objective(self.problem, self.options)

    def build_floor(self):
        """The quality floor of the line search, or None when it is off."""
        return quality_floor(self.problem, self.options)

    def build_metric(self) -> MetricSystem:
        """The metric system on the problem's metric cells and free nodes."""
        n, d = self.problem.points0.shape
        return MetricSystem(self.problem.metric_cells, n, d, self.problem.fixed,
                            self.options.solver, self.options.linear_rtol)

    def build_newton(self) -> LevenbergMarquardt:
        """The Gauss-Newton directions and their damping, on the problem's tracked cells."""
        return LevenbergMarquardt(self.problem, self.objective, self.options.solver,
                                  self.options.linear_rtol)

    def evaluate(self, points: np.ndarray) -> tuple[float, np.ndarray]:
        """J and the part of its derivative that drives the descent at ``points``, with
        respect to the scaled coordinates ``points / length``."""
        value, gradient = self.objective.value_and_gradient(points)
        return value, self.length * self.problem.split(gradient, points)

    def represent(self, iteration: int) -> tuple[float, float]:
        """Solve the metric system for U at the iterate (re-assembling it on iteration
        0 and every ``metric_update`` iterations); returns assembly and solve seconds."""
        if not np.isfinite(self.value):
            raise ConvergenceError(f"objective is not finite at iteration {iteration}")
        o = self.options
        t0 = t1 = time.perf_counter()
        if iteration == 0 or (o.metric_update and iteration % o.metric_update == 0):
            self.metric.assemble(self.points / self.length, self.metric_mu, o.alpha_le,
                                 o.alpha_l2, self.mass_weight)
            t1 = time.perf_counter()
        self.rhs = self.metric.restrict(self.gradient)
        self.u = self.guess = self.metric.solve(self.rhs, self.guess)
        return t1 - t0, time.perf_counter() - t1

    def reference_norm(self, grad_norm: float) -> float:
        """gtol's reference ||U_0||: of the terms that count towards gtol only."""
        part = self.objective.gtol_part
        if part is None:
            return grad_norm
        rhs = self.metric.restrict(self.length * self.problem.split(
            part.value_and_gradient(self.points)[1], self.points))
        return self.metric.norm(self.metric.solve(rhs))

    def progressed(self, history: list[IterationRecord]) -> bool:
        """Whether a met tolerance means convergence: the density term of J fell by at
        least ``PROGRESS`` of its value at X0, or that value was negligible
        (``<= NEGLIGIBLE_DENSITY_TERM * 1/2 int f^2``). The density term, not the whole J:
        a mesh with poor angles can see J fall by the angle term alone while its density
        gets worse."""
        density = self.objective.density[1]
        start, now = density.value(self.problem.points0), density.value(self.points)
        if start - now >= PROGRESS * start:
            return True
        return start <= NEGLIGIBLE_DENSITY_TERM * density.target_scale(self.problem.points0)

    @property
    def density(self):
        """The density term of J."""
        return self.objective.density[1]

    def stop_reason(self, history: list[IterationRecord],
                    stop_requested: bool) -> StopReason | None:
        """Why to stop after the last record, or None to go on; a converged reason only
        if the nodes kept on a geometry are on it (``OFF_GEOMETRY``)."""
        reason = self._tolerance_reason(history, stop_requested)
        if (reason is not None and reason.converged and self.problem.kept_on_geometry
                and history[-1].shape_deviation > OFF_GEOMETRY * self.problem.extent):
            return StopReason.OFF_GEOMETRY
        return reason

    def _tolerance_reason(self, history: list[IterationRecord],
                          stop_requested: bool) -> StopReason | None:
        """:meth:`stop_reason` before the geometry check."""
        grad_norm, o = history[-1].grad_norm, self.options
        if self.norm0 is None:
            self.norm0 = self.reference_norm(grad_norm)
            if grad_norm == 0.0:
                return StopReason.STATIONARY
        elif grad_norm <= o.gtol * self.norm0:
            return StopReason.GTOL if self.progressed(history) else StopReason.STALLED
        elif len(history) - self.stage_start > FTOL_WINDOW and (
                history[-1 - FTOL_WINDOW].J - self.value
                <= FTOL_WINDOW * o.ftol * history[-1 - FTOL_WINDOW].J):
            return StopReason.FTOL if self.progressed(history) else StopReason.STALLED
        if stop_requested:
            return StopReason.INTERRUPTED
        if history[-1].iteration >= o.max_iter:
            return StopReason.MAX_ITER
        return None

    def search_direction(self) -> tuple[np.ndarray, float, bool]:
        """The reduced search direction, the line search's first trial step and whether
        that step is to be capped (:meth:`search`): the damped Gauss-Newton step
        (t = 1), the L-BFGS direction (t = 1 once it has pairs) or U (the adaptive
        rule's step, capped until a step was accepted)."""
        if self.newton is not None:
            return self.newton.direction(self.points, self.rhs, self.metric), 1.0, False
        if self.method != "lbfgs":
            return self.u, self.next_step, self.capped_start
        search = self.memory.direction(self.rhs, self.u)  # takes the last pair in first
        if self.memory.pairs:
            return search, 1.0, False
        return search, self.next_step, self.capped_start

    @property
    def capped_start(self) -> bool:
        """Whether a search that starts at ``next_step`` caps it to a move of the order
        of the cells (:func:`~preshape_cli.solve.linesearch.capped_step`): with the
        adaptive rule, until a step was accepted, and for L-BFGS whenever it has no
        pairs (the start, or its memory dropped)."""
        return self.options.step_rule == "adaptive" and (self.step == 0.0
                                                         or self.method == "lbfgs")

    def search(self, search: np.ndarray, initial: float, capped: bool = False):
        """One backtracking line search along the reduced direction ``search`` from the
        trial step ``initial``; ``capped``: at most a step that moves no node by more
        than ``FIRST_MOVE`` of its local cell size."""
        o, problem = self.options, self.problem
        self.floor_refusals = (0, 0)
        self.trial = None
        direction = problem.constrain(self.metric.extend(search), self.points)
        if capped:
            initial = capped_step(initial, self.length * direction,
                                  node_sizes(self.points, problem.metric_cells))
        slope = float(np.sum(self.gradient * direction))  # of the scaled quantities
        result = backtracking(self.points, self.length * direction, self.value, slope,
                              initial, self.trial_value, self.admissible,
                              retract=problem.project, sigma=o.armijo,
                              max_trials=o.max_trials,
                              repair=self.hold if self.floor is not None else None)
        if result.accepted:
            problem.anchor_projection()
        return result

    def advance(self) -> bool:
        """One line search along the search direction; False when no step is admissible.
        A Gauss-Newton direction that finds no step is followed by one search along U
        (and more damping). The Gauss-Newton assembly and solve are not counted in
        ``line_search_seconds``."""
        o = self.options
        search, initial, capped = self.search_direction()
        t0 = time.perf_counter()
        result = self.search(search, initial, capped)
        fallback = not result.accepted and self.newton is not None
        if fallback:
            self.newton.refused()
            result = self.search(self.u, self.next_step, self.capped_start)
        self.line_seconds = time.perf_counter() - t0
        self.floor_history.append(self.floor_refusals)
        if not result.accepted:
            return False
        displacement = self.metric.restrict(result.points - self.points) / self.length
        if self.newton is not None and not fallback:
            self.newton.update(self.value - result.value, result.step)
        self.points, self.step, self.trials = result.points, result.step, result.trials
        if o.step_rule == "adaptive":
            self.next_step = self.step * o.step_growth
        if self.trial is not None and self.trial[0] is self.points:
            self.value, self.gradient = self.trial[1:]
        else:
            self.value, self.gradient = self.evaluate(self.points)
        self.memory.push(displacement, self.metric.restrict(self.gradient) - self.rhs)
        return True

    def refine_rule(self) -> bool:
        """Refine the density term's cell rules where the target needs it at the new
        iterate (:meth:`~preshape_cli.terms.objective.DensityTracking.refine`), between
        line searches so that J is one smooth function within each; when they changed,
        J and its derivative are re-evaluated and the L-BFGS pairs (of the former J)
        dropped. Whether they changed."""
        if not self.density.refine(self.points):
            return False
        self.value, self.gradient = self.evaluate(self.points)
        self.memory = LbfgsMemory(self.options.memory)
        return True

    def trial_value(self, candidate: np.ndarray) -> float:
        """J at a line-search trial, +inf where a cell is degenerate (as the terms'
        values). Its split derivative is computed with it and kept (``trial``): most
        trials are accepted, and the descent then needs that derivative (one pass over
        the cells a step instead of a J pass and a J-and-derivative pass)."""
        try:
            value, gradient = self.evaluate(candidate)
        except MeshError:  # what a term's gradient raises where its value is +inf
            return float("inf")
        self.trial = (candidate, value, gradient)
        return value

    def hold(self, candidate: np.ndarray,
             direction: np.ndarray) -> tuple[np.ndarray, float] | None:
        """The line search's repair: hold the nodes of the cells below the quality floor
        at ``candidate`` (their direction rows set to 0) so that the rest of the mesh
        can take the step; None (halve the step) when no cell is below the floor (it was
        refused for inversion: the step is too long anyway), nothing would change or
        the held direction is no longer a descent direction."""
        checked, bad = self.checked
        if checked is not candidate or bad is None:
            return None
        nodes = self.held_nodes(bad)
        if not np.any(direction[nodes]):
            return None
        held = direction.copy()
        held[nodes] = 0.0
        slope = float(np.sum(self.gradient * held)) / self.length  # held: in units of X
        if slope <= 0.0:
            return None
        return held, slope

    def admissible(self, candidate: np.ndarray) -> bool:
        """No cell inverted or shrunk below the volume floor, and none below the
        quality floor (:mod:`preshape_cli.solve.floor`) when it is on."""
        self.checked = (candidate, None)
        if self.count_bad_cells(candidate, self.options.volume_floor) != 0:
            return False
        if self.floor is None:
            return True
        bad = self.floor.bad_cells(candidate)
        angle, ratio = self.floor_counts()
        # for hold(), which the line search calls next (None: no cell below the floor)
        self.checked = (candidate, bad if angle + ratio else None)
        if angle + ratio:
            self.floor_refusals = (self.floor_refusals[0] + (angle > 0),
                                   self.floor_refusals[1] + (ratio > 0))
            return False
        return True

    def angle_term(self):
        """(weight, term) of the angle term of J, or None without one."""
        angle = self.objective.of_role("angle")
        return angle[0] if angle else None

def run(
    problem: TrackingProblem,
    options: Options = Options(),
    callback: Callable[[IterationRecord], object] | None = None,
    descent: Descent | None = None,
) -> OptimizeResult:
    """Run the descent on ``problem``; see the module docstring. ``descent`` is the
    state to run (default ``Descent(problem, options)``; the PETSc backend passes its
    own)."""
    from preshape_cli.solve.angle_rule import AngleRule

    descent = Descent(problem, options) if descent is None else descent
    rule = AngleRule(descent) if options.lowers_min_angle(
        problem.tracked_cells.shape[1], problem.points0.shape[1]) else None
    history: list[IterationRecord] = []
    iteration = 0
    while True:
        record = descent.record(iteration, *descent.represent(iteration))
        history.append(record)
        stop_requested = bool(callback(record)) if callback is not None else False
        reason = descent.stop_reason(history, stop_requested)
        if rule is not None and rule.should_lower(descent, history, reason):
            rule.lower(descent, history)
            descent.represent(iteration)
            reason = None
        if reason is None and not descent.advance():
            reason = StopReason.LINE_SEARCH
        elif reason is None and descent.refine_rule():
            descent.stage_start = len(history)  # J's rule changed: ftol starts anew
        if reason is not None:
            diagnosis = descent.diagnose()
            if rule is not None:
                diagnosis["min_angle_changes"] = rule.changes
            return OptimizeResult(descent.points, history, reason, problem,
                                  options=options, diagnosis=diagnosis)
        iteration += 1
