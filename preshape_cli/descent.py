"""The descent driver: pre-shape gradient descent with a backtracking line search.

Each iteration (paper, ``Section_NumericsGeneral``):

1. J and its nodal derivative b at the iterate X_i (tangential part on surfaces);
2. the gradient representation U_i: ``(alpha_LE K_mu + alpha_L2 M) U = b`` with U = 0
   on the fixed nodes (``Eq_LinElasMetric``);
3. the step ``X_{i+1} = X_i - t U_i`` by Armijo backtracking, never accepting an
   inverted or degenerate cell.

Record i describes the iterate X_i: J(X_i), ||U_i||_L2 and the step that led to it.
The loop has distinct exits (``StopReason``). It never prints and never exits: it
raises typed errors and calls ``callback(record)`` once per iteration; a truthy return
value asks it to stop after that iteration.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from .assembly import MetricAssembler, laplace_matrix
from .boundary import BoundarySlider
from .density import Target, check_target_on_mesh, initial_density
from .errors import ConvergenceError, MeshError
from .geometry import (
    boundary_point_mask,
    cell_volumes,
    map_rows,
    orientation_changed,
    radius_ratio,
    reference_orientation,
    signed_cell_volumes,
)
from .linesearch import backtracking
from .objective import DensityTracking, Objective
from .options import DEFAULT_BOUNDARY, FTOL_WINDOW, Options
from .reconstruct import reconstruction
from .shape import AngleShape, MeanRatioShape
from .solvers import choose_solver, rigid_motions
from .surface import (
    COMPONENTS,
    SurfaceProjector,
    check_surface,
    enclosed_measure,
    is_closed,
    node_normals,
    split_component,
)


class StopReason:
    """Why the descent stopped; the values are what logs and summaries show."""

    GTOL = "gtol"  # ||U_i|| / ||U_0|| <= gtol
    FTOL = "ftol"  # relative decrease of J below ftol
    STATIONARY = "stationary"  # U_0 is zero: already optimal
    MAX_ITER = "max_iter"
    LINE_SEARCH = "line_search_failed"
    INTERRUPTED = "interrupted"

    CONVERGED = frozenset({GTOL, FTOL, STATIONARY})


@dataclass
class IterationRecord:
    """One line of the log: the state of iterate ``iteration``.

    ``points`` (N, d) is the iterate itself, for callbacks (series, pictures); it is
    not part of the log record.
    """

    iteration: int
    J: float
    grad_norm: float
    step: float
    line_search_trials: int
    density_error_max: float
    density_error_p99: float
    min_quality: float
    inverted_cells: int
    shape_deviation: float
    volume_change: float
    seconds: float
    assembly_seconds: float = 0.0
    solve_seconds: float = 0.0
    line_search_seconds: float = 0.0
    points: np.ndarray | None = field(default=None, repr=False, compare=False)

    def as_dict(self) -> dict:
        """The log record: every field but ``points``."""
        return {name: getattr(self, name) for name in LOG_FIELDS}


LOG_FIELDS = tuple(name for name in IterationRecord.__dataclass_fields__ if name != "points")


#: ``smooth``: the reconstruction through the input nodes (:mod:`.reconstruct`);
#: ``polygon`` (alias ``mesh``): the input triangulation/polyline.
PROJECTIONS = ("smooth", "polygon", "mesh", "none", "cad")
BOUNDARY_MODES = ("fixed", "slide")


@dataclass
class TrackingProblem:
    """What the descent needs, independent of where the mesh came from.

    points0 : (N, d) the input mesh X0 (the model manifold).
    tracked_cells : (M, k+1) cells on which the density is tracked.
    metric_cells : (Mh, k'+1) cells on which the metric lives (the hold-all volume,
        or the tracked cells themselves).
    fixed : (N,) bool, nodes with zero displacement.
    mu : (Mh,) Lamé parameter per metric cell.
    target : the un-normalised target q.
    component : for surfaces, which part of the derivative drives the descent.
    projector : for surfaces, ``project(x) -> (closest, distance)`` onto the shape
        the tracked nodes are put back on after every step, or None.
    """

    points0: np.ndarray
    tracked_cells: np.ndarray
    metric_cells: np.ndarray
    fixed: np.ndarray
    mu: np.ndarray
    target: Target
    component: str = "tangential"
    projector: object | None = None
    slider: BoundarySlider | None = None
    density: DensityTracking = field(init=False)

    def __post_init__(self) -> None:
        g = initial_density(self.points0, self.tracked_cells)
        self.density = DensityTracking(self.points0, self.tracked_cells, g, self.target)
        self.check_cells = [self.metric_cells]
        if self.is_surface and self.tracked_cells is not self.metric_cells:
            self.check_cells.append(self.tracked_cells)
        self.references = [reference_orientation(self.points0, c) for c in self.check_cells]
        if self.is_surface:
            self.surface_nodes = np.unique(self.tracked_cells)
            self.input_surface = SurfaceProjector(self.points0, self.tracked_cells)
            self.shape_reference = self.input_surface
            self.closed = is_closed(self.tracked_cells)
            self.enclosed0 = (enclosed_measure(self.points0, self.tracked_cells)
                              if self.closed else float("nan"))

    @property
    def is_surface(self) -> bool:
        return self.tracked_cells.shape[1] == self.points0.shape[1]

    @classmethod
    def volume(cls, points0: np.ndarray, cells: np.ndarray, target: Target, mu: float = 1.0,
               boundary: str = DEFAULT_BOUNDARY, feature_angle: float = 30.0,
               projection: str = "smooth"):
        """A volume mesh (triangles in 2D, tetrahedra in 3D).

        ``boundary="fixed"`` keeps every boundary node in place (the paper);
        ``"slide"`` lets boundary nodes move along the boundary and puts them back onto
        the input boundary after each step, with feature nodes (corners, and edges
        where the boundary turns by more than ``feature_angle`` degrees) fixed, onto the
        ``smooth`` reconstruction of each curved patch or its ``polygon`` (``mesh``).
        """
        if boundary not in BOUNDARY_MODES:
            raise ValueError(f"boundary must be one of {BOUNDARY_MODES}, not {boundary!r}")
        check_input_cells(points0, cells)
        check_target_on_mesh(target, points0, cells)
        # Nodes no cell refers to are kept where they are (and out of the metric).
        unused = ~np.isin(np.arange(len(points0)), cells)
        slider = None
        if boundary == "slide":
            slider = BoundarySlider(points0, cells, feature_angle)
            slider.projection = "polygon" if projection == "mesh" else projection
            fixed = slider.fixed_mask | unused
        else:
            fixed = boundary_point_mask(len(points0), cells) | unused
        return cls(points0, cells, cells, fixed, np.full(len(cells), float(mu)), target,
                   slider=slider)

    @classmethod
    def surface(cls, points0: np.ndarray, cells: np.ndarray, target: Target,
                holdall: np.ndarray | None = None, mu: float = 1.0, mu_max: float = 30.0,
                mu_min: float = 5.0, component: str = "tangential",
                projection: str = "mesh", projector=None):
        """A surface (triangles in 3D) or curve (segments in 2D) to track.

        With ``holdall`` volume cells the metric lives on them, U = 0 on their outer
        boundary and mu solves Laplace's equation with mu_max on the surface and mu_min
        on the outer boundary (paper, numerical section). Without, the metric lives on
        the surface itself with constant ``mu``. The surface's own boundary (of an open
        surface) stays fixed. ``projection`` puts the tracked nodes back onto the input
        triangulation (``polygon``, alias ``mesh``), its smooth reconstruction
        (``smooth``), onto ``projector`` (``cad``) or nowhere (``none``).
        """
        if component not in COMPONENTS:
            raise ValueError(f"component must be one of {COMPONENTS}")
        if projection not in PROJECTIONS:
            raise ValueError(f"projection must be one of {PROJECTIONS}")
        check_input_cells(points0, cells)
        check_surface(cells)
        check_target_on_mesh(target, points0, cells)
        fixed = boundary_point_mask(len(points0), cells)
        if holdall is None:
            metric, mu_cells = cells, np.full(len(cells), float(mu))
            fixed |= ~np.isin(np.arange(len(points0)), cells)
        else:
            check_input_cells(points0, holdall)
            metric = holdall
            outer = boundary_point_mask(len(points0), holdall)
            fixed |= outer | ~np.isin(np.arange(len(points0)), holdall)
            mu_nodes = laplace_mu(points0, holdall, np.unique(cells), np.flatnonzero(outer),
                                  mu_max, mu_min)
            mu_cells = mu_nodes[holdall].mean(axis=1)
        problem = cls(points0, cells, metric, fixed, mu_cells, target, component)
        if projection in ("mesh", "polygon"):
            problem.projector = problem.input_surface
        elif projection == "smooth":
            problem.projector = problem.shape_reference = reconstruction(points0, cells)
        elif projection == "cad":
            problem.projector = problem.shape_reference = projector
        return problem

    def split(self, gradient: np.ndarray, points: np.ndarray) -> np.ndarray:
        """The part of the nodal derivative that drives the descent: its tangential
        (or normal) part on surfaces, its boundary-tangential part with sliding."""
        if self.slider is not None:
            return self.slider.tangential(gradient, points)
        if not self.is_surface or self.component == "full":
            return gradient
        return split_component(gradient, node_normals(points, self.tracked_cells),
                               self.component)

    def constrain(self, direction: np.ndarray, points: np.ndarray) -> np.ndarray:
        """A step direction made admissible: tangential at sliding boundary nodes."""
        if self.slider is None:
            return direction
        return self.slider.tangential(direction, points)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Put the tracked nodes back onto the shape and sliding boundary nodes back onto
        the input boundary (a copy; unchanged when there is neither)."""
        if self.slider is not None:
            return self.slider.project(points)
        if self.projector is None:
            return points
        projected = points.copy()
        projected[self.surface_nodes] = self.projector.project(points[self.surface_nodes])[0]
        projected[self.fixed] = self.points0[self.fixed]
        return projected

    def shape_deviation(self, points: np.ndarray) -> tuple[float, float]:
        """Largest distance of a tracked node from the input shape (the CAD model with
        ``cad`` projection, the reconstruction with ``smooth``, else the input
        triangulation), and the relative change of
        the enclosed volume (area for curves; NaN if open or a volume mesh)."""
        if self.slider is not None:
            return float(self.slider.distance(points).max(initial=0.0)), float("nan")
        if not self.is_surface:
            return 0.0, float("nan")
        distance = float(self.shape_reference.distance(points[self.surface_nodes]).max())
        if not self.closed:
            return distance, float("nan")
        enclosed = enclosed_measure(points, self.tracked_cells)
        return distance, (enclosed - self.enclosed0) / abs(self.enclosed0)

    def count_bad_cells(self, points: np.ndarray, floor: float) -> int:
        """Cells inverted (surfaces: flipped) or shrunk to <= floor of their input measure."""
        def bad(cells: np.ndarray, references: np.ndarray) -> np.ndarray:
            return orientation_changed(points, cells, references, floor)

        return int(sum(map_rows(bad, c, r).sum()
                       for c, r in zip(self.check_cells, self.references)))

    def density_errors(self, points: np.ndarray) -> np.ndarray:
        """|density_ratio - 1| per tracked cell."""
        return np.abs(self.density.cell_density_ratio(points) - 1.0)


