"""Repairing a mesh that starts bad: ``preshape repair IN OUT`` and ``optimize --untangle``.

:func:`untangle_mesh` builds the tracking problem of a mesh with its folds let through
(boundaries, regions, interfaces and features as ``optimize`` has them, a uniform
target since the density plays no part), untangles it
(:func:`~preshape_cli.solve.untangle.untangle`) and returns the mesh with the untangled
nodes; :func:`repair_file` does that from IN to OUT and returns a :class:`RepairSummary`.
Nothing here prints: notes go to ``notify``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from preshape_cli.errors import EXIT_MESH, EXIT_OK, InputError, MeshError, plural
from preshape_cli.geometry.simplices import signed_cell_volumes
from preshape_cli.geometry.topology import folded_cells
from preshape_cli.io.files import same_file
from preshape_cli.io.mesh_file import MeshFile
from preshape_cli.io.read import read_mesh
from preshape_cli.io.write import check_output_path, write_mesh
from preshape_cli.options import Options, Problem
from preshape_cli.problem.build import Prepared, prepare
from preshape_cli.run.summary import RunFacts
from preshape_cli.solve.floor import (
    DEFAULT_ANGLE_FLOOR,
    smallest_angle,
    smallest_angle_cosines,
)
from preshape_cli.solve.untangle import UntangleResult, needs_worst_cell_stage, untangle


def geometry_only(problem: Problem) -> Problem:
    """``problem`` with a uniform target: untangling keeps its geometry options only."""
    return replace(problem, target="1", size=None, target_field=None, target_mesh=None)


def untangle_mesh(mesh: MeshFile, problem: Problem = Problem(), options: Options = Options(),
                  callback=None, folded: bool = True, worst: bool | None = None
                  ) -> tuple[MeshFile, UntangleResult, Prepared]:
    """``mesh`` with its nodes untangled, the untangling's result and the problem it ran
    on (whose X0 is ``mesh``); ``folded`` False refuses a folded mesh as ``optimize``
    does, ``worst`` forces the worst-cell stage on or off
    (:func:`~preshape_cli.solve.untangle.untangle`). A CAD projector's gmsh session is
    closed."""
    prepared = prepare(mesh, geometry_only(problem), folded=folded)
    try:
        result = untangle(prepared.problem, options, callback, worst=worst)
    finally:
        close = getattr(prepared.problem.projector, "close", None)
        if close is not None:
            close()
    layout = mesh.points.copy()
    layout[:, : result.points.shape[1]] = result.points
    return replace(mesh, points=layout), result, prepared


def wants_worst_cell_stage(mesh: MeshFile, problem: Problem, options: Options) -> bool:
    """Whether ``optimize`` runs the worst-cell stage before the density tracking
    (``--worst-cells``): ``improve``, or ``auto`` on a tetrahedral mesh with no tracked
    surface whose smallest dihedral angle is below the angle floor's default cap, with
    the shape terms on, no ``--min-angle`` (no angle term on tetrahedra, so nothing
    else raises them) and the serial backend. Triangle meshes' angle term raises their
    worst angles itself (the distorted square 12.2 -> 28.6 degrees, gmsh t13's remeshed
    surface 7.7 -> 18.1 with defaults)."""
    if options.worst_cells != "auto":
        return options.worst_cells == "improve"
    if (options.backend != "serial" or options.shape_weight <= 0
            or options.min_angle is not None or problem.surface is not None):
        return False
    tetrahedra = [cells for kind, cells in mesh.blocks if kind == "tetra"]
    if not tetrahedra:
        return False
    cells = np.concatenate(tetrahedra)
    return bool(smallest_angle(mesh.points[:, :3], cells) < DEFAULT_ANGLE_FLOOR[3])


def improve_worst_cells(mesh: MeshFile, problem: Problem, options: Options
                        ) -> tuple[MeshFile, dict]:
    """``mesh`` after the worst-cell stage (``optimize --worst-cells``; folded meshes
    refused as by ``optimize``) and what the summary says of it (``worst_cells``): the
    smallest angle (dihedral for tetrahedra) before and after and the iterations.
    Do no harm: when the stage did not raise the smallest angle, ``mesh`` is kept
    as it is (``kept``: True)."""
    improved, result, prepared = untangle_mesh(mesh, problem, options, folded=False,
                                               worst=True)
    cells, points0 = prepared.problem.tracked_cells, prepared.problem.points0
    before = smallest_angle(points0, cells)
    after = smallest_angle(result.points, cells)
    kept = not after > before
    return (mesh if kept else improved,
            {"min_angle_before": before, "min_angle_after": before if kept else after,
             "iterations": result.iterations, "kept": kept})


def folded_message(result: UntangleResult) -> str:
    """The error line of an untangling that left folded cells: how many and where."""
    where = ", ".join(f"{c:.4g}" for c in result.first_folded_centroid)
    return (f"untangling left {plural(result.folded_after, 'folded cell')} of"
            f" {result.folded_before} (first: cell {result.first_folded} at ({where})),"
            f" after {result.iterations} iterations ({result.stop_reason}): "
            + UNTANGLE_HINTS.get(result.stop_reason, "stopped"))


#: The advice of :func:`folded_message` by stop reason.
UNTANGLE_HINTS = {
    "max_iter": "raise --max-iter",
    "held": "its nodes are all fixed (corners, features, --boundary fixed or"
            " --interfaces fixed)",
    "line_search_failed": "no step reduces the fold; fixed nodes (corners, features,"
                          " --boundary fixed) may hold it",
    "interrupted": "interrupted",
}


def check_untangled(result: UntangleResult) -> None:
    """Raise :class:`MeshError` (:func:`folded_message`) when folded cells remain."""
    if not result.untangled:
        raise MeshError(folded_message(result))


@dataclass
class RepairSummary(RunFacts):
    """What ``preshape repair --json`` prints (``as_dict``) and its last line
    (``message``): folded cells before and after (``folded_cells``: folded over a
    neighbour), the first one left and its centroid, the smallest angle (dihedral for
    tetrahedra) and radius ratio before and after, how far sliding nodes left the input
    boundary and the largest change of a region's measure."""

    folded_before: int
    folded_after: int
    first_folded: int | None
    first_folded_centroid: list[float] | None
    min_angle_before: float
    min_angle_after: float
    shape_deviation: float
    region_change: float
    regions: int
    seconds: float
    exit_code: int
    #: The worst cell after the repair when it stays below the floor's default cap
    #: because none of its nodes can move (all fixed: corners, feature nodes, a fixed
    #: boundary), and its centroid; else None.
    worst_cell_held: int | None = None
    worst_cell_held_centroid: list[float] | None = None
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        """The JSON object: every field, then ``message``; non-finite numbers become None."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["message"] = self.message
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in out.items()}

    @property
    def message(self) -> str:
        """The last line: folded cells before -> after, the worst angle, the output."""
        angle = (f"smallest angle {_angle(self.min_angle_before)} ->"
                 f" {_angle(self.min_angle_after)} deg")
        head = (f"untangled after {self.iterations} iterations" if self.folded_after == 0
                else f"{plural(self.folded_after, 'folded cell')} left after"
                     f" {self.iterations} iterations ({self.stop_reason})")
        held = ""
        if self.worst_cell_held is not None:
            where = ", ".join(f"{c:.4g}" for c in self.worst_cell_held_centroid)
            held = (f" (the worst cell, cell {self.worst_cell_held} at ({where}), has all its"
                    " nodes fixed: corners, feature nodes or a fixed boundary)")
        return (f"{head}: folded cells {self.folded_before} -> {self.folded_after};"
                f" {angle}{held}; wrote {self.output}")


def _angle(value: float) -> str:
    return f"{value:.1f}" if math.isfinite(value) else "nan"


def _smallest_angle(points: np.ndarray, cells: np.ndarray) -> float:
    """The smallest angle of the cells (NaN where a cell is degenerate)."""
    value = smallest_angle(points, cells)
    return value if math.isfinite(value) else float("nan")


def repair_file(inputs, output, problem: Problem = Problem(), options: Options = Options(),
                *, in_place: bool = False, callback=None, notify=None) -> RepairSummary:
    """Untangle mesh file ``inputs`` and write the result to ``output`` (also when folded
    cells remain: the summary's ``exit_code`` then says so). ``callback(record)`` gets
    each :class:`~preshape_cli.solve.untangle.UntangleRecord`; ``notify(text)`` the
    reader's and writer's notes."""
    start = time.perf_counter()
    inputs, output = Path(inputs), Path(output)
    notes: list[str] = []

    def keep(text: str) -> None:
        notes.append(text)
        if notify is not None:
            notify(text)

    if same_file(inputs, output) and not in_place:
        raise InputError(f"{output}: OUT is the same file as IN, give another OUT"
                         " or pass --in-place")
    check_output_path(output)
    mesh = read_mesh(inputs)
    for text in mesh.notes:
        keep(text)
    repaired, result, prepared = untangle_mesh(mesh, problem, options, callback, worst=True)
    tracking = prepared.problem
    cells, points0 = tracking.tracked_cells, tracking.points0
    folded = (np.zeros(len(cells)) if tracking.is_surface
              else folded_cells(result.points, cells).astype(float))
    sizes = [len(block) for _, block in mesh.blocks]
    cell_data = {"folded": prepared.selection.per_block(folded, sizes)}
    point_data = {"displacement": _as_3d(result.points - points0)}
    for text in write_mesh(output, mesh, repaired.points, point_data, cell_data):
        keep(text)
    counts = tracking.constraint_counts()
    held = worst_cell_held(tracking, result.points)
    return RepairSummary(
        input=str(inputs), output=str(output), nodes=len(points0), cells=len(cells),
        iterations=result.iterations, stop_reason=result.stop_reason,
        folded_before=result.folded_before, folded_after=result.folded_after,
        first_folded=result.first_folded,
        first_folded_centroid=(list(result.first_folded_centroid)
                               if result.first_folded_centroid is not None else None),
        min_angle_before=_smallest_angle(points0, cells),
        min_angle_after=_smallest_angle(result.points, cells),
        shape_deviation=tracking.shape_deviation(result.points)[0],
        region_change=oriented_region_change(tracking, result), regions=counts["regions"],
        seconds=time.perf_counter() - start,
        exit_code=EXIT_OK if result.untangled else EXIT_MESH,
        worst_cell_held=held,
        worst_cell_held_centroid=(None if held is None else
                                  [float(c) for c in result.points[cells[held]].mean(axis=0)]),
        notes=notes)


def worst_cell_held(tracking, points: np.ndarray) -> int | None:
    """The cell with the smallest angle at ``points`` when that angle is below the quality
    floor's default cap (:func:`~preshape_cli.solve.untangle.needs_worst_cell_stage`) and
    all its nodes are fixed (no stage can raise it), else None."""
    cells = tracking.tracked_cells
    if not needs_worst_cell_stage(points, cells):
        return None
    worst = int(np.argmax(smallest_angle_cosines(points, cells)))
    return worst if bool(tracking.fixed[cells[worst]].all()) else None


def oriented_region_change(tracking, result: UntangleResult) -> float:
    """Largest relative change of a region's measure (the whole domain without regions)
    from IN to the untangled mesh, both summed as ``sum_C s_C |C|_signed`` over the
    region's cells: the measure its boundary encloses, which interior folds of IN do not
    change."""
    cells = tracking.tracked_cells
    if result.signs is None:  # a tracked surface
        return float("nan")
    region = (tracking.regions.cell_region if tracking.regions is not None
              else np.zeros(len(cells), dtype=np.int64))
    before = np.bincount(region, weights=result.signs * signed_cell_volumes(
        tracking.points0, cells))
    after = np.bincount(region, weights=result.signs * signed_cell_volumes(
        result.points, cells), minlength=len(before))
    used = before > 0
    return float(np.max(np.abs(after[used] - before[used]) / before[used], initial=0.0))


def _as_3d(vectors: np.ndarray) -> np.ndarray:
    """(N, 2) vectors as (N, 3) with z = 0 (ParaView shows 3-vectors as vectors)."""
    if vectors.shape[1] == 3:
        return vectors
    return np.column_stack([vectors, np.zeros(len(vectors))])
