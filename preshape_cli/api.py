"""The Python API: from a mesh file (or a read mesh) to an optimized mesh.

``optimize`` runs the descent on a mesh and returns the result, ``write_result``
writes it; ``prepare`` builds the tracking problem from a
:class:`~preshape_cli.mesh_io.MeshFile` and a :class:`~preshape_cli.options.Problem`.
:func:`preshape_cli.runner.optimize_file` is the whole run that ``preshape optimize``
does (paths, log, series, summary).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .density import (
    UNIFORM,
    CallableTarget,
    FieldTarget,
    SizeTarget,
    Target,
    cell_to_nodes,
    expression_target,
)
from .descent import OptimizeResult, cell_fields, point_fields, run
from .errors import ConvergenceError, InputError, MeshError, OptionError
from .mesh_io import MeshFile, from_meshio, read_mesh
from .mesh_write import write_mesh
from .options import Options, Problem, split_keywords
from .problem import TrackingProblem
from .regions import find_regions
from .selection import Selection, select_cells


@dataclass
class Prepared:
    """A mesh file, its tracked cells and the tracking problem built on them."""

    mesh: MeshFile
    selection: Selection
    problem: TrackingProblem


def make_target(mesh: MeshFile, selection: Selection, target: str | None = None,
                target_field: str | None = None, size: str | None = None,
                target_mesh: str | os.PathLike | None = None) -> Target:
    """The target q on the tracked cells of ``selection``: an expression (default
    :func:`default_target`) that may use the input's ``g`` and ``h``, a target cell size ``size``
    (q = size^-k), a point or cell field ``target_field`` of the mesh, or the field of a
    background mesh file ``target_mesh`` (:func:`background_target`)."""
    points, cells = selection.points, selection.cells
    if target is not None and not isinstance(target, str):
        return python_target(target, points, cells)
    if target_mesh is not None:
        return background_target(target_mesh, target_field, points, cells)
    if target_field is not None:
        return FieldTarget(target_field, field_values(mesh, selection, target_field),
                           points, cells)
    if size is not None:
        return SizeTarget(expression_target(size, points, cells), cells.shape[1] - 1)
    return expression_target(default_target(points, cells) if target is None else target,
                             points, cells)


def default_target(points: np.ndarray, cells: np.ndarray) -> str:
    """The target when none is given: uniform (``1``), or ``g``, the input's own density,
    on a graded input (:func:`~preshape_cli.graded_metric.graded_cells`). A uniform
    target would undo the grading the mesh was made with, which the user did not ask
    for: on SU2's NACA0012, 30 iterations halved the worst radius ratio (0.566 ->
    0.283) for a density ratio of 0.40..473; with ``g`` only the shape terms act."""
    from .graded_metric import graded_cells

    return GRADED_DEFAULT if graded_cells(points, cells) else UNIFORM


#: The default target on a graded input: its own node density.
GRADED_DEFAULT = "g"


def python_target(target, points: np.ndarray, cells: np.ndarray) -> Target:
    """A target given from Python: nodal values (N,) (interpolated like a point field),
    a callable ``q(x, y, z)`` (gradient by finite differences, with a warning), or a pair
    ``(q, gradient)`` of callables, ``gradient(x, y, z) -> (dq/dx, dq/dy, dq/dz)``."""
    import warnings

    scale = float(np.ptp(points, axis=0).max()) or 1.0
    if callable(target):
        warnings.warn("a callable target's gradient is taken by central finite differences"
                      " (step 1e-6 of the mesh size); pass (q, gradient) for an exact one",
                      stacklevel=4)
        return CallableTarget(target, scale=scale)
    if (isinstance(target, tuple) and len(target) == 2 and callable(target[0])
            and callable(target[1])):
        return CallableTarget(target[0], target[1], scale=scale)
    values = _scalar(target, "the target array", len(points), "point")
    return FieldTarget("array", values, points, cells, description="the target array")


def _scalar(values: np.ndarray, what: str, count: int, per: str) -> np.ndarray:
    """``values`` as a finite (count,) float array, or a MeshError naming ``what``."""
    values = np.asarray(values, dtype=float)
    if values.ndim == 2 and values.shape[1] == 1:
        values = values[:, 0]
    if values.shape != (count,):
        raise MeshError(f"{what} has shape {values.shape}, a target needs one value per {per}"
                        f" ({count}), use a scalar field")
    if not np.isfinite(values).all():
        bad = int((~np.isfinite(values)).sum())
        raise MeshError(f"{what} has {bad} non-finite value{'' if bad == 1 else 's'},"
                        " fix the field")
    return values


def field_values(mesh: MeshFile, selection: Selection, name: str, where: str = ""
                 ) -> np.ndarray:
    """Nodal values (N,) of field ``name`` of ``mesh``: its point data, else its cell data
    on the selected cells averaged to the nodes, weighted by cell measure
    (:func:`~preshape_cli.density.cell_to_nodes`); point data wins a name clash.
    ``where`` (e.g. " of background.vtu") goes after the field's name in errors."""
    if name in mesh.point_data:
        return _scalar(mesh.point_data[name], f"point field {name!r}{where}", len(mesh.points),
                       "point")
    if name in mesh.cell_data:
        blocks = mesh.cell_data[name]
        parts = []
        for data, index in zip(blocks, selection.block_index):
            if index is not None:
                data = np.asarray(data, dtype=float)
                parts.append(data.reshape(len(data), -1)[index])
        values = (np.concatenate(parts) if parts
                  else np.empty((0, 1)))
        cell_values = _scalar(values, f"cell field {name!r}{where}", len(selection.cells),
                              "cell")
        return cell_to_nodes(selection.points, selection.cells, cell_values)
    points = ", ".join(sorted(mesh.point_data)) or "none"
    cells = ", ".join(sorted(mesh.cell_data)) or "none"
    raise MeshError(f"field {name!r}{where} does not exist (point fields: {points}; cell"
                    f" fields: {cells}), use one of them")