def laplace_mu(points: np.ndarray, cells: np.ndarray, surface_nodes: np.ndarray,
               outer_nodes: np.ndarray, mu_max: float, mu_min: float) -> np.ndarray:
    """Nodal mu (N,): -Laplace mu = 0, mu = mu_max on the surface, mu_min outside."""
    import scipy.sparse.linalg as spla

    stiffness = laplace_matrix(points, cells).tocsr()
    mu = np.full(len(points), float(mu_min))
    mu[surface_nodes] = mu_max
    known = np.zeros(len(points), dtype=bool)
    known[surface_nodes] = known[outer_nodes] = True
    known |= np.bincount(cells.ravel(), minlength=len(points)) == 0
    free = np.flatnonzero(~known)
    if len(free):
        rhs = -stiffness[free][:, np.flatnonzero(known)] @ mu[known]
        mu[free] = spla.spsolve(stiffness[free][:, free].tocsc(), rhs)
    return mu


def check_input_cells(points: np.ndarray, cells: np.ndarray) -> None:
    """Refuse inverted or zero-volume cells in the input, counted and named."""
    if not np.isfinite(points).all():
        bad = int((~np.isfinite(points).all(axis=1)).sum())
        raise MeshError(f"mesh has {plural(bad, 'node')} with NaN or infinite coordinates,"
                        " fix the coordinates")
    k = cells.shape[1] - 1
    volumes = (signed_cell_volumes(points, cells) if k == points.shape[1]
               else cell_volumes(points, cells))
    # Degenerate relative to the cell's own size (longest edge^k), so that one huge or
    # tiny cell does not hide collapsed ones: a regular simplex scores about 0.1-0.4, a
    # sliver of aspect ratio 1e8 scores 1e-8 (and its Gram matrix is no longer
    # invertible in floating point).
    corners = np.take(points, cells, axis=0)
    longest = np.max([np.linalg.norm(corners[:, i] - corners[:, j], axis=1)
                      for i in range(k + 1) for j in range(i)], axis=0)
    zero = ~(np.abs(volumes) > 1e-8 * longest**k)
    negative = (volumes < 0) & ~zero
    positive = (volumes > 0) & ~zero
    if zero.any():
        raise MeshError(f"mesh has {plural(int(zero.sum()), 'zero-volume cell')}"
                        f" (first: cell {int(np.flatnonzero(zero)[0])}), remove or repair them")
    if negative.any() and positive.any():
        minority = negative if negative.sum() <= positive.sum() else positive
        raise MeshError(f"mesh has {plural(int(minority.sum()), 'inverted cell')}"
                        f" (first: cell {int(np.flatnonzero(minority)[0])}),"
                        " repair the mesh first")


