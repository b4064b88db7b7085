"""The Python API: from a mesh file (or a read mesh) to an optimized mesh file.

``optimize_file`` is what ``preshape optimize`` runs; ``prepare`` builds the tracking
problem from a :class:`~preshape_cli.mesh_io.MeshFile` and target options.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .density import UNIFORM, ExpressionTarget, FieldTarget, Target
from .descent import OptimizeResult, Options, TrackingProblem, run
from .errors import ConvergenceError, InputError, MeshError
from .mesh_io import MeshFile, Selection, read_mesh, select_cells, write_mesh
from .options import DEFAULT_BOUNDARY


@dataclass
class Prepared:
    """A mesh file, its tracked cells and the tracking problem built on them."""

    mesh: MeshFile
    selection: Selection
    problem: TrackingProblem


def make_target(mesh: MeshFile, selection: Selection, target: str | None,
                target_field: str | None) -> Target:
    """The target q: an expression (default uniform) or a point-data field of the mesh."""
    if target is not None and target_field is not None:
        raise InputError("give either --target or --target-field, not both")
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


def prepare(mesh: MeshFile, target: str | None = None, target_field: str | None = None,
            surface: str | None = None, mu: float = 1.0, mu_max: float = 30.0,
            mu_min: float = 5.0, component: str = "tangential",
            projection: str | None = None, geometry: str | os.PathLike | None = None,
            boundary: str = DEFAULT_BOUNDARY, feature_angle: float = 30.0) -> Prepared:
    """Select the tracked cells of ``mesh`` and build the tracking problem.

    ``projection`` defaults to ``cad`` when a ``geometry`` file is given, else ``smooth``
    (volume meshes: how sliding boundary nodes are put back, ``smooth`` or ``polygon``).
    """
    selection = select_cells(mesh, surface)
    check_memory(selection)
    q = make_target(mesh, selection, target, target_field)
    if not selection.is_surface:
        problem = TrackingProblem.volume(selection.points, selection.cells, q, mu=mu,
                                         boundary=boundary, feature_angle=feature_angle,
                                         projection="polygon" if projection in ("polygon", "mesh")
                                         else "smooth")
        return Prepared(mesh, selection, problem)
    if projection is None:
        projection = "cad" if geometry is not None else "smooth"
    projector = None
    if projection == "cad":
        if geometry is None:
            raise InputError("--projection cad needs --geometry FILE (.geo, .step, .brep, .msh)")
        from .gmsh_tools import CadProjector

        projector = CadProjector(geometry, selection.points.shape[1])
    problem = TrackingProblem.surface(
        selection.points, selection.cells, q, holdall=selection.holdall, mu=mu,
        mu_max=mu_max, mu_min=mu_min, component=component, projection=projection,
        projector=projector)
    return Prepared(mesh, selection, problem)


def output_fields(prepared: Prepared, result: OptimizeResult
                  ) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, list[np.ndarray]]]:
    """Points in the file's layout, point data and per-block cell data for writing."""
    mesh, selection = prepared.mesh, prepared.selection
    points = mesh.points.copy()
    points[:, : result.points.shape[1]] = result.points
    point_data = result.point_fields()
    displacement = point_data["displacement"]
    if displacement.shape[1] == 2:  # ParaView shows 3-component vectors as vectors
        point_data["displacement"] = np.column_stack([displacement, np.zeros(len(points))])
    sizes = [len(block) for _, block in mesh.blocks]
    cell_data = {name: selection.per_block(values, sizes)
                 for name, values in result.cell_fields().items()}
    return points, point_data, cell_data


