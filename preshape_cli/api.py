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

import numpy as np

from .density import UNIFORM, ExpressionTarget, FieldTarget, Target
from .descent import OptimizeResult, cell_fields, point_fields, run
from .errors import ConvergenceError, InputError, MeshError
from .mesh_io import MeshFile, Selection, from_meshio, read_mesh, select_cells, write_mesh
from .options import Options, Problem, split_keywords
from .problem import TrackingProblem
from .regions import find_regions


@dataclass
class Prepared:
    """A mesh file, its tracked cells and the tracking problem built on them."""

    mesh: MeshFile
    selection: Selection
    problem: TrackingProblem


def make_target(mesh: MeshFile, selection: Selection, target: str | None,
                target_field: str | None) -> Target:
    """The target q: an expression (default uniform) or a point-data field of the mesh."""
    if target_field is None:
        return ExpressionTarget.parse(UNIFORM if target is None else target)
    if target_field not in mesh.point_data:
        names = ", ".join(sorted(mesh.point_data)) or "none"
        raise MeshError(f"point field {target_field!r} does not exist (point fields: {names}),"
                        " use one of them")
    values = np.asarray(mesh.point_data[target_field], dtype=float)
    if values.ndim == 2 and values.shape[1] == 1:
        values = values[:, 0]
    if values.shape != (len(mesh.points),):
        raise MeshError(f"point field {target_field!r} has shape {values.shape}, a target needs"
                        f" one value per point ({len(mesh.points)}), use a scalar field")
    if not np.isfinite(values).all():
        bad = int((~np.isfinite(values)).sum())
        raise MeshError(f"point field {target_field!r} has {bad} non-finite"
                        f" value{'' if bad == 1 else 's'},"
                        " fix the field")
    return FieldTarget(target_field, values, selection.points, selection.cells)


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
    nonzeros of 24 bytes (SuperLU keeps L and U; n unknowns), else the AMG hierarchy,
    about one more copy of the element matrices. Against ``make bench --large``: 4.1 GB
    for 1e6 triangles (3.2 GB measured), 5.4 GB for 1e6 tetrahedra (3.4 GB measured)."""
    import math

    from .solvers import choose_solver, factor_direct

    local = n_cells * (k1 * dim) ** 2 * 8
    unknowns = max(n_points * dim, 2)
    if dim == 2 and choose_solver("auto", unknowns, dim) is factor_direct:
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
    q = make_target(mesh, selection, problem.target, problem.target_field)
    if not selection.is_surface:
        tracking = TrackingProblem.volume(
            selection.points, selection.cells, q, mu=problem.mu, boundary=problem.boundary,
            feature_angle=problem.feature_angle,
            regions=find_regions(mesh, selection, problem.regions),
            interfaces=problem.interfaces)
        return Prepared(mesh, selection, tracking)
    projector = None
    if problem.resolved_projection == "cad":
        from .cad import CadProjector

        projector = CadProjector(problem.geometry, selection.points.shape[1])
    tracking = TrackingProblem.surface(
        selection.points, selection.cells, q, holdall=selection.holdall, mu=problem.mu,
        mu_max=problem.mu_max, mu_min=problem.mu_min, component=problem.component,
        projection=problem.resolved_projection, projector=projector)
    return Prepared(mesh, selection, tracking)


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
        ``target_field``, ``surface``, ``component``, ``projection``, ``geometry``,
        ``mu``, ``mu_max``, ``mu_min``, ``boundary``, ``feature_angle``, ``regions``,
        ``interfaces``) and of
        :class:`~preshape_cli.options.Options` (``method``, ``shape_weight``, ...), each
        validated: a bad value raises an ``OptionError`` that names it.
    """
    problem, options = split_keywords(keywords)
    return run_prepared(prepare(read(mesh_or_path), problem), options, callback)


def run_prepared(prepared: Prepared, options: Options, callback=None) -> OptimizeResult:
    """Run the descent on a prepared problem; the result remembers ``prepared``."""
    try:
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
    points, point_data, cell_data = output_fields(result.prepared, result.points)
    return write_mesh(path, result.prepared.mesh, points, point_data, cell_data)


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
    metric.assemble(points, tracking.mu, options.alpha_le, options.alpha_l2)
    fields = {"derivative_full": full}
    normals = (node_normals(points, tracking.tracked_cells) if tracking.is_surface
               else np.zeros_like(points))
    for part in ("full", "tangential", "normal"):
        rhs = metric.restrict(split_component(full, normals, part))
        fields[f"gradient_{part}"] = metric.extend(metric.solve(rhs))
    return prepared, fields