def plural(count: int, noun: str) -> str:
    """'1 cell', '2 cells'."""
    return f"{count} {noun}{'' if count == 1 else 's'}"


@dataclass
class OptimizeResult:
    """The outcome of a descent: final points, the per-iteration history, why it stopped.

    ``prepared`` is set by :func:`preshape_cli.api.run_prepared`: the mesh file and
    selection the problem came from, which ``write_result`` needs.
    """

    points: np.ndarray
    history: list[IterationRecord]
    stop_reason: str
    problem: TrackingProblem
    prepared: object | None = None

    @property
    def converged(self) -> bool:
        return self.stop_reason in StopReason.CONVERGED

    @property
    def iterations(self) -> int:
        return self.history[-1].iteration

    @property
    def J0(self) -> float:
        return self.history[0].J

    @property
    def J(self) -> float:
        return self.history[-1].J

    def cell_fields(self) -> dict[str, np.ndarray]:
        """Per tracked cell: ``density_ratio`` (1 is perfect) and ``radius_ratio``."""
        p = self.problem
        return {
            "density_ratio": p.density.cell_density_ratio(self.points),
            "radius_ratio": radius_ratio(self.points, p.tracked_cells),
        }

    def point_fields(self) -> dict[str, np.ndarray]:
        """Per node: ``g``, ``target``, ``density`` and ``displacement`` (N, d)."""
        p = self.problem
        fields = {"g": p.density.g, **p.density.node_fields(self.points)}
        fields["displacement"] = self.points - p.points0
        return fields