#: How far outside a background mesh an input node may lie, in barycentric units (about
#: the height of the nearest background cell): closer nodes get the P1 extrapolation of
#: that cell, farther ones are an error.
BACKGROUND_REACH = 1.0


def background_target(path: str | os.PathLike, name: str | None, points: np.ndarray,
                      cells: np.ndarray) -> FieldTarget:
    """q from a field of the background mesh file ``path``: point field ``name`` (or its
    cell field averaged to its nodes), by default its only scalar point field, as the P1
    interpolant in the background mesh's cells (its tetrahedra, triangles, or the
    surface or curve it consists of, as :func:`select_cells` picks them).

    Points of the tracked mesh (``points`` (N, d), ``cells``) outside the background
    mesh get the P1 extrapolation of a nearby background cell; a node farther outside
    than about one background cell (smallest barycentric coordinate below
    ``-BACKGROUND_REACH``) is a MeshError.
    """
    background = read_mesh(path)
    chosen = select_cells(background)
    label = Path(path).name
    if chosen.points.shape[1] != points.shape[1]:
        raise MeshError(f"background mesh {label} has {chosen.points.shape[1]} coordinates per"
                        f" point, the mesh has {points.shape[1]}, use a background mesh of"
                        " the same dimension")
    if name is None:
        scalar = sorted(key for key, value in background.point_data.items()
                        if np.asarray(value).reshape(len(background.points), -1).shape[1] == 1)
        if len(scalar) != 1:
            found = ", ".join(scalar) or "none"
            raise MeshError(f"background mesh {label} has {len(scalar)} scalar point fields"
                            f" ({found}), name one with --target-field NAME")
        name = scalar[0]
    values = field_values(background, chosen, name, f" of {label}")
    target = FieldTarget(name, values, chosen.points, chosen.cells,
                         description=f"field {name} of {label}")
    nodes = points[np.unique(cells)]
    _, lam = target.field.locate(nodes)
    outside = lam.min(axis=1) < -BACKGROUND_REACH
    if outside.any():
        first = ", ".join(f"{c:.6g}" for c in nodes[np.flatnonzero(outside)[0]])
        raise MeshError(f"background mesh {label} does not cover the mesh:"
                        f" {int(outside.sum())} of {len(nodes)} nodes lie outside it by more"
                        f" than a background cell (e.g. ({first})), use a background mesh"
                        " that covers the domain")
    return target


def available_memory() -> int | None:
    """Bytes of memory available to this process (MemAvailable), or None if unknown."""
    try:
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def working_set_estimate(n_points: int, n_cells: int, k1: int, dim: int) -> int:
    """Bytes the descent needs at its peak, roughly, with ``--solver auto``: the element
    matrices of the metric ((k+1) d)^2 per cell, a few times over in assembly, nodal
    vectors, and the solver: for a direct solve in 2D, LU factors of about 5 n log2 n
    nonzeros of 24 bytes (SuperLU keeps L and U, QDLDL less; n unknowns), else the AMG hierarchy,
    about one more copy of the element matrices. Against ``make bench --large``: 4.1 GB
    for 1e6 triangles (3.2 GB measured), 5.4 GB for 1e6 tetrahedra (3.4 GB measured)."""
    import math

    from .solvers import choose_solver, factor_direct, factor_ldl

    local = n_cells * (k1 * dim) ** 2 * 8
    unknowns = max(n_points * dim, 2)
    if dim == 2 and choose_solver("auto", unknowns, dim) in (factor_direct, factor_ldl):
        solver = 24 * 5 * unknowns * math.log2(unknowns)
    else:
        solver = local
    return int(3 * local + 200 * n_points * dim * 8 + solver)


