"""One run of ``preshape optimize``: from IN to OUT with log, series and summary.

:func:`optimize_file` is what the command line runs for one mesh, alone or in a batch,
and what a Python user calls for the same run: it checks the paths, reads IN, builds the
problem, runs the descent with the log and series writers attached, writes OUT
atomically and returns the :class:`RunSummary` that ``--json`` prints. It never prints:
notes go to ``notify``, iterations to ``callback``.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .api import Prepared, output_fields, prepare, run_prepared, write_result
from .descent import LOG_FIELDS, IterationRecord, OptimizeResult, StopReason
from .errors import InputError
from .files import same_file
from .mesh_io import MeshFile, check_output_path, read_mesh, surface_groups
from .options import Options, Problem


@dataclass
class RunSummary:
    """What ``preshape optimize --json`` prints for one mesh (``as_dict``), with the
    result and the last line of the run (``message``)."""

    input: str
    output: str
    nodes: int
    cells: int
    iterations: int
    stop_reason: str
    converged: bool
    J0: float
    J: float
    density_ratio_p01: float
    density_ratio_p50: float
    density_ratio_p99: float
    min_quality_before: float
    min_quality_after: float
    inverted_cells: int
    shape_deviation: float
    volume_change: float
    region_change: float
    regions: int
    interface_facets: int
    feature_nodes: int
    seconds: float
    exit_code: int
    series: str | None = None
    result: OptimizeResult | None = field(default=None, repr=False)

    def as_dict(self) -> dict:
        """The JSON object: every field but ``result`` (and ``series`` if none);
        non-finite numbers become None."""
        out = {k: v for k, v in asdict(self).items() if k != "result"}
        if out["series"] is None:
            del out["series"]
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in out.items()}

    @property
    def message(self) -> str:
        """The last line of a run: why it stopped, after how many iterations, J0 -> J."""
        reason = StopReason(self.stop_reason)
        return (f"{reason.text} after {self.iterations} iterations,"
                f" J {self.J0:.4e} -> {self.J:.4e}; wrote {self.output}")


def summarize(result: OptimizeResult, inputs: Path, output: Path, seconds: float,
              series: str | None = None) -> RunSummary:
    """The summary of ``result``, optimized from ``inputs`` into ``output``."""
    fields = result.cell_fields()
    ratio = fields["density_ratio"]
    last = result.history[-1]
    return RunSummary(
        input=str(inputs), output=str(output), nodes=int(len(result.points)),
        cells=int(len(result.problem.tracked_cells)), iterations=result.iterations,
        stop_reason=result.stop_reason.value, converged=result.converged,
        J0=result.J0, J=result.J,
        density_ratio_p01=float(np.percentile(ratio, 1)),
        density_ratio_p50=float(np.percentile(ratio, 50)),
        density_ratio_p99=float(np.percentile(ratio, 99)),
        min_quality_before=result.history[0].min_quality,
        min_quality_after=float(fields["radius_ratio"].min()),
        inverted_cells=last.inverted_cells, shape_deviation=last.shape_deviation,
        volume_change=last.volume_change, region_change=last.region_change,
        **result.problem.constraint_counts(), seconds=seconds,
        exit_code=result.stop_reason.exit_code, series=series, result=result)


def surface_note(mesh: MeshFile) -> str | None:
    """A note naming the tagged surfaces (3D) or curves (2D) that ``--surface`` could
    track instead of the volume, or None."""
    counts = mesh.cell_counts()
    kind = "triangle" if counts.get("tetra") else "line" if counts.get("triangle") else None
    groups = surface_groups(mesh, kind) if kind else []
    if not groups:
        return None
    return (f"note: tracking the {'tetrahedra' if kind == 'triangle' else 'triangles'};"
            f" tagged {'surfaces' if kind == 'triangle' else 'curves'} you can track with"
            f" --surface: {', '.join(groups)}")


def planar_note(mesh: MeshFile, prepared: Prepared) -> str | None:
    """A note when a mesh with 3D coordinates is treated as planar although its z
    values are not all equal (within ``geometry.PLANAR_TOLERANCE`` of its size)."""
    points = mesh.points
    if points.shape[1] != 3 or prepared.selection.points.shape[1] != 2:
        return None
    spread = float(np.ptp(points[:, 2]))
    if spread == 0.0:
        return None
    return (f"note: z varies by {spread:.3g} ({spread / np.ptp(points[:, :2]):.1e} of the"
            " size): the mesh is treated as planar and OUT keeps the input's z")


def optimize_file(inputs: str | os.PathLike, output: str | os.PathLike,
                  problem: Problem = Problem(), options: Options = Options(), *,
                  log: str | os.PathLike | None = None,
                  series: str | os.PathLike | None = None, every: int = 1,
                  in_place: bool = False,
                  callback: Callable[[IterationRecord], object] | None = None,
                  notify: Callable[[str], None] | None = None) -> RunSummary:
    """Optimize mesh file ``inputs`` into ``output`` and return the run's summary.

    ``log`` (.jsonl or .csv) gets one record per iteration, ``series`` (a folder) every
    ``every``-th iterate as .vtu files and a ParaView index. OUT = IN needs
    ``in_place``. ``callback(record)`` is called once per iteration (a truthy return
    stops the run, which is then ``interrupted``); ``notify(text)`` gets the notes.
    """
    from .records import LogWriter
    from .series import SeriesWriter

    start = time.perf_counter()
    inputs, output = Path(inputs), Path(output)
    if same_file(inputs, output) and not in_place:
        raise InputError(f"{output}: OUT is the same file as IN, give another OUT"
                         " or pass --in-place")
    check_output_path(output)
    mesh = read_mesh(inputs)
    for text in mesh.notes if notify is not None else ():  # the reader's, before any error
        notify(text)
    prepared = prepare(mesh, problem)
    notes = [surface_note(mesh) if problem.surface is None else None,
             planar_note(mesh, prepared)]
    for note in notes:
        if note is not None and notify is not None:
            notify(note)
    writers = []
    log_writer = LogWriter(log, LOG_FIELDS) if log is not None else None
    series_writer = SeriesWriter(series, mesh, every) if series is not None else None
    writers = [w for w in (log_writer, series_writer) if w is not None]
    try:
        result = run_prepared(prepared, options,
                              _recording(prepared, log_writer, series_writer, callback))
    finally:
        for writer in writers:
            writer.close()
    for text in write_result(output, result) if notify is not None else ():
        notify(text)
    return summarize(result, inputs, output, time.perf_counter() - start,
                     str(series_writer.index_path) if series_writer is not None else None)


def _recording(prepared: Prepared, log, series, callback):
    """The descent's callback: log record, series frame, then the caller's callback."""
    def iterate_fields(points: np.ndarray):
        return output_fields(prepared, points)[1:]

    def record_iteration(record: IterationRecord):
        if log is not None:
            log.write(record.as_dict())
        if series is not None:
            points = record.points  # the iterate itself (not logged)
            series.add(record.iteration, points, lambda p=points: iterate_fields(p))
        return callback(record) if callback is not None else False

    return record_iteration