def run(
    problem: TrackingProblem,
    options: Options = Options(),
    callback: Callable[[IterationRecord], object] | None = None,
) -> OptimizeResult:
    """Run the descent on ``problem``; see the module docstring."""
    start = time.perf_counter()
    points = problem.points0.copy()
    n, d = points.shape
    terms = [(1.0, problem.density)]
    angle_term = None
    threshold = options.angle_threshold(problem.tracked_cells.shape[1] - 1)
    if threshold is not None:
        angle_term = AngleShape(problem.points0, problem.tracked_cells, threshold)
        terms.append((options.shape_weight, angle_term))
    if problem.metric_cells is not problem.tracked_cells and options.holdall_shape_weight > 0:
        # The hold-all only carries the surface's motion, but its cells next to the
        # surface can collapse onto the volume floor and block the descent (a tagged
        # circle in a square stalled at J0/J = 1.9 without this term, 2400 with it).
        terms.append((options.holdall_shape_weight, MeanRatioShape(problem.points0,
                                                                   problem.metric_cells)))
    objective = Objective(terms)
    assembler = MetricAssembler(problem.metric_cells, n, d, problem.fixed)
    factor = choose_solver(options.solver, len(assembler.free_dofs), d)

    def admissible(candidate: np.ndarray) -> bool:
        return problem.count_bad_cells(candidate, options.volume_floor) == 0

    history: list[IterationRecord] = []
    value, gradient = objective.value_and_gradient(points)
    gradient = problem.split(gradient, points)
    step, trials, line_seconds = 0.0, 0, 0.0
    norm0 = None
    guess = None
    next_step = options.step
    memory = LbfgsMemory(options.memory)
    iteration = 0
    while True:
        if not np.isfinite(value):
            raise ConvergenceError(f"objective is not finite at iteration {iteration}")
        t0 = t1 = time.perf_counter()
        if iteration == 0 or (options.metric_update and iteration % options.metric_update == 0):
            matrix, mass = assembler.assemble(points, problem.mu, options.alpha_le,
                                              options.alpha_l2)
            t1 = time.perf_counter()
            solve = factor(matrix, rigid_motions(points, assembler.free_dofs))
        rhs = assembler.restrict(gradient)
        reduced = solve(rhs, guess) if rhs.any() else np.zeros_like(rhs)
        guess = reduced
        t2 = time.perf_counter()
        grad_norm = float(np.sqrt(max(reduced @ (mass @ reduced), 0.0)))
        errors = problem.density_errors(points)
        deviation, volume_change = problem.shape_deviation(points)
        record = IterationRecord(
            iteration=iteration,
            J=value,
            grad_norm=grad_norm,
            step=step,
            line_search_trials=trials,
            density_error_max=float(errors.max()),
            density_error_p99=float(np.percentile(errors, 99)),
            min_quality=float(map_rows(partial(radius_ratio, points),
                                        problem.tracked_cells).min()),
            inverted_cells=problem.count_bad_cells(points, 0.0),
            shape_deviation=deviation,
            volume_change=volume_change,
            seconds=time.perf_counter() - start,
            assembly_seconds=t1 - t0,
            solve_seconds=t2 - t1,
            line_search_seconds=line_seconds,
            points=points,
        )
        history.append(record)
        stop_requested = bool(callback(record)) if callback is not None else False

        if norm0 is None:
            norm0 = grad_norm
            if angle_term is not None:
                # gtol measures the tracking, not how bad the input's angles were: the
                # reference is ||U_0|| without the angle term (which dominates U_0 on a
                # mesh with poor angles and would stop the descent long before the
                # density has converged).
                rest = Objective([t for t in terms if t[1] is not angle_term])
                reference = assembler.restrict(problem.split(
                    rest.value_and_gradient(points)[1], points))
                u_ref = solve(reference, None) if reference.any() else reference
                norm0 = float(np.sqrt(max(u_ref @ (mass @ u_ref), 0.0)))
            if grad_norm == 0.0:
                return OptimizeResult(points, history, StopReason.STATIONARY, problem)
        elif grad_norm <= options.gtol * norm0:
            return OptimizeResult(points, history, StopReason.GTOL, problem)
        elif (len(history) > FTOL_WINDOW
              and history[-1 - FTOL_WINDOW].J - value
              <= FTOL_WINDOW * options.ftol * history[-1 - FTOL_WINDOW].J):
            return OptimizeResult(points, history, StopReason.FTOL, problem)
        if stop_requested:
            return OptimizeResult(points, history, StopReason.INTERRUPTED, problem)
        if iteration >= options.max_iter:
            return OptimizeResult(points, history, StopReason.MAX_ITER, problem)

        if options.method == "lbfgs":
            search = memory.direction(rhs, reduced)
        else:
            search = reduced
        initial = 1.0 if options.method == "lbfgs" and memory.pairs else next_step
        t3 = time.perf_counter()
        direction = problem.constrain(assembler.extend(search, n), points)
        slope = float(np.sum(gradient * direction))
        result = backtracking(points, direction, value, slope, initial,
                              objective.value, admissible, retract=problem.project,
                              sigma=options.armijo, max_trials=options.max_trials)
        line_seconds = time.perf_counter() - t3
        if not result.accepted:
            return OptimizeResult(points, history, StopReason.LINE_SEARCH, problem)
        displacement = assembler.restrict(result.points - points)
        points, step, trials = result.points, result.step, result.trials
        if options.step_rule == "adaptive":
            next_step = step * options.step_growth
        value, gradient = objective.value_and_gradient(points)
        gradient = problem.split(gradient, points)
        memory.push(displacement, assembler.restrict(gradient) - rhs)
        iteration += 1