def check_memory(selection: Selection) -> None:
    """Refuse up front a mesh whose working set would not fit in available memory."""
    cells = selection.holdall if selection.holdall is not None else selection.cells
    need = working_set_estimate(len(selection.points), len(cells), cells.shape[1],
                                selection.points.shape[1])
    have = available_memory()
    if have is not None and need > have:
        raise InputError(f"mesh needs about {need / 2**30:.1f} GiB of memory, only"
                         f" {have / 2**30:.1f} GiB are available; use a coarser mesh or a"
                         " machine with more memory")


def prepare(mesh: MeshFile, problem: Problem | None = None, **keywords) -> Prepared:
    """Select the tracked cells of ``mesh`` and build the tracking problem.

    ``problem`` describes it; without one, ``keywords`` are the fields of
    :class:`~preshape_cli.options.Problem` (``target=``, ``surface=``, ...).
    """
    problem = Problem(**keywords) if problem is None else problem
    selection = select_cells(mesh, problem.surface)
    check_memory(selection)
    q = make_target(mesh, selection, problem.target, problem.target_field, problem.size,
                    problem.target_mesh)
    projection = (volume_projection(problem) if not selection.is_surface
                  else problem.resolved_projection)
    cad = None
    if projection == "cad":
        from .cad import CadProjector

        cad = CadProjector(problem.geometry, selection.points.shape[1])
    try:
        if not selection.is_surface:
            tracking = TrackingProblem.volume(
                selection.points, selection.cells, q, mu=problem.mu,
                boundary=problem.boundary, feature_angle=problem.feature_angle,
                regions=find_regions(mesh, selection, problem.regions),
                interfaces=problem.interfaces, projection=projection,
                geometry_tolerance=problem.geometry_tolerance, cad=cad)
        else:
            tracking = TrackingProblem.surface(
                selection.points, selection.cells, q, holdall=selection.holdall,
                mu=problem.mu, mu_max=problem.mu_max, mu_min=problem.mu_min,
                component=problem.component, projection=projection, projector=cad,
                feature_angle=problem.feature_angle)
    except BaseException:
        if cad is not None:  # it holds the process-wide gmsh session
            cad.close()
        raise
    tracking.default_target = not problem.has_target
    return Prepared(mesh, selection, tracking)


def volume_projection(problem: Problem) -> str:
    """Where the sliding boundary and interface nodes of a volume mesh are put back:
    ``smooth``, ``polygon`` or ``cad`` (the --geometry); ``none`` applies to tracked
    surfaces only."""
    projection = problem.resolved_projection
    if projection == "none":
        raise OptionError("--projection none applies to tracked surfaces (--surface); the"
                          " boundaries of a volume mesh take smooth, polygon or cad")
    return projection


def output_fields(prepared: Prepared, points: np.ndarray
                  ) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, list[np.ndarray]]]:
    """The iterate ``points`` (N, d) in the file's layout, with its point data and its
    per-block cell data, ready to write."""
    mesh, selection = prepared.mesh, prepared.selection
    layout = mesh.points.copy()
    layout[:, : points.shape[1]] = points
    point_data = point_fields(prepared.problem, points)
    displacement = point_data["displacement"]
    if displacement.shape[1] == 2:  # ParaView shows 3-component vectors as vectors
        point_data["displacement"] = np.column_stack([displacement, np.zeros(len(layout))])
    sizes = [len(block) for _, block in mesh.blocks]
    cell_data = {name: selection.per_block(values, sizes)
                 for name, values in cell_fields(prepared.problem, points).items()}
    return layout, point_data, cell_data


def read(mesh_or_path) -> MeshFile:
    """``mesh_or_path`` (a path, a :class:`MeshFile` or a ``meshio.Mesh``) as a
    :class:`MeshFile`."""
    if isinstance(mesh_or_path, MeshFile):
        return mesh_or_path
    if isinstance(mesh_or_path, (str, os.PathLike)):
        return read_mesh(mesh_or_path)
    if hasattr(mesh_or_path, "points") and hasattr(mesh_or_path, "cells"):
        return from_meshio(mesh_or_path)
    raise InputError(f"give a mesh file path, a MeshFile or a meshio.Mesh, not"
                     f" {type(mesh_or_path).__name__}")