def optimize(mesh_or_path: MeshFile | str | os.PathLike, target: str | None = None,
             target_field: str | None = None, surface: str | None = None,
             component: str = "tangential", projection: str | None = None,
             geometry: str | os.PathLike | None = None, mu_max: float = 30.0,
             mu_min: float = 5.0, boundary: str = DEFAULT_BOUNDARY, feature_angle: float = 30.0,
             callback=None, **options) -> OptimizeResult:
    """Optimize a mesh's node positions for the target density.

    Parameters
    ----------
    mesh_or_path : a mesh file path or a :class:`MeshFile` from ``read_mesh``.
    target : expression in x, y, z for q (default uniform), or
    target_field : name of a point-data field of the mesh to use as q.
    surface : physical group name/number or ``FIELD:VALUE`` tag of a surface (3D) or
        curve (2D) to track inside the hold-all mesh.
    component : ``tangential`` (default, keeps the shape), ``full`` or ``normal``.
    projection : where tracked (and sliding boundary) nodes are put back: ``smooth``
        (default without ``geometry``: the reconstruction through the input nodes),
        ``polygon`` (alias ``mesh``: the input triangulation), ``cad`` or ``none``.
    geometry : CAD file for ``projection="cad"``.
    mu_max, mu_min : Lamé parameter on the surface and the outer boundary (hold-all).
    boundary : ``slide`` (default; volume meshes: boundary nodes move along the boundary,
        corners and feature edges beyond ``feature_angle`` stay) or ``fixed`` (every
        boundary node stays, the paper's method).
    callback : called with each :class:`IterationRecord`; a truthy return stops.
    **options : fields of :class:`~preshape_cli.descent.Options`.
    """
    mesh = mesh_or_path if isinstance(mesh_or_path, MeshFile) else read_mesh(mesh_or_path)
    opts = Options(**options)
    prepared = prepare(mesh, target, target_field, surface=surface, mu=opts.mu,
                       mu_max=mu_max, mu_min=mu_min, component=component,
                       projection=projection, geometry=geometry, boundary=boundary,
                       feature_angle=feature_angle)
    return run_prepared(prepared, opts, callback)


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


def write_result(path: str | os.PathLike, result: OptimizeResult) -> None:
    """Write an ``optimize`` result (with its fields) to ``path`` atomically."""
    points, point_data, cell_data = output_fields(result.prepared, result)
    write_mesh(path, result.prepared.mesh, points, point_data, cell_data)


def derivative(mesh_or_path: MeshFile | str | os.PathLike, target: str | None = None,
               target_field: str | None = None, surface: str | None = None,
               mu_max: float = 30.0, mu_min: float = 5.0, **options
               ) -> tuple[Prepared, dict[str, np.ndarray]]:
    """The pre-shape derivative at the input and its gradient representations.

    Returns point fields (N, d): ``derivative_full`` (the nodal DJ), and
    ``gradient_full``, ``gradient_tangential``, ``gradient_normal``: the metric's
    representations U of the full derivative and of its tangential and normal parts
    (``Eq_PrShpDerivativeTrackingDecompo``); the last two add up to the first.
    """
    from .assembly import MetricAssembler
    from .solvers import choose_solver
    from .surface import node_normals, split_component

    mesh = mesh_or_path if isinstance(mesh_or_path, MeshFile) else read_mesh(mesh_or_path)
    opts = Options(**options)
    prepared = prepare(mesh, target, target_field, surface=surface, mu=opts.mu,
                       mu_max=mu_max, mu_min=mu_min, component="full", projection="none")
    problem = prepared.problem
    points = problem.points0
    n, d = points.shape
    _, full = problem.density.value_and_gradient(points)
    assembler = MetricAssembler(problem.metric_cells, n, d, problem.fixed)
    matrix, _ = assembler.assemble(points, problem.mu, opts.alpha_le, opts.alpha_l2)
    solve = choose_solver(opts.solver, matrix.shape[0], d)(matrix)
    fields = {"derivative_full": full}
    normals = (node_normals(points, problem.tracked_cells) if problem.is_surface
               else np.zeros_like(points))
    for part in ("full", "tangential", "normal"):
        rhs = assembler.restrict(split_component(full, normals, part))
        fields[f"gradient_{part}"] = assembler.extend(solve(rhs, None), n)
    return prepared, fields