class LbfgsMemory:
    """Limited-memory BFGS with the metric as initial inverse Hessian.

    Stores pairs ``s = X_{i+1} - X_i`` and ``y = b_{i+1} - b_i`` (reduced dofs, b the
    derivative). ``H0 q = gamma A^{-1} q``; since ``A^{-1} b_i = U_i`` is known, the
    first loop's ``A^{-1} y_j`` is taken as ``U_{j+1} - U_j`` (exact for a fixed metric),
    so a direction costs no extra solve. Pairs violating ``s.y > 0`` are skipped;
    a non-descent result falls back to the metric gradient U.
    """

    def __init__(self, size: int):
        self.size = size
        self.pairs: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._last_u: np.ndarray | None = None
        self._pending: tuple[np.ndarray, np.ndarray] | None = None

    def push(self, s: np.ndarray, y: np.ndarray) -> None:
        self._pending = (s, y)

    def direction(self, b: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The search direction d (descent: b.d > 0) from derivative b and U = A^{-1} b."""
        if self._pending is not None and self._last_u is not None:
            s, y = self._pending
            z = u - self._last_u
            if s @ y > 1e-12 * np.linalg.norm(s) * np.linalg.norm(y) and y @ z > 0:
                self.pairs = [*self.pairs[-(self.size - 1):], (s, y, z)] if self.size else []
        self._pending, self._last_u = None, u
        if not self.pairs:
            return u
        alphas = []
        correction = np.zeros_like(u)
        q = b.copy()
        for s, y, z in reversed(self.pairs):
            alpha = (s @ q) / (s @ y)
            alphas.append(alpha)
            q -= alpha * y
            correction -= alpha * z
        s, y, z = self.pairs[-1]
        r = (s @ y) / (y @ z) * (u + correction)
        for (s, y, _), alpha in zip(self.pairs, reversed(alphas)):
            beta = (y @ r) / (s @ y)
            r += (alpha - beta) * s
        return r if b @ r > 0 else u