def optimize(mesh_or_path: MeshFile | str | os.PathLike, callback=None,
             **keywords) -> OptimizeResult:
    """Optimize a mesh's node positions for the target density.

    Parameters
    ----------
    mesh_or_path : a mesh file path, a :class:`MeshFile` from ``read_mesh`` or a
        ``meshio.Mesh``.
    callback : called with each :class:`IterationRecord`; a truthy return stops.
    **keywords : fields of :class:`~preshape_cli.options.Problem` (``target``,
        ``size``, ``target_field``, ``target_mesh``, ``surface``, ``component``,
        ``projection``, ``geometry``, ``mu``, ``mu_max``, ``mu_min``, ``boundary``,
        ``feature_angle``, ``geometry_tolerance``, ``regions``, ``interfaces``) and of
        :class:`~preshape_cli.options.Options` (``method``, ``shape_weight``, ...), each
        validated: a bad value raises an ``OptionError`` that names it.
    """
    problem, options = split_keywords(keywords)
    return run_prepared(prepare(read(mesh_or_path), problem), options, callback)


def run_prepared(prepared: Prepared, options: Options, callback=None) -> OptimizeResult:
    """Run the descent on a prepared problem; the result remembers ``prepared``."""
    try:
        if options.backend == "petsc":  # every MPI rank runs this with the same problem
            from .parallel.comm import session
            from .parallel.descent import run_parallel

            result = run_parallel(session(), prepared.problem, options, callback)
        else:
            result = run(prepared.problem, options, callback)
    except np.linalg.LinAlgError as error:
        raise ConvergenceError(f"a cell became numerically degenerate ({error}),"
                               " check the mesh for slivers or far-away nodes") from None
    finally:
        close = getattr(prepared.problem.projector, "close", None)
        if close is not None:  # a CAD projector holds the process-wide gmsh session
            close()
    result.prepared = prepared
    return result


def write_result(path: str | os.PathLike, result: OptimizeResult) -> list[str]:
    """Write an ``optimize`` result (with its fields) to ``path`` atomically; returns
    the writer's notes (data the format cannot store)."""
    return write_iterate(path, result.prepared, result.points)


def write_iterate(path: str | os.PathLike, prepared: Prepared, points: np.ndarray
                  ) -> list[str]:
    """Write the iterate ``points`` (N, d) of ``prepared`` with its fields to ``path``
    atomically (as :func:`write_result`, before the run has a result); returns the
    writer's notes."""
    return write_mesh(path, prepared.mesh, *output_fields(prepared, points))


def derivative(mesh_or_path: MeshFile | str | os.PathLike, **keywords
               ) -> tuple[Prepared, dict[str, np.ndarray]]:
    """The pre-shape derivative at the input and its gradient representations.

    ``keywords`` as for :func:`optimize` (the problem's ``component`` and
    ``projection`` do not apply). Returns point fields (N, d): ``derivative_full`` (the
    nodal DJ), and ``gradient_full``, ``gradient_tangential``, ``gradient_normal``: the
    metric's representations U of the full derivative and of its tangential and normal
    parts (``Eq_PrShpDerivativeTrackingDecompo``); the last two add up to the first.
    """
    from dataclasses import replace

    from .graded_metric import metric_weights
    from .solvers import MetricSystem
    from .surface import node_normals, split_component

    problem, options = split_keywords(keywords)
    problem = replace(problem, component="full", projection="none")
    prepared = prepare(read(mesh_or_path), problem)
    tracking = prepared.problem
    points = tracking.points0
    n, d = points.shape
    _, full = tracking.density.value_and_gradient(points)
    metric = MetricSystem(tracking.metric_cells, n, d, tracking.fixed, options.solver)
    mu, mass_weight = metric_weights(tracking, options)
    metric.assemble(points, mu, options.alpha_le, options.alpha_l2, mass_weight)
    fields = {"derivative_full": full}
    normals = (node_normals(points, tracking.tracked_cells) if tracking.is_surface
               else np.zeros_like(points))
    for part in ("full", "tangential", "normal"):
        rhs = metric.restrict(split_component(full, normals, part))
        fields[f"gradient_{part}"] = metric.extend(metric.solve(rhs))
    return prepared, fields
